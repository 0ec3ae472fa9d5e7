//! `auditrl bench ...`: the benchmarks whose figures the issues ask for.
//! Run them in release mode (`cargo run --release -- bench env`).

use std::sync::Arc;
use std::time::{Duration, Instant};

use auditrl_env::{load_maps, ActionSet, EnvConfig, ObservationLayout, VecEnv};
use clap::{Args, Subcommand};
use rand::{RngCore, SeedableRng};

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Env steps per second of a VecEnv with random actions, observations
    /// included, on one thread.
    Env(EnvBenchArgs),
}

#[derive(Debug, Args)]
pub struct EnvBenchArgs {
    /// Number of envs in the VecEnv.
    #[arg(long, default_value_t = 64)]
    pub envs: usize,
    /// Maps the envs cycle through.
    #[arg(long, default_value = "paper-1,paper-2,paper-3,paper-4")]
    pub maps: String,
    /// Seconds of measurement per layout (after a warm-up of a tenth of it).
    #[arg(long, default_value_t = 3.0)]
    pub seconds: f64,
    /// Observation layouts to measure.
    #[arg(long, value_delimiter = ',', default_value = "global,egocentric:7")]
    pub layouts: Vec<String>,
    /// `paper` or `compass`.
    #[arg(long, default_value = "paper")]
    pub action_set: String,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run(cmd: BenchCommand) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::Env(a) => bench_env(a),
    }
}

fn bench_env(a: EnvBenchArgs) -> anyhow::Result<()> {
    if cfg!(debug_assertions) {
        tracing::warn!("a debug build: figures mean nothing; use cargo run --release");
    }
    let maps: Vec<_> = load_maps(&a.maps)?.into_iter().map(Arc::new).collect();
    println!(
        "bench env: {} envs on {}, random actions, 1 thread, seed {}",
        a.envs, a.maps, a.seed
    );
    println!("| observation | obs floats | steps/s | ns/step |");
    println!("|---|---|---|---|");
    for layout in &a.layouts {
        let config = EnvConfig {
            observation: layout.parse::<ObservationLayout>()?,
            action_set: ActionSet::parse(&a.action_set)?,
            ..EnvConfig::default()
        };
        let rate = steps_per_second(&maps, a.envs, config, a.seed, a.seconds)?;
        println!(
            "| {layout} | {} | {:.2} M | {:.1} |",
            config.observation.dim(maps[0].rows(), maps[0].cols()),
            rate / 1e6,
            1e9 / rate
        );
    }
    Ok(())
}

/// Steps a VecEnv with uniformly random actions for about `seconds`.
pub fn steps_per_second(
    maps: &[Arc<auditrl_env::GridMap>],
    n: usize,
    config: EnvConfig,
    seed: u64,
    seconds: f64,
) -> anyhow::Result<f64> {
    let mut v = VecEnv::new(maps, n, config)?;
    v.reset(seed);
    let na = v.num_actions() as u64;
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let mut actions = vec![0usize; n];
    let mut run = |d: Duration| -> anyhow::Result<(u64, Duration)> {
        let t0 = Instant::now();
        let mut steps = 0u64;
        while t0.elapsed() < d {
            for _ in 0..256 {
                for a in actions.iter_mut() {
                    // Lemire's multiply-shift: uniform enough, no division.
                    *a = ((rng.next_u32() as u64 * na) >> 32) as usize;
                }
                v.step(&actions)?;
            }
            steps += 256 * n as u64;
        }
        Ok((steps, t0.elapsed()))
    };
    run(Duration::from_secs_f64(seconds / 10.0))?;
    let (steps, took) = run(Duration::from_secs_f64(seconds))?;
    std::hint::black_box(v.observations());
    Ok(steps as f64 / took.as_secs_f64())
}
