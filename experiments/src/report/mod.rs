//! Reports: plots (PNG) and tables.

pub mod plots;
pub mod stats;
