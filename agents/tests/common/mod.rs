//! What the agents' integration tests share: the tiny map and a small
//! training config of any algorithm on it.

use auditrl_agents::trainer::TrainConfig;
use auditrl_agents::NetworkConfig;

/// A 3 x 3 room around one obstacle; dirt on three cells next to walls.
pub const TINY: &str = "#####\n#S5.#\n#.#6#\n#4..#\n#####\n";

/// A map file `name` holding `text`, in the target folder's scratch space
/// (not the system's temp folder, where a file per run would pile up).
/// Written under another name and renamed, so a test running at the same
/// time never reads half a file.
pub fn map_file(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"));
    let p = dir.join(name);
    // Tests of one binary are threads of one process: the pid and a count.
    static WRITES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = WRITES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let partial = dir.join(format!("{name}.{}-{n}.partial", std::process::id()));
    std::fs::write(&partial, text).unwrap();
    std::fs::rename(&partial, &p).unwrap();
    p
}

/// `algo` with its own defaults on the tiny map (a file per algorithm and
/// seed), 8 envs, a small
/// network, no checkpoints; episodes capped at 6 reward (the three dirty
/// cells) or 20 steps.
#[allow(dead_code)] // not every test binary uses it
pub fn tiny_config(algo: &str, seed: u64, total_steps: u64) -> TrainConfig {
    let p = map_file(&format!("tiny-{algo}-{seed}.map"), TINY);
    let mut c = TrainConfig::with_algorithm(algo).unwrap();
    c.seed = seed;
    c.maps = vec![p.display().to_string()];
    c.total_steps = total_steps;
    c.num_envs = 8;
    if algo != "a2c" {
        c.num_steps = 32;
    }
    c.network = NetworkConfig {
        hidden: vec![64, 64],
        ..NetworkConfig::default()
    };
    c.checkpoint_every = 0;
    c.env.episode.max_reward = 6.0;
    c.env.episode.max_steps = 20;
    c
}
