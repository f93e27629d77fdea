//! The `[controller]` section shared by scenario files and the daemon's config: which controller
//! runs and the gains of both, and the one place a controller is built from it.

use serde::{Deserialize, Serialize};

use super::{AnyController, ControllerKind, Pi, PiGains, PpcDsc, PpcGains};
use crate::params::PlantParams;

/// The controller section: which one runs, and the gains of both.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerSpec {
    pub kind: ControllerKind,
    pub ppc: PpcGains,
    pub pi: PiGains,
}

impl Default for ControllerSpec {
    fn default() -> Self {
        Self { kind: ControllerKind::Ppc, ppc: PpcGains::default(), pi: PiGains::default() }
    }
}

impl ControllerSpec {
    /// The controller of `kind` with its gains, on the nominal `model` (allocates nothing, but
    /// runs before the loop or on the command thread, never inside a cycle).
    pub fn build(&self, model: &PlantParams) -> AnyController {
        match self.kind {
            ControllerKind::Ppc => AnyController::Ppc(PpcDsc::new(self.ppc, *model)),
            ControllerKind::Pi => AnyController::Pi(Pi::new(self.pi, model)),
        }
    }
}
