//! Reports: plots (PNG) and tables.

pub mod kde;
pub mod plots;
pub mod stats;
pub mod sweep;
pub mod tensorboard;
