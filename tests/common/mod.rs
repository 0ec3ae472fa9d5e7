//! Helpers shared by the end-to-end tests.

use std::process::Command;

/// Runs the `auditrl` binary; returns (success, stdout, stderr).
pub fn auditrl(args: &[&str]) -> (bool, String, String) {
    auditrl_with_env(args, &[])
}

/// [`auditrl`] with environment variables `envs` set for it.
pub fn auditrl_with_env(args: &[&str], envs: &[(&str, &str)]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_auditrl"))
        .args(args)
        .env("AUDITRL_LOG", "warn")
        .envs(envs.iter().copied())
        .output()
        .expect("run auditrl");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// An empty scratch folder for one test (the pid keeps test binaries
/// apart), removed when the test ends, passed or failed, so runs leave
/// nothing in the temp folder.
#[allow(dead_code)] // not every test binary uses it
pub fn scratch(name: &str) -> Scratch {
    let d = std::env::temp_dir().join(format!("auditrl-e2e-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    Scratch(d)
}

/// A scratch folder, removed on drop.
pub struct Scratch(std::path::PathBuf);

impl std::ops::Deref for Scratch {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.0
    }
}

impl AsRef<std::path::Path> for Scratch {
    fn as_ref(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
