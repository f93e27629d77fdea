//! ehs-logger: records every telemetry sample to disk (docs/telemetry.md, "ehs-logger").
//!
//! - [`config`]: `[logger]` of the shared config file.
//! - [`gaps`]: lost samples from the cycle counter (pure).
//! - [`json`], [`status_json`], [`events`], [`command_json`]: message encodings and their JSON
//!   Schemas.
//! - [`mcap_writer`], [`csv_writer`]: one file each; [`rotate`]: naming and rotation.
//! - [`recorder`]: the writer thread's side (gaps → events, files, rotation).
//! - [`resume`]: where the previous recording ended, for a restarted logger.
//! - [`run`]: the receive loop (iceoryx2 subscriber → bounded queue → writer thread).
//! - [`read`]: reading a log back.

pub mod command_json;
pub mod config;
pub mod csv_writer;
pub mod events;
pub mod gaps;
pub mod json;
pub mod mcap_writer;
pub mod read;
pub mod recorder;
pub mod resume;
pub mod rotate;
pub mod run;
pub mod status_json;

pub use config::{Format, LoggerConfig};
pub use run::{run, RunSettings, RunSummary};
