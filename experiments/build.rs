//! Records the code a binary was built from (`git describe --always
//! --dirty`), so that a study's plan names it and a resume or merge with
//! missions of other code is refused (`study::StudyPlan::code`).

use std::process::Command;

fn main() {
    // Any source of the workspace, a commit or a staged change can change
    // the answer; cargo reruns this script when one of them does.
    for path in [
        "src",
        "../src",
        "../env/src",
        "../agents/src",
        "../comms/src",
        "../.git/HEAD",
        // A commit moves the branch's ref, not HEAD (nor always the index).
        "../.git/refs/heads",
        "../.git/index",
    ] {
        println!("cargo:rerun-if-changed={path}");
    }
    let described = Command::new("git")
        .args(["describe", "--always", "--dirty", "--abbrev=12"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty());
    let version = std::env::var("CARGO_PKG_VERSION").unwrap_or_default();
    let code = match described {
        Some(d) => format!("{version} ({d})"),
        None => format!("{version} (built outside git)"),
    };
    println!("cargo:rustc-env=AUDITRL_CODE={code}");
}
