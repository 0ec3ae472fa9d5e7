//! `auditrl study`: the audit benchmark in one command (see `study/`).
//! Trains the seeds of each `--train` configuration (or takes `--learned`
//! checkpoints), runs every controller's missions on the held-out suite and
//! writes `summary.md`, the plots and one JSON file per mission.

use std::path::{Path, PathBuf};

use anyhow::Context;
use auditrl_agents::baselines::BASELINES;
use auditrl_env::EnvConfig;
use clap::Args;

use crate::study::{self, StudyPlan};
use crate::training::{self, RunOptions, TrainSource};

#[derive(Debug, Args)]
pub struct StudyArgs {
    /// The held-out suite (see README: nothing in it is ever trained or
    /// tuned on).
    #[arg(long, default_value = "heldout-v1", conflicts_with = "maps")]
    pub suite: String,
    /// Any other map list instead of the suite (names, `gen:` specs with
    /// seed ranges, files, `suite:NAME`).
    #[arg(long)]
    pub maps: Option<String>,
    /// `NAME=DIR,DIR,...`: a learned configuration, one checkpoint (or run
    /// directory) per training seed; repeatable.
    #[arg(long, value_name = "NAME=DIRS")]
    pub learned: Vec<String>,
    /// `NAME=FILE.toml`: train `--seeds` seeds of this train config (seed
    /// k = 0, 1, ...) under OUT/train/NAME/, then study them; repeatable.
    #[arg(long, value_name = "NAME=FILE")]
    pub train: Vec<String>,
    /// The profile every `--train` file is laid over (as `train
    /// --profile`): `default`, `paper` or `mission`.
    #[arg(long, default_value = "default")]
    pub profile: String,
    /// The heuristics to run.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "random,coverage,wall-follow,corner,adaptive,bayes"
    )]
    pub baselines: Vec<String>,
    /// Fleet sizes.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8")]
    pub robots: Vec<usize>,
    /// Seeds per controller (training seeds of a learned configuration).
    #[arg(long, default_value_t = 5)]
    pub seeds: usize,
    /// The time budget as a share of T_cov (one coverage robot's time to
    /// sample every free cell of the map).
    #[arg(long, default_value_t = 1.0 / 3.0)]
    pub budget: f64,
    /// How long each mission runs, as a share of T_cov (for the times to
    /// 50 % and 90 % recall).
    #[arg(long, default_value_t = 1.5)]
    pub horizon: f64,
    /// Learned controllers act greedily with the loop guard (the
    /// deployment mode) instead of sampling pi(a|s).
    #[arg(long)]
    pub greedy: bool,
    /// The sensor and motion model of every controller (an EnvConfig
    /// TOML; default the paper's).
    #[arg(long)]
    pub env_config: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Missions (and trainings) run at once.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// `I/N`: run only every N-th mission from the I-th (0-based); run the
    /// same command without it once every shard is in OUT for the summary.
    #[arg(long)]
    pub shard: Option<String>,
    #[arg(long, default_value = "runs/study")]
    pub out: PathBuf,
    /// Train the `--train` seeds and stop (before a sharded run: shards
    /// only use checkpoints, they never train).
    #[arg(long, conflicts_with = "shard")]
    pub train_only: bool,
    /// Write the summary of the missions in OUT again, with this build's
    /// report: the plan is OUT's `study.json`, no mission runs (missions of
    /// other code are read, not resumed), and every mission must be there.
    #[arg(long, conflicts_with_all = ["shard", "train_only"])]
    pub report_only: bool,
}

fn parse_shard(s: &str) -> anyhow::Result<(usize, usize)> {
    let bad = || anyhow::anyhow!("--shard {s:?}: expected I/N with 0 <= I < N");
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let (i, n): (usize, usize) = (i.parse().map_err(|_| bad())?, n.parse().map_err(|_| bad())?);
    if i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

fn name_value<'a>(flag: &str, s: &'a str) -> anyhow::Result<(&'a str, &'a str)> {
    s.split_once('=')
        .filter(|(n, v)| !n.is_empty() && !v.is_empty())
        .with_context(|| format!("--{flag} {s:?}: expected NAME=..."))
}

/// Trains seed 0..seeds of each `--train` config not trained yet, `--jobs`
/// at a time; returns (name, one run directory per seed).
fn train_all(a: &StudyArgs) -> anyhow::Result<Vec<(String, Vec<PathBuf>)>> {
    let mut out = Vec::new();
    let mut todo: Vec<(String, PathBuf, u64, PathBuf)> = Vec::new();
    for t in &a.train {
        let (name, file) = name_value("train", t)?;
        let file = PathBuf::from(file);
        anyhow::ensure!(
            file.exists(),
            "--train {name}: {} not found",
            file.display()
        );
        let dirs: Vec<PathBuf> = (0..a.seeds)
            .map(|k| a.out.join("train").join(name).join(format!("seed-{k}")))
            .collect();
        for (k, dir) in dirs.iter().enumerate() {
            if !dir.join("trained").exists() {
                anyhow::ensure!(
                    a.shard.is_none(),
                    "--train {name}: seed {k} is not trained in {}; shards do not train (they would \
                     train the same seeds at once): run the same command with --train-only first",
                    dir.display()
                );
                todo.push((name.to_string(), file.clone(), k as u64, dir.clone()));
            }
        }
        out.push((name.to_string(), dirs));
    }
    study::in_parallel(a.jobs, todo.len(), |i| {
        let (name, file, seed, dir) = &todo[i];
        tracing::info!(config = name, seed, out = %dir.display(), "study: training");
        let source = TrainSource {
            config: Some(file.clone()),
            profile: a.profile.clone(),
            seed: Some(*seed),
            ..TrainSource::default()
        };
        let quiet = RunOptions {
            quiet: true,
            ..RunOptions::default()
        };
        training::train(&source, Some(dir.clone()), quiet)
            .and_then(|_| Ok(std::fs::write(dir.join("trained"), b"")?))
            .with_context(|| format!("--train {name}, seed {seed}"))
    })?;
    Ok(out)
}

/// The plan the flags describe (training first, so its checkpoints are in).
fn plan(a: &StudyArgs) -> anyhow::Result<StudyPlan> {
    let maps_spec = a
        .maps
        .clone()
        .unwrap_or_else(|| format!("suite:{}", a.suite));
    let maps = auditrl_env::expand_list(&maps_spec)?;
    anyhow::ensure!(!maps.is_empty(), "--maps {maps_spec:?} names no map");
    for h in &a.baselines {
        anyhow::ensure!(
            auditrl_agents::baselines::Baseline::by_name(h).is_ok(),
            "--baselines: unknown heuristic {h:?}; known: {}",
            BASELINES.join(", ")
        );
    }
    let env = match &a.env_config {
        Some(p) => crate::config::read_toml::<EnvConfig>(p)?,
        None => EnvConfig::default(),
    };
    env.validate()?;
    let mut learned = Vec::new();
    for l in &a.learned {
        let (name, dirs) = name_value("learned", l)?;
        learned.push((
            name.to_string(),
            dirs.split(',').map(|d| PathBuf::from(d.trim())).collect(),
        ));
    }
    // Check what can be checked before hours of training.
    let mut p = StudyPlan {
        maps_spec,
        maps,
        learned,
        heuristics: a.baselines.clone(),
        robots: a.robots.clone(),
        seeds: a.seeds,
        budget: a.budget,
        horizon: a.horizon,
        sample: !a.greedy,
        seed: a.seed,
        env,
        code: crate::CODE.into(),
        checkpoints: Vec::new(),
    };
    p.check()?;
    p.learned.extend(train_all(a)?);
    p.check()?;
    p.record_checkpoints()?;
    Ok(p)
}

pub fn run(a: StudyArgs) -> anyhow::Result<()> {
    let shard = a.shard.as_deref().map(parse_shard).transpose()?;
    anyhow::ensure!(a.jobs >= 1, "--jobs 0: at least one mission at a time");
    if a.report_only {
        return report_only(&a.out);
    }
    let plan = plan(&a)?;
    if a.train_only {
        println!("trained: {:?}", plan.learned);
        return Ok(());
    }
    study::open_or_check(&a.out, &plan)?;
    tracing::info!(
        out = %a.out.display(),
        hash = plan.hash(),
        plan = %serde_json::to_string(&plan)?,
        "study"
    );
    let todo = study::shard_of(plan.missions(), shard);
    let started = std::time::Instant::now();
    let ran = study::run_missions(&a.out, &plan, &todo, a.jobs)?;
    println!(
        "{ran} missions run in {:.0} s ({} of this {} were done already)",
        started.elapsed().as_secs_f64(),
        todo.len() - ran,
        if shard.is_some() { "shard" } else { "study" }
    );
    let (records, missing) = study::read_records(&a.out, &plan)?;
    if missing > 0 {
        println!(
            "{missing} of {} missions are not in {} yet (other shards?): run the same command \
             without --shard once they are, for the summary",
            plan.missions().len(),
            a.out.display()
        );
        return Ok(());
    }
    summarise(&a.out, &plan, &records)
}

fn summarise(out: &Path, plan: &StudyPlan, records: &[study::MissionRecord]) -> anyhow::Result<()> {
    let summary = study::summary::write(out, plan, records)?;
    println!("{summary}");
    println!("summary: {}", out.join("summary.md").display());
    Ok(())
}

/// `--report-only`: the summary of OUT's missions, by this build.
fn report_only(out: &Path) -> anyhow::Result<()> {
    let plan = study::read_plan(out)?;
    let (records, missing) = study::read_records(out, &plan)?;
    anyhow::ensure!(
        missing == 0,
        "{missing} of {} missions of {} are missing: run the study to the end first",
        plan.missions().len(),
        out.join("study.json").display()
    );
    summarise(out, &plan, &records)
}
