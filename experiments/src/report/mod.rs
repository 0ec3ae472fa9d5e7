//! Reports: plots (PNG) and tables.

pub mod plots;
