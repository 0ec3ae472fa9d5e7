//! auditrl-experiments: the `auditrl` command line (one file per command
//! under `commands/`, each parsing flags and calling a runtime), the fleet
//! runtime (`fleet/`: controllers, missions, robot processes), the robot
//! runtime (`robot/`: deploy, the emulated robot) and reports (`report/`).

/// The code this binary was built from: the crate version and `git
/// describe --always --dirty` (see `build.rs`). A study's plan records it.
pub const CODE: &str = env!("AUDITRL_CODE");

/// The code a study or sweep recorded beside this binary's, for the error
/// that refuses to mix their results: `code (X, this binary Y)`.
pub fn code_differs(recorded: Option<&str>) -> String {
    format!(
        "code ({}, this binary {CODE})",
        recorded.unwrap_or("not recorded")
    )
}

pub mod cli;
pub mod commands;
pub mod config;
pub mod fleet;
pub mod report;
pub mod robot;
pub mod study;
pub mod zenoh_args;
