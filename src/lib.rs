//! ehsd: prescribed-performance control of an electro-hydraulic servo cylinder.
//!
//! The control core (no I/O): [`params`], [`plant`], [`load`], [`ppc`], [`control`],
//! [`estimator`], [`reference`], and the offline co-simulation [`sim`]. The CAN protocol:
//! [`can`]. One control cycle, pure: [`cycle`], over the frame [`bus`]. The real-time OS
//! layer: [`rt`]; the SocketCAN adapter: [`can_socket`]; the daemon around them: [`daemon`].

pub mod analysis;
pub mod bus;
pub mod campaign;
pub mod can;
pub mod can_socket;
pub mod cli;
pub mod commission;
pub mod config;
pub mod control;
pub mod ctl;
pub mod cycle;
pub mod daemon;
pub mod eigen;
pub mod estimator;
pub mod freqresp;
pub mod histogram;
pub mod ident;
pub mod ident_plot;
pub mod load;
pub mod logger;
pub mod logging;
pub mod optimize;
pub mod params;
pub mod plant;
pub mod plot;
pub mod ppc;
pub mod reference;
pub mod replay;
pub mod report;
pub mod rig;
// The only module with `unsafe` (each block with a `SAFETY:` comment): the OS calls.
#[allow(unsafe_code)]
pub mod rt;
pub mod scenario;
pub mod sim;
pub mod supervisor;
pub mod tap;
pub mod telemetry;

// Lib unit tests count allocations inside `assert_no_alloc` scopes (the loop's no-allocation
// checks); everywhere else the allocator behaves normally.
#[cfg(test)]
#[global_allocator]
static ALLOC: assert_no_alloc::AllocDisabler = assert_no_alloc::AllocDisabler;
