//! auditrl-experiments: the `auditrl` command line (one file per command
//! under `commands/`) and its reports.

pub mod cli;
pub mod commands;
pub mod config;
pub mod mission;
pub mod report;
pub mod zenoh_args;
