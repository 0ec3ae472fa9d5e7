//! `auditrl train`: trains a policy and writes a run directory:
//!
//! ```text
//! RUN/config.toml         the resolved config (profile, file, --set, flags)
//! RUN/metrics.csv         one row per update: steps, time, rewards, diagnostics
//! RUN/learning_curve.png  mean episode reward against env steps
//! RUN/checkpoints/        see auditrl_agents::checkpoint
//! ```

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use auditrl_agents::checkpoint;
use auditrl_agents::trainer::{TrainConfig, Trainer, UpdateRecord};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use crate::config::{merge, read_toml, set_dotted, set_value};
use crate::report::plots::{line_chart, Series};
use crate::report::tensorboard::{hparams_of, update_scalars, EventWriter};

#[derive(Debug, Args, Clone)]
pub struct TrainArgs {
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
    #[arg(long)]
    pub seed: Option<u64>,
    /// Robots per env: above 1, each env is a fleet sharing its sampled
    /// set, and one policy is trained for all robots (parameter sharing).
    #[arg(long)]
    pub robots: Option<usize>,
    /// With --robots: a separate policy per robot instead of one shared.
    #[arg(long)]
    pub separate_policies: bool,
    /// The run directory (default runs/train-seed<S>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Any config field, e.g. --set algorithm.update_epochs=16 --set env.reward.clean_sample=-1
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Continue the run in this directory (or from this checkpoint).
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// No progress bar (logs a line per checkpoint instead).
    #[arg(long)]
    pub quiet: bool,
    /// No TensorBoard event file beside metrics.csv.
    #[arg(long)]
    pub no_tensorboard: bool,
}

/// The flags' defaults, for the commands that train on the way (`demo`,
/// `study --train`): each sets what it needs over these.
impl Default for TrainArgs {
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
            out: None,
            set: Vec::new(),
            resume: None,
            quiet: false,
            no_tensorboard: false,
        }
    }
}

/// The config the flags describe.
pub fn resolve(a: &TrainArgs) -> anyhow::Result<TrainConfig> {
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

/// A resumed run keeps its own config (in the checkpoint); flags that
/// would change it are refused by name rather than ignored. Only `--steps`
/// (extend or shorten the run), `--out` and `--quiet` apply.
fn refuse_ignored_on_resume(a: &TrainArgs) -> anyhow::Result<()> {
    let ignored: Vec<&str> = [
        (a.config.is_some(), "--config"),
        (a.profile != "default", "--profile"),
        (a.algo != "ppo", "--algo"),
        (a.maps.is_some(), "--maps"),
        (a.seed.is_some(), "--seed"),
        (a.robots.is_some(), "--robots"),
        (a.separate_policies, "--separate-policies"),
        (!a.set.is_empty(), "--set"),
    ]
    .into_iter()
    .filter_map(|(given, name)| given.then_some(name))
    .collect();
    anyhow::ensure!(
        ignored.is_empty(),
        "--resume continues a run with the config in its checkpoint; {} would be ignored (only --steps, --out and --quiet apply to a resume)",
        ignored.join(", ")
    );
    Ok(())
}

/// Runs `train` and returns the run directory.
pub fn run(a: TrainArgs) -> anyhow::Result<PathBuf> {
    anyhow::ensure!(
        a.steps != Some(0),
        "--steps 0: a run trains for at least one env step"
    );
    let (mut trainer, run_dir) = match &a.resume {
        Some(path) => resumed(&a, path)?,
        None => {
            let config = resolve(&a)?;
            let run_dir = a
                .out
                .clone()
                .unwrap_or_else(|| PathBuf::from(format!("runs/train-seed{}", config.seed)));
            (Trainer::new(config)?, run_dir)
        }
    };
    warn_of_held_out_maps(&trainer.config)?;
    std::fs::create_dir_all(&run_dir)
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
    if !a.no_tensorboard {
        let mut tb = EventWriter::create(&run_dir)?;
        tb.hparams(&hparams_of(&serde_json::to_value(&trainer.config)?))?;
        metrics.tensorboard = Some(tb);
    }
    train_to_end(&mut trainer, &run_dir, &mut metrics, a.quiet)?;
    let ck = save_run(&trainer, &run_dir, &mut metrics)?;
    let last = metrics.curve.last().map_or(f64::NAN, |p| p.1);
    println!(
        "trained {} env steps in {:.0} s; mean reward of the last {} episodes {:.2}; checkpoint {}",
        trainer.state.env_steps,
        trainer.wall_seconds(),
        trainer.state.recent_rewards.len(),
        last,
        ck.display()
    );
    Ok(run_dir)
}

/// The run `--resume` names, at its last checkpoint (its length changed
/// to `--steps`, if given), and its directory.
fn resumed(a: &TrainArgs, path: &Path) -> anyhow::Result<(Trainer, PathBuf)> {
    refuse_ignored_on_resume(a)?;
    let mut t = checkpoint::resume(path)?;
    if let Some(s) = a.steps {
        t.set_total_steps(s).context("--steps")?;
    }
    let ck = checkpoint::resolve(path)?;
    let run_dir = a.out.clone().unwrap_or_else(|| {
        ck.parent()
            .and_then(Path::parent)
            .unwrap_or(path)
            .to_path_buf()
    });
    tracing::info!(from = %ck.display(), update = t.state.update, "resuming");
    Ok((t, run_dir))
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

fn plot_curve(run_dir: &Path, curve: &[(f64, f64)]) {
    let s = Series {
        name: "mean episode reward".into(),
        points: curve.to_vec(),
        band: None,
    };
    let path = run_dir.join("learning_curve.png");
    if let Err(e) = line_chart(
        &path,
        "Learning curve",
        "env steps",
        "mean episode reward",
        &[s],
    ) {
        tracing::warn!("cannot draw {}: {e:#}", path.display());
    }
}

/// `metrics.csv`, appended to; on resume, rows after the checkpoint are
/// dropped first (they belong to the lost part of the run).
struct Metrics {
    file: std::io::BufWriter<std::fs::File>,
    header_written: bool,
    curve: Vec<(f64, f64)>,
    /// The same rows as TensorBoard scalars, at step = env steps.
    tensorboard: Option<EventWriter>,
}

const BASE_COLUMNS: &str = "update,env_steps,wall_seconds,steps_per_second,learning_rate,episodes,reward_mean,reward_min,reward_max";

impl Metrics {
    fn open(path: &Path, keep_through_update: u64) -> anyhow::Result<Self> {
        let mut kept = String::new();
        let mut curve = Vec::new();
        if keep_through_update > 0 {
            if let Ok(old) = std::fs::read_to_string(path) {
                for (i, line) in old.lines().enumerate() {
                    let cols: Vec<&str> = line.split(',').collect();
                    let keep = i == 0
                        || cols
                            .first()
                            .and_then(|u| u.parse::<u64>().ok())
                            .is_some_and(|u| u <= keep_through_update);
                    if keep {
                        kept.push_str(line);
                        kept.push('\n');
                        if i > 0 {
                            if let (Some(x), Some(y)) = (
                                cols.get(1).and_then(|v| v.parse().ok()),
                                cols.get(6).and_then(|v| v.parse().ok()),
                            ) {
                                curve.push((x, y));
                            }
                        }
                    }
                }
            }
        }
        checkpoint::write_atomic(path, kept.as_bytes())?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        Ok(Self {
            file: std::io::BufWriter::new(file),
            header_written: !kept.is_empty(),
            curve,
            tensorboard: None,
        })
    }

    fn write(&mut self, r: &UpdateRecord) -> anyhow::Result<()> {
        if !self.header_written {
            let extra: Vec<&str> = r.stats.iter().map(|(k, _)| *k).collect();
            writeln!(self.file, "{BASE_COLUMNS},{}", extra.join(","))?;
            self.header_written = true;
        }
        write!(
            self.file,
            "{},{},{:.3},{:.1},{:.6e},{},{:.4},{:.4},{:.4}",
            r.update,
            r.env_steps,
            r.wall_seconds,
            r.steps_per_second,
            r.learning_rate,
            r.episodes,
            r.reward_mean,
            r.reward_min,
            r.reward_max
        )?;
        for (_, v) in &r.stats {
            write!(self.file, ",{v:.6}")?;
        }
        writeln!(self.file)?;
        self.curve.push((r.env_steps as f64, r.reward_mean));
        if let Some(tb) = &mut self.tensorboard {
            tb.scalars(r.env_steps, &update_scalars(r))?;
        }
        Ok(())
    }

    fn flush(&mut self) -> anyhow::Result<()> {
        self.file.flush()?;
        if let Some(tb) = &mut self.tensorboard {
            tb.flush()?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Flags {
        #[command(flatten)]
        train: TrainArgs,
    }

    #[test]
    fn the_default_args_are_the_flags_defaults() {
        let parsed = Flags::try_parse_from(["train"]).unwrap().train;
        assert_eq!(format!("{parsed:?}"), format!("{:?}", TrainArgs::default()));
    }
}
