//! auditrl-experiments: the `auditrl` command line (one file per command
//! under `commands/`, each parsing flags and calling a runtime), the fleet
//! runtime (`fleet/`: controllers, missions, robot processes), the robot
//! runtime (`robot/`: deploy, the emulated robot), the training runtime
//! (`training/`: a run directory trained to the end) and reports
//! (`report/`).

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

/// The widest vector extension of the CPU this runs on, by which `gemm`
/// (under candle's products) picks its kernels (its caches set the block
/// sizes too): a seed's weights are bit for bit the same on one machine
/// and can differ on another CPU (README, "Threads"), so training logs it.
pub fn cpu_vectors() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return "x86_64 avx512f";
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return "x86_64 avx2+fma";
        }
        "x86_64 sse"
    }
    #[cfg(target_arch = "aarch64")]
    {
        "aarch64 neon"
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    {
        std::env::consts::ARCH
    }
}

pub mod cli;
pub mod commands;
pub mod config;
pub mod fleet;
pub mod report;
pub mod robot;
pub mod study;
pub mod training;
pub mod zenoh_args;
