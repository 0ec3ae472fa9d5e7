//! What the agents' integration tests share: the tiny map and a small
//! training config of any algorithm on it.

use auditrl_agents::trainer::TrainConfig;
use auditrl_agents::NetworkConfig;

/// A 3 x 3 room around one obstacle; dirt on three cells next to walls.
pub const TINY: &str = "#####\n#S5.#\n#.#6#\n#4..#\n#####\n";

/// `algo` with its own defaults on the tiny map (written to a file per
/// process, algorithm and seed: tests run in parallel), 8 envs, a small
/// network, no checkpoints; episodes capped at 6 reward (the three dirty
/// cells) or 20 steps.
pub fn tiny_config(algo: &str, seed: u64, total_steps: u64) -> TrainConfig {
    let dir = std::env::temp_dir().join(format!("auditrl-agents-tiny-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(format!("tiny-{algo}-{seed}.map"));
    std::fs::write(&p, TINY).unwrap();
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
