//! The `auditrl` command line; everything lives in `auditrl-experiments`.

fn main() -> std::process::ExitCode {
    keep_freed_memory();
    auditrl_experiments::cli::main()
}

/// glibc hands big freed blocks back to the system (the top of the heap
/// past 128 KiB, and blocks from 128 KiB up are mapped one by one), and
/// each update's tensors take them again, page fault by page fault: 12 %
/// of a training run's time went to the kernel. Kept instead, for blocks
/// below 32 MiB (a mission training's largest tensors are about 3 MiB):
/// 1 M steps of audit-mission-a2c 7.5 s instead of 9.2 s, the same peak
/// memory (README, "Threads").
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_freed_memory() {
    // glibc's largest mmap threshold on 64-bit targets: 32 MiB.
    const MMAP_THRESHOLD: libc::c_int = 32 << 20;
    const TRIM_THRESHOLD: libc::c_int = 64 << 20;
    // SAFETY: mallopt only sets the allocator's parameters; it runs before
    // any other thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
        libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_freed_memory() {}
