//! ehsd: prescribed-performance control of an electro-hydraulic servo cylinder.
pub mod rt;
pub mod canbus;
