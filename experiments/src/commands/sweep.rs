//! `auditrl sweep`: algorithms x seeds, each trained (baselines are not)
//! and evaluated on the maps, then summarised with rliable's statistics.
//!
//! ```text
//! OUT/runs/ALGO-seedS/result.json   one finished run (written atomically)
//! OUT/runs/ALGO-seedS/...           its training run directory
//! OUT/summary.md                    aggregates with 95 % bootstrap CIs, P(X > Y)
//! OUT/results.csv                   every run's curve and final figures (long format)
//! OUT/curves.png, OUT/profiles.png  sample-efficiency curves, performance profiles
//! ```
//!
//! Each run depends only on (algorithm, seed, config), so `--jobs`, `--shard`
//! and `--resume` change when runs happen, never their numbers.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use anyhow::Context as _;
use auditrl_agents::baselines::{Baseline, BASELINES};
use auditrl_agents::checkpoint::{self, write_atomic};
use auditrl_agents::evaluation::{run_baseline, run_trial, EvalMode, TrialSummary};
use auditrl_agents::policy::{ActMode, Policy};
use auditrl_agents::trainer::{TrainConfig, Trainer};
use auditrl_env::{load_map, EnvConfig, Trial};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use crate::config::set_dotted;
use crate::report::sweep::{read_result, summarise, RunResult, TrialSummaryRecord};
use crate::report::tensorboard::{hparams_of, update_scalars, EventWriter};

#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SweepArgs {
    #[command(subcommand)]
    pub action: Option<SweepAction>,
    #[command(flatten)]
    pub run: SweepRunArgs,
}

#[derive(Debug, Subcommand)]
pub enum SweepAction {
    /// Join the results of sweep slices (`--shard`) and summarise them.
    Merge {
        /// Sweep directories to join.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Where the joined sweep goes.
        #[arg(long, default_value = "runs/sweep-merged")]
        out: PathBuf,
        /// Bootstrap resamples.
        #[arg(long, default_value_t = 50_000)]
        reps: usize,
    },
}

#[derive(Debug, Args, Clone)]
pub struct SweepRunArgs {
    /// Algorithms and baselines, comma-separated (ppo, ppo-kl, a2c, vpg,
    /// random, coverage, wall-follow, corner, adaptive, bayes).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "ppo,ppo-kl,a2c,vpg,coverage"
    )]
    pub algos: Vec<String>,
    /// Seeds per algorithm (0 .. N-1).
    #[arg(long, default_value_t = 10)]
    pub seeds: u64,
    /// Maps: each is a task of the statistics.
    #[arg(long, default_value = "paper-1,paper-2,paper-3,paper-4")]
    pub maps: String,
    /// Env steps of training per run.
    #[arg(long, default_value_t = 200_000)]
    pub steps: u64,
    /// Evaluation episodes per map (sampled policy).
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Runs at a time.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Run only slice I of N (`I/N`, 0-based), for a cluster job array.
    #[arg(long)]
    pub shard: Option<String>,
    #[arg(long, default_value = "runs/sweep")]
    pub out: PathBuf,
    /// Continue a sweep: finished runs are kept and skipped.
    #[arg(long)]
    pub resume: bool,
    /// Bootstrap resamples for the confidence intervals.
    #[arg(long, default_value_t = 50_000)]
    pub reps: usize,
    /// Any training config field for every learning run.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

pub fn run(a: SweepArgs) -> anyhow::Result<()> {
    match a.action {
        Some(SweepAction::Merge { dirs, out, reps }) => merge(&dirs, &out, reps),
        None => sweep(&a.run),
    }
}

/// What decides a run's numbers besides its algorithm and seed: maps,
/// steps, evaluation episodes, `--set` and the code that runs them
/// ([`crate::CODE`]; not shards, jobs or threads).
fn settings(a: &SweepRunArgs) -> serde_json::Value {
    serde_json::json!({
        "maps": a.maps, "steps": a.steps, "episodes": a.episodes, "set": a.set,
        "code": crate::CODE,
    })
}

fn settings_hash(a: &SweepRunArgs) -> String {
    crate::config::json_hash(&settings(a))
}

/// Refuses a result made with other settings than `hash`, naming the file
/// and, where the sweep's `sweep.json` says, the settings that differ.
fn check_settings(
    p: &Path,
    r: &RunResult,
    hash: &str,
    now: &serde_json::Value,
) -> anyhow::Result<()> {
    if r.settings_hash == hash {
        return Ok(());
    }
    let recorded = p
        .ancestors()
        .nth(3)
        .map(|root| root.join("sweep.json"))
        .and_then(|f| std::fs::read_to_string(f).ok())
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    let differ: Vec<String> = ["maps", "steps", "episodes", "set", "code"]
        .iter()
        .filter(|k| {
            recorded
                .as_ref()
                .is_some_and(|r| r.get(**k) != now.get(**k))
        })
        .map(|&k| match k {
            "code" => crate::code_differs(recorded.as_ref().and_then(|r| r["code"].as_str())),
            _ => format!("--{k}"),
        })
        .collect();
    let what = if r.settings_hash.is_empty() {
        "an older auditrl that recorded no settings".to_string()
    } else if differ.is_empty() {
        format!("other settings ({})", r.settings_hash)
    } else {
        format!("other {} ({})", differ.join(", "), r.settings_hash)
    };
    anyhow::bail!(
        "{} was made with {what}; these settings are {hash}: runs of different settings are not mixed (use another --out, or the same flags)",
        p.display()
    )
}

fn run_dir(out: &Path, algo: &str, seed: u64) -> PathBuf {
    out.join("runs").join(format!("{algo}-seed{seed}"))
}

/// The runs of a sweep in their fixed order, and this shard's share.
fn plan(a: &SweepRunArgs) -> anyhow::Result<Vec<(String, u64)>> {
    let mut all = Vec::new();
    for algo in &a.algos {
        let known = auditrl_agents::algorithm::ALGORITHMS.contains(&algo.as_str())
            || BASELINES.contains(&algo.as_str());
        if !known {
            anyhow::bail!(
                "--algos: unknown {algo:?}; algorithms {}, baselines {}",
                auditrl_agents::algorithm::ALGORITHMS.join(", "),
                BASELINES.join(", ")
            );
        }
        for seed in 0..a.seeds {
            all.push((algo.clone(), seed));
        }
    }
    let Some(shard) = &a.shard else {
        return Ok(all);
    };
    let (i, n) = shard
        .split_once('/')
        .and_then(|(i, n)| Some((i.parse::<usize>().ok()?, n.parse::<usize>().ok()?)))
        .filter(|&(i, n)| n > 0 && i < n)
        .ok_or_else(|| anyhow::anyhow!("--shard {shard:?}: expected I/N with 0 <= I < N"))?;
    Ok(all
        .into_iter()
        .enumerate()
        .filter(|(k, _)| k % n == i)
        .map(|(_, r)| r)
        .collect())
}

fn sweep(a: &SweepRunArgs) -> anyhow::Result<()> {
    let runs = plan(a)?;
    if a.out.join("runs").exists() && !a.resume {
        anyhow::bail!(
            "{} holds a sweep already: add --resume to continue it, or pick another --out",
            a.out.display()
        );
    }
    std::fs::create_dir_all(a.out.join("runs"))
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let hash = settings_hash(a);
    let total = runs.len();
    let mut todo = Vec::new();
    for (algo, seed) in runs {
        let p = run_dir(&a.out, &algo, seed).join("result.json");
        if p.is_file() {
            check_settings(&p, &read_result(&p)?, &hash, &settings(a))?;
        } else {
            todo.push((algo, seed));
        }
    }
    let args_json = serde_json::json!({
        "algos": a.algos, "seeds": a.seeds, "maps": a.maps, "steps": a.steps,
        "episodes": a.episodes, "shard": a.shard, "set": a.set, "threads": crate::cli::threads(),
        "code": crate::CODE, "settings_hash": hash,
    });
    write_atomic(
        &a.out.join("sweep.json"),
        serde_json::to_string_pretty(&args_json)?.as_bytes(),
    )?;
    tracing::info!(runs = total, jobs = a.jobs, out = %a.out.display(), args = %args_json, "sweep");
    let bar = ProgressBar::new(todo.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} runs {msg}")
            .expect("template"),
    );
    let next = AtomicUsize::new(0);
    let failure: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    std::thread::scope(|s| {
        for _ in 0..a.jobs.max(1) {
            s.spawn(|| loop {
                let k = next.fetch_add(1, Ordering::SeqCst);
                if k >= todo.len() || failure.lock().expect("lock").is_some() {
                    return;
                }
                let (algo, seed) = &todo[k];
                match one_run(a, algo, *seed) {
                    Ok(()) => {
                        bar.inc(1);
                        bar.set_message(format!("{algo} seed {seed} done"));
                    }
                    Err(e) => {
                        *failure.lock().expect("lock") =
                            Some(e.context(format!("run {algo} seed {seed}")));
                        return;
                    }
                }
            });
        }
    });
    bar.finish();
    if let Some(e) = failure.into_inner().expect("lock") {
        return Err(e);
    }
    summarise(&a.out, std::slice::from_ref(&a.out), a.reps)
}

/// Trains (unless a baseline) and evaluates one run; writes its result.json.
fn one_run(a: &SweepRunArgs, algo: &str, seed: u64) -> anyhow::Result<()> {
    let dir = run_dir(&a.out, algo, seed);
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let maps = auditrl_env::expand_list(&a.maps)?;
    let (curve, env_steps, max_reward, per_map) = if let Ok(baseline) = Baseline::by_name(algo) {
        let env = EnvConfig::default();
        let per_map = evaluate(&maps, a.episodes, seed, |map, s| {
            Ok(run_baseline(baseline, map, env, s)?)
        })?;
        (Vec::new(), 0, env.episode.max_reward as f64, per_map)
    } else {
        let (trainer, curve) = train(a, algo, seed, &maps, &dir)?;
        let policy = Policy::load(&dir)?;
        let mode = EvalMode {
            act: ActMode::Sample,
            loop_guard: true,
        };
        let per_map = evaluate(&maps, a.episodes, seed, |map, s| {
            Ok(run_trial(&policy, map, *policy.env_config(), mode, s)?.0)
        })?;
        let max_reward = trainer.config.env.episode.max_reward as f64;
        (curve, trainer.state.env_steps, max_reward, per_map)
    };
    let result = RunResult {
        algo: algo.into(),
        seed,
        settings_hash: settings_hash(a),
        env_steps,
        max_reward,
        curve,
        per_map,
    };
    write_atomic(
        &dir.join("result.json"),
        serde_json::to_string(&result)?.as_bytes(),
    )?;
    Ok(())
}

/// Trains `algo` (its defaults, then `--set`) on the sweep's maps, with
/// its TensorBoard events in `dir` and its checkpoint saved there; returns
/// the trainer and the (env steps, mean episode reward) of every update
/// in which an episode ended.
fn train(
    a: &SweepRunArgs,
    algo: &str,
    seed: u64,
    maps: &[String],
    dir: &Path,
) -> anyhow::Result<(Trainer, Vec<(f64, f64)>)> {
    let mut table = toml::Table::try_from(TrainConfig::with_algorithm(algo)?)?;
    for s in &a.set {
        set_dotted(&mut table, s)?;
    }
    let mut config: TrainConfig = table
        .try_into()
        .map_err(|e: toml::de::Error| anyhow::anyhow!("--set: {e}"))?;
    config.seed = seed;
    config.total_steps = a.steps;
    config.maps = maps.to_vec();
    config.checkpoint_every = 0;
    config.validate()?;
    let mut trainer = Trainer::new(config)?;
    let mut tb = EventWriter::create(dir)?;
    tb.hparams(&hparams_of(&serde_json::json!({
        "algorithm_name": algo, "seed": seed, "config": &trainer.config,
    })))?;
    let mut curve = Vec::new();
    while !trainer.is_done() {
        let r = trainer.run_update()?;
        tb.scalars(r.env_steps, &update_scalars(&r))?;
        if r.reward_mean.is_finite() {
            curve.push((r.env_steps as f64, r.reward_mean));
        }
    }
    tb.flush()?;
    checkpoint::save(&trainer, dir)?;
    Ok((trainer, curve))
}

/// Per map, the summary of `episodes` (at least one) trials that `trial`
/// runs at the evaluation seeds of `seed`.
fn evaluate(
    maps: &[String],
    episodes: usize,
    seed: u64,
    trial: impl Fn(Arc<auditrl_env::GridMap>, u64) -> anyhow::Result<Trial>,
) -> anyhow::Result<BTreeMap<String, TrialSummaryRecord>> {
    let mut per_map = BTreeMap::new();
    for spec in maps {
        let map = Arc::new(load_map(spec)?);
        let trials = (0..episodes.max(1))
            .map(|ep| trial(map.clone(), eval_seed(seed, ep)))
            .collect::<anyhow::Result<Vec<Trial>>>()?;
        per_map.insert(
            spec.clone(),
            TrialSummary::of(&trials.iter().collect::<Vec<_>>()).into(),
        );
    }
    Ok(per_map)
}

/// Evaluation seeds apart from training seeds.
fn eval_seed(seed: u64, episode: usize) -> u64 {
    1_000_000 + seed * 1000 + episode as u64
}

fn merge(dirs: &[PathBuf], out: &Path, reps: usize) -> anyhow::Result<()> {
    std::fs::create_dir_all(out)?;
    summarise(out, dirs, reps)
}
