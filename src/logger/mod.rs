//! ehs-logger: records every telemetry sample (MCAP, CSV). Placeholder: filled in by the
//! logger work (issue 4).

use serde::{Deserialize, Serialize};

/// `[logger]` of the shared config file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoggerConfig {}
