//! ehs-supervisor: independent limit watch with graded actions. Placeholder: filled in by
//! the supervisor work (issue 4).

use serde::{Deserialize, Serialize};

/// `[supervisor]` of the shared config file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisorConfig {}
