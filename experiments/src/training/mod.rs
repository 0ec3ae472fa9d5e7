//! The training runtime: a config resolved from a profile, a file and
//! `--set` overrides ([`TrainSource`]), and a run directory trained to
//! the end ([`train_in`]):
//!
//! ```text
//! RUN/config.toml         the resolved config (profile, file, --set, flags)
//! RUN/metrics.csv         one row per update: steps, time, rewards, diagnostics
//! RUN/learning_curve.png  mean episode reward against env steps
//! RUN/checkpoints/        see auditrl_agents::checkpoint
//! ```
//!
//! `auditrl train` parses its flags into these; `demo` and `study --train`
//! train through the same functions.

mod metrics;

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use auditrl_agents::checkpoint;
use auditrl_agents::trainer::{TrainConfig, Trainer};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use crate::config::{merge, read_toml, set_dotted, set_value};
use crate::report::tensorboard::{hparams_of, EventWriter};
use metrics::{plot_curve, Metrics};

/// Where a run's config comes from (the `train` command's config flags).
#[derive(Debug, Args, Clone)]
pub struct TrainSource {
    /// A TOML file of TrainConfig fields, over the profile.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// `default` (learns reliably), `paper` (Table 2: lr 1e-3, 16 epochs;
    /// PPO only) or `mission` (the audit mission: time budget, dirt found,
    /// masked actions, generated map pools; see README).
    #[arg(long, default_value = "default")]
    pub profile: String,
    /// The on-policy algorithm: ppo, ppo-kl, a2c or vpg (each with its own
    /// defaults; see README).
    #[arg(long, default_value = "ppo")]
    pub algo: String,
    /// Comma-separated maps (names, generator specs, files).
    #[arg(long)]
    pub maps: Option<String>,
    /// Env steps to train for.
    #[arg(long)]
    pub steps: Option<u64>,
    /// Seeds the network's initialisation, the envs and every update's
    /// sampling and shuffling (the config's `seed`; default 0).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Robots per env: above 1, each env is a fleet sharing its sampled
    /// set, and one policy is trained for all robots (parameter sharing).
    #[arg(long)]
    pub robots: Option<usize>,
    /// With --robots: a separate policy per robot instead of one shared.
    #[arg(long)]
    pub separate_policies: bool,
    /// Any config field, e.g. --set algorithm.update_epochs=16 --set env.reward.clean_sample=-1
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// The flags' defaults, for the commands that train on the way (`demo`,
/// `study --train`): each sets what it needs over these.
impl Default for TrainSource {
    fn default() -> Self {
        Self {
            config: None,
            profile: "default".into(),
            algo: "ppo".into(),
            maps: None,
            steps: None,
            seed: None,
            robots: None,
            separate_policies: false,
            set: Vec::new(),
        }
    }
}

/// How a run is shown and logged as it trains (the `train` command's
/// `--quiet` and `--no-tensorboard`).
#[derive(Debug, Args, Clone, Copy, Default)]
pub struct RunOptions {
    /// No progress bar (logs a line per checkpoint instead).
    #[arg(long)]
    pub quiet: bool,
    /// No TensorBoard event file beside metrics.csv.
    #[arg(long)]
    pub no_tensorboard: bool,
}

/// Trains a new run of `source` in `out` (default `runs/train-seed<S>`)
/// and returns the run directory.
pub fn train(source: &TrainSource, out: Option<PathBuf>, o: RunOptions) -> anyhow::Result<PathBuf> {
    let config = resolve(source)?;
    let run_dir = out.unwrap_or_else(|| PathBuf::from(format!("runs/train-seed{}", config.seed)));
    train_in(Trainer::new(config)?, &run_dir, o)?;
    Ok(run_dir)
}

/// The config a source describes: the profile, then the file, then
/// `--set`, then the named flags.
pub fn resolve(a: &TrainSource) -> anyhow::Result<TrainConfig> {
    let base = TrainConfig::profile_with_algorithm(&a.profile, &a.algo)
        .with_context(|| format!("--profile {} --algo {}", a.profile, a.algo))?;
    let mut table = toml::Table::try_from(&base).context("config as TOML")?;
    if let Some(p) = &a.config {
        let over: toml::Table = read_toml(p)?;
        let named = over.get("algorithm").and_then(|t| t.get("name"));
        if let Some(name) = named.and_then(toml::Value::as_str) {
            switch_algorithm(&mut table, name)
                .with_context(|| format!("{}: [algorithm] name", p.display()))?;
        }
        merge(&mut table, over);
    }
    for s in &a.set {
        if let Some((key, raw)) = s.split_once('=') {
            if let (true, Some(name)) = (key.trim() == "algorithm.name", set_value(raw).as_str()) {
                switch_algorithm(&mut table, name).with_context(|| format!("--set {s}"))?;
            }
        }
        set_dotted(&mut table, s)?;
    }
    if let Some(m) = &a.maps {
        table.insert(
            "maps".into(),
            toml::Value::Array(
                m.split(',')
                    .map(|s| toml::Value::String(s.trim().into()))
                    .collect(),
            ),
        );
    }
    if let Some(s) = a.steps {
        table.insert("total_steps".into(), toml::Value::Integer(s as i64));
    }
    if let Some(s) = a.seed {
        table.insert("seed".into(), toml::Value::Integer(s as i64));
    }
    if let Some(r) = a.robots {
        table.insert("robots".into(), toml::Value::Integer(r as i64));
    }
    if a.separate_policies {
        table.insert("separate_policies".into(), toml::Value::Boolean(true));
    }
    let what = a
        .config
        .as_ref()
        .map(|p| {
            format!(
                "config (profile {}, file {}, --set)",
                a.profile,
                p.display()
            )
        })
        .unwrap_or_else(|| format!("config (profile {}, --set)", a.profile));
    let config: TrainConfig = table
        .try_into()
        .map_err(|e: toml::de::Error| anyhow::anyhow!("{what}: {e}"))?;
    config.validate().with_context(|| what.clone())?;
    Ok(config)
}

/// A file or `--set` that names another algorithm than the profile's
/// starts its `[algorithm]` table from that algorithm's defaults (the
/// shared fields, rollout length and learning rate, stay the profile's;
/// `--algo` takes the algorithm's own): merged over the profile's PPO
/// table, PPO's keys would be unknown fields of the other algorithm.
fn switch_algorithm(table: &mut toml::Table, name: &str) -> anyhow::Result<()> {
    let current = table
        .get("algorithm")
        .and_then(|t| t.get("name"))
        .and_then(toml::Value::as_str);
    if current != Some(name) {
        let defaults = auditrl_agents::algorithm::AlgorithmConfig::by_name(name)?;
        table.insert("algorithm".into(), toml::Value::try_from(defaults)?);
    }
    Ok(())
}

/// Trains `trainer` (new or resumed) to its end in `run_dir`: the resolved
/// config written and logged with the seed, the code and the CPU, the
/// metrics appended, checkpoints on the way; returns the last checkpoint.
pub fn train_in(mut trainer: Trainer, run_dir: &Path, o: RunOptions) -> anyhow::Result<PathBuf> {
    warn_of_held_out_maps(&trainer.config)?;
    std::fs::create_dir_all(run_dir)
        .with_context(|| format!("cannot create {}", run_dir.display()))?;
    let resolved = toml::to_string(&trainer.config)?;
    checkpoint::write_atomic(&run_dir.join("config.toml"), resolved.as_bytes())?;
    tracing::info!(
        seed = trainer.config.seed,
        code = crate::CODE,
        threads = crate::cli::threads(),
        cpu = crate::cpu_vectors(),
        run = %run_dir.display(),
        config = %serde_json::to_string(&trainer.config)?,
        "train"
    );
    let mut metrics = Metrics::open(&run_dir.join("metrics.csv"), trainer.state.update)?;
    if !o.no_tensorboard {
        let mut tb = EventWriter::create(run_dir)?;
        tb.hparams(&hparams_of(&serde_json::to_value(&trainer.config)?))?;
        metrics.tensorboard = Some(tb);
    }
    train_to_end(&mut trainer, run_dir, &mut metrics, o.quiet)?;
    let ck = save_run(&trainer, run_dir, &mut metrics)?;
    let last = metrics.curve.last().map_or(f64::NAN, |p| p.1);
    println!(
        "trained {} env steps in {:.0} s; mean reward of the last {} episodes {:.2}; checkpoint {}",
        trainer.state.env_steps,
        trainer.wall_seconds(),
        trainer.state.recent_rewards.len(),
        last,
        ck.display()
    );
    Ok(ck)
}

/// Training on a map of a held-out suite is allowed (a user's own study
/// may want it) but said: `study` refuses such a policy.
fn warn_of_held_out_maps(config: &TrainConfig) -> anyhow::Result<()> {
    for spec in &config.maps {
        for one in auditrl_env::expand_spec(spec)? {
            if let Some(suite) = auditrl_env::suite::held_out_in(&one) {
                tracing::warn!(
                    map = one,
                    suite,
                    "training on a map of a held-out suite: this policy's figures on that suite are no result (`study` refuses it)"
                );
            }
        }
    }
    Ok(())
}

/// Updates until the run's steps are done, with a checkpoint, the metrics
/// flushed and the learning curve drawn every `checkpoint_every` updates.
/// A failed update keeps the last good checkpoint and says where.
fn train_to_end(
    trainer: &mut Trainer,
    run_dir: &Path,
    metrics: &mut Metrics,
    quiet: bool,
) -> anyhow::Result<()> {
    let total = trainer.config.num_updates() * trainer.config.batch_size() as u64;
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(total)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps ({per_sec}) {msg}",
        )
        .expect("template")
        .progress_chars("=> "),
    );
    bar.set_position(trainer.state.env_steps);
    let every = trainer.config.checkpoint_every;
    while !trainer.is_done() {
        let rec = match trainer.run_update() {
            Ok(r) => r,
            Err(e) => {
                bar.abandon();
                metrics.flush()?;
                plot_curve(run_dir, &metrics.curve);
                return Err(anyhow::Error::new(e).context(format!(
                    "training stopped at update {}; the last good checkpoint is kept in {}",
                    trainer.state.update + 1,
                    run_dir.join("checkpoints").display()
                )));
            }
        };
        metrics.write(&rec)?;
        bar.set_position(rec.env_steps);
        bar.set_message(format!("reward {:.2}", rec.reward_mean));
        if every > 0 && rec.update % every == 0 && !trainer.is_done() {
            save_run(trainer, run_dir, metrics)?;
            if quiet {
                tracing::info!(
                    update = rec.update,
                    steps = rec.env_steps,
                    reward = rec.reward_mean,
                    "checkpoint"
                );
            }
        }
    }
    bar.finish();
    Ok(())
}

/// A checkpoint, the metrics flushed and the learning curve drawn: the
/// run directory as it stands; returns the checkpoint's path.
fn save_run(trainer: &Trainer, run_dir: &Path, metrics: &mut Metrics) -> anyhow::Result<PathBuf> {
    let ck = checkpoint::save(trainer, run_dir)?;
    metrics.flush()?;
    plot_curve(run_dir, &metrics.curve);
    Ok(ck)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Flags {
        #[command(flatten)]
        source: TrainSource,
    }

    #[test]
    fn the_default_source_is_the_flags_defaults() {
        let parsed = Flags::try_parse_from(["train"]).unwrap().source;
        assert_eq!(
            format!("{parsed:?}"),
            format!("{:?}", TrainSource::default())
        );
    }
}
