//! One file per command.

pub mod agent;
pub mod bench;
pub mod bench_comms;
pub mod demo;
pub mod deploy;
pub mod ensemble;
pub mod env;
pub mod eval;
pub mod export;
pub mod fleet;
pub mod fleet_certs;
pub mod sim_robot;
pub mod study;
pub mod sweep;
pub mod train;
