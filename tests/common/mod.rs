//! Helpers shared by the end-to-end tests.

use std::process::Command;

/// Runs the `auditrl` binary; returns (success, stdout, stderr).
pub fn auditrl(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_auditrl"))
        .args(args)
        .env("AUDITRL_LOG", "warn")
        .output()
        .expect("run auditrl");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}
