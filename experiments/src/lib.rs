//! auditrl-experiments: the `auditrl` command line (one file per command
//! under `commands/`) and its reports.

pub mod cli;
pub mod commands;
pub mod config;
pub mod deploy;
pub mod fleet_member;
pub mod fleet_processes;
pub mod mission;
pub mod report;
pub mod sim_robot;
pub mod zenoh_args;
