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
    /// GEMM rate through candle, PPO update throughput (forward + backward +
    /// Adam, minibatch 128) against the roofline, and end-to-end training
    /// env steps/s with the paper's settings.
    Train(TrainBenchArgs),
    /// The fleet protocol over Zenoh on loopback: publish-to-merged latency
    /// (p50, p99) for 2, 4 and 8 members, samples/s, join and leave times,
    /// bytes per sample.
    Comms(super::bench_comms::CommsBenchArgs),
}

#[derive(Debug, Args)]
pub struct TrainBenchArgs {
    /// Seconds per measurement.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Minibatch size of the update measurement (Table 2: 128).
    #[arg(long, default_value_t = 128)]
    pub minibatch: usize,
    /// Updates of end-to-end training to time (paper settings: 20 envs,
    /// 16 epochs, minibatch 128, rollout 64 steps per env).
    #[arg(long, default_value_t = 4)]
    pub updates: u64,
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
    /// With target waypoints (`env.target_waypoints`: a search per step).
    #[arg(long)]
    pub target_waypoints: bool,
    /// With the `likely` rule too (`env.target_likely`: the search weighs
    /// every reachable cell).
    #[arg(long, requires = "target_waypoints")]
    pub target_likely: bool,
    /// With the `fresh` rule too (`env.target_fresh`).
    #[arg(long, requires = "target_waypoints")]
    pub target_fresh: bool,
    /// With what each kind of cell has yielded (`env.target_yields`, the
    /// `mission` profile's).
    #[arg(long, requires = "target_waypoints")]
    pub target_yields: bool,
    /// With whether dirt found tells of dirt next to it
    /// (`env.target_clustering`).
    #[arg(long, requires = "target_yields")]
    pub target_clustering: bool,
    /// With each target's estimated chance of dirt (`env.target_chance`:
    /// the counts are gathered every step).
    #[arg(long, requires = "target_waypoints")]
    pub target_chance: bool,
    /// With each target's rate over the best target's too
    /// (`env.target_rate`).
    #[arg(long, requires = "target_chance")]
    pub target_rate: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run(cmd: BenchCommand) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::Env(a) => bench_env(a),
        BenchCommand::Train(a) => bench_train(a),
        BenchCommand::Comms(a) => super::bench_comms::run(a),
    }
}

fn bench_env(a: EnvBenchArgs) -> anyhow::Result<()> {
    if cfg!(debug_assertions) {
        tracing::warn!("a debug build: figures mean nothing; use cargo run --release");
    }
    let maps: Vec<_> = load_maps(&a.maps)?.into_iter().map(Arc::new).collect();
    println!(
        "bench env: {} envs on {}, random actions, 1 thread, seed {}, target waypoints {}, likely rule {}, target chance {}, yields {}, clustering {}, fresh rule {}",
        a.envs, a.maps, a.seed, a.target_waypoints, a.target_likely, a.target_chance, a.target_yields, a.target_clustering, a.target_fresh
    );
    println!("| observation | obs floats | steps/s | ns/step |");
    println!("|---|---|---|---|");
    for layout in &a.layouts {
        let config = EnvConfig {
            observation: layout.parse::<ObservationLayout>()?,
            action_set: ActionSet::parse(&a.action_set)?,
            target_waypoints: a.target_waypoints,
            target_likely: a.target_likely,
            target_yields: a.target_yields,
            target_clustering: a.target_clustering,
            target_fresh: a.target_fresh,
            target_chance: a.target_chance,
            target_rate: a.target_rate,
            ..EnvConfig::default()
        };
        let rate = steps_per_second(&maps, a.envs, config, a.seed, a.seconds)?;
        println!(
            "| {layout} | {} | {:.2} M | {:.1} |",
            config.obs_dim(maps[0].rows(), maps[0].cols()),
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

fn bench_train(a: TrainBenchArgs) -> anyhow::Result<()> {
    if cfg!(debug_assertions) {
        tracing::warn!("a debug build: figures mean nothing; use cargo run --release");
    }
    let n = crate::cli::threads();
    let t = ThreadTable::new(n);
    println!(
        "bench train: 1 thread and --threads {n}, paper network 100-512-512-512-9, minibatch {}",
        a.minibatch
    );
    let net = auditrl_agents::NetworkConfig::default();
    let rate_512 = gemm_rows(&t, &a)?;
    update_rows(&t, &a, &net, &rate_512)?;
    // A robot's decision (batch 1) and a rollout step of the paper's 20 envs.
    t.header("inference (forward pass), decisions/s");
    for batch in [1usize, 20] {
        let v =
            t.at_each(&mut || inference_rate(&net, OBS_DIM, ACTIONS, batch, a.seconds / 3.0))?;
        t.row(format!("batch of {batch}"), &v, 0);
    }
    t.header("end-to-end training (paper profile: 20 envs, 64 steps per rollout, 16 epochs, minibatch 128), env steps/s");
    let v = t.at_each(&mut || end_to_end(a.updates))?;
    t.row(format!("{} updates", a.updates), &v, 0);
    Ok(())
}

/// The paper network's input and action counts, as the benchmark sizes it.
const OBS_DIM: usize = 100;
const ACTIONS: usize = 8;

/// A markdown table with a column per thread count (1 and `--threads`)
/// and the speed-up between them.
struct ThreadTable {
    counts: Vec<usize>,
    /// `--threads`, restored after each measurement.
    n: usize,
}

impl ThreadTable {
    /// Columns for 1 thread and, if more, `n`.
    fn new(n: usize) -> Self {
        let counts = if n > 1 { vec![1, n] } else { vec![1] };
        Self { counts, n }
    }

    fn header(&self, what: &str) {
        let cols: Vec<String> = self
            .counts
            .iter()
            .map(|t| format!("{t} thread(s)"))
            .collect();
        let up = self.n > 1;
        println!(
            "\n| {what} | {} |{}",
            cols.join(" | "),
            if up { " speed-up |" } else { "" }
        );
        println!(
            "|---|{}{}",
            "---|".repeat(self.counts.len()),
            if up { "---|" } else { "" }
        );
    }

    fn row(&self, what: String, v: &[f64], digits: usize) {
        let cells: Vec<String> = v.iter().map(|x| format!("{x:.digits$}")).collect();
        let up = if v.len() > 1 {
            format!(" {:.2}x |", v[1] / v[0])
        } else {
            String::new()
        };
        println!("| {what} | {} |{up}", cells.join(" | "));
    }

    /// `f` measured at each thread count.
    fn at_each(&self, f: &mut dyn FnMut() -> anyhow::Result<f64>) -> anyhow::Result<Vec<f64>> {
        use auditrl_agents::parallel::set_threads;
        let mut out = Vec::new();
        for &t in &self.counts {
            set_threads(t)?;
            out.push(f()?);
        }
        set_threads(self.n)?;
        Ok(out)
    }
}

/// The network's products (auditrl's blocked products, as training runs
/// them), best of three runs; returns the 128 x 512 x 512 rates.
fn gemm_rows(t: &ThreadTable, a: &TrainBenchArgs) -> anyhow::Result<Vec<f64>> {
    let mb = a.minibatch;
    t.header("GEMM (m x k x n), GFLOP/s");
    let mut rate_512 = vec![0.0; t.counts.len()];
    for (m, k, nn) in [
        (mb, 100, 512),
        (mb, 512, 512),
        (mb, 512, 9),
        (512, mb, 512),
        (mb, 512, 100),
    ] {
        let v = t.at_each(&mut || gemm_rate(m, k, nn, a.seconds / 10.0))?;
        if (m, k, nn) == (mb, 512, 512) {
            rate_512 = v.clone();
        }
        t.row(format!("{m} x {k} x {nn}"), &v, 1);
    }
    Ok(rate_512)
}

/// The PPO update, and its share of two rooflines: every core at the
/// one-thread 128x512x512 rate (perfect scaling), and the rate that
/// product reaches on the threads themselves (the "sgemm at N threads"
/// limit).
fn update_rows(
    t: &ThreadTable,
    a: &TrainBenchArgs,
    net: &auditrl_agents::NetworkConfig,
    rate_512: &[f64],
) -> anyhow::Result<()> {
    let mb = a.minibatch;
    let flop_per_sample = update_flop_per_sample(net, OBS_DIM, ACTIONS);
    t.header(&format!(
        "PPO update (forward + backward + Adam), minibatch {mb}"
    ));
    let v = t.at_each(&mut || update_rate(net, OBS_DIM, ACTIONS, mb, a.seconds))?;
    t.row("samples/s, median of 3 runs".into(), &v, 0);
    let per_sample = |gflops: f64| gflops * 1e9 / flop_per_sample;
    let ideal: Vec<f64> = t
        .counts
        .iter()
        .map(|&c| c as f64 * per_sample(rate_512[0]))
        .collect();
    let measured: Vec<f64> = rate_512.iter().map(|&r| per_sample(r)).collect();
    for (name, what, roofline) in [
        ("ideal", "threads x the 1-thread 128x512x512 rate", &ideal),
        (
            "measured",
            "the 128x512x512 rate at these threads",
            &measured,
        ),
    ] {
        t.row(format!("{name} roofline ({what}), samples/s"), roofline, 0);
        let share: Vec<f64> = v.iter().zip(roofline).map(|(s, r)| 100.0 * s / r).collect();
        t.row(format!("share of the {name} roofline, %"), &share, 0);
    }
    println!("| MFLOP per sample | {:.2} |", flop_per_sample / 1e6);
    Ok(())
}

/// GFLOP/s of the network's product `m x k x n` (bias and tanh included).
fn gemm_rate(m: usize, k: usize, n: usize, seconds: f64) -> anyhow::Result<f64> {
    use auditrl_agents::parallel::{matmul, Operand};
    let x: Vec<f32> = (0..m * k).map(|i| ((i * 31) % 17) as f32 / 17.0).collect();
    let w: Vec<f32> = (0..n * k).map(|i| ((i * 13) % 19) as f32 / 19.0).collect();
    let flops = 2.0 * (m * k * n) as f64;
    let mut best = 0.0f64;
    for _ in 0..3 {
        let (iters, took) = time_for(seconds, || {
            let out = matmul(
                m,
                k,
                n,
                Operand::rows(&x, k),
                Operand::transposed(&w, k),
                |_, _, _| {},
            );
            std::hint::black_box(out);
            Ok::<_, anyhow::Error>(())
        })?;
        best = best.max(flops * iters as f64 / took / 1e9);
    }
    Ok(best)
}

/// Forward 2 * (in * out) per layer; backward 4 * (in * out), less the
/// input gradient of the first layer.
fn update_flop_per_sample(net: &auditrl_agents::NetworkConfig, obs_dim: usize, na: usize) -> f64 {
    let mut macs = 0usize;
    let mut prev = obs_dim;
    for &w in net.hidden.iter().chain(std::iter::once(&(na + 1))) {
        macs += prev * w;
        prev = w;
    }
    (6 * macs - 2 * obs_dim * net.hidden[0]) as f64
}

/// PPO gradient steps on fixed data: samples/s, the median of three runs
/// (this machine is a VM whose neighbours come and go).
fn update_rate(
    net_cfg: &auditrl_agents::NetworkConfig,
    obs_dim: usize,
    na: usize,
    mb: usize,
    seconds: f64,
) -> anyhow::Result<f64> {
    use auditrl_agents::algorithms::ppo::{ppo_loss, PpoBatch, PpoConfig};
    use auditrl_agents::learner::{Learner, Rows};
    use auditrl_agents::{ActorCritic, AdamConfig};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let net = ActorCritic::new(net_cfg, obs_dim, na, &mut rng)?;
    let mut learner = Learner::new(net, AdamConfig::default(), Some(0.5));
    let obs: Vec<f32> = (0..mb * obs_dim)
        .map(|i| ((i * 7919) % 13) as f32 / 13.0)
        .collect();
    let actions: Vec<u32> = (0..mb).map(|i| (i % na) as u32).collect();
    let old_lp = vec![(1.0 / na as f32).ln(); mb];
    let zeros = vec![0.0f32; mb];
    let adv: Vec<f32> = (0..mb).map(|i| (i as f32 / mb as f32) - 0.5).collect();
    let ppo = PpoConfig::default();
    let batch = PpoBatch {
        actions: &actions,
        old_log_probs: &old_lp,
        old_values: &zeros,
        advantages: &adv,
        returns: &adv,
    };
    let mut rates = Vec::new();
    for _ in 0..3 {
        let (iters, took) = time_for(seconds / 3.0, || {
            learner
                .gradient_step(Rows::new(&obs, &[], mb), 1e-5, |out, d| {
                    ppo_loss(&ppo, out, &batch, d)
                })
                .map(|_| ())
        })?;
        rates.push((iters * mb) as f64 / took);
    }
    rates.sort_by(|x, y| x.total_cmp(y));
    Ok(rates[1])
}

/// Forward passes of `batch` observations: decisions (rows) per second.
fn inference_rate(
    net_cfg: &auditrl_agents::NetworkConfig,
    obs_dim: usize,
    na: usize,
    batch: usize,
    seconds: f64,
) -> anyhow::Result<f64> {
    use auditrl_agents::ActorCritic;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let net = ActorCritic::new(net_cfg, obs_dim, na, &mut rng)?;
    let obs: Vec<f32> = (0..batch * obs_dim)
        .map(|i| ((i * 7919) % 13) as f32 / 13.0)
        .collect();
    let (iters, took) = time_for(seconds, || {
        let x = net.batch(&obs, batch)?;
        std::hint::black_box(net.forward_train(&x)?);
        Ok::<_, anyhow::Error>(())
    })?;
    Ok((iters * batch) as f64 / took)
}

/// Env steps/s of `updates` updates of the paper profile.
fn end_to_end(updates: u64) -> anyhow::Result<f64> {
    use auditrl_agents::trainer::{TrainConfig, Trainer};
    let mut cfg = TrainConfig::paper();
    cfg.total_steps = updates * cfg.batch_size() as u64;
    cfg.checkpoint_every = 0;
    let mut trainer = Trainer::new(cfg)?;
    let t0 = std::time::Instant::now();
    while !trainer.is_done() {
        trainer.run_update()?;
    }
    Ok(trainer.state.env_steps as f64 / t0.elapsed().as_secs_f64())
}

/// Runs `f` repeatedly for about `seconds` (after one warm-up call); returns
/// the number of calls and the seconds they took.
fn time_for<E: Into<anyhow::Error>>(
    seconds: f64,
    mut f: impl FnMut() -> Result<(), E>,
) -> anyhow::Result<(usize, f64)> {
    f().map_err(Into::into)?;
    let t0 = Instant::now();
    let mut n = 0;
    while t0.elapsed().as_secs_f64() < seconds {
        f().map_err(Into::into)?;
        n += 1;
    }
    Ok((n, t0.elapsed().as_secs_f64()))
}
