//! ehsd: prescribed-performance control of an electro-hydraulic servo cylinder.
pub mod load;
pub mod params;
pub mod plant;
pub mod control;
pub mod ppc;
pub mod estimator;
pub mod sim;
