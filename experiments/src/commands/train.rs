//! `auditrl train`: trains a policy and writes a run directory (see
//! [`crate::training`], the runtime that trains it), or continues one.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use auditrl_agents::checkpoint;
use auditrl_agents::trainer::Trainer;
use clap::Args;

use crate::training::{self, RunOptions, TrainSource};

#[derive(Debug, Args, Clone)]
pub struct TrainArgs {
    #[command(flatten)]
    pub source: TrainSource,
    /// The run directory (default runs/train-seed<S>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue the run in this directory (or from this checkpoint).
    #[arg(long)]
    pub resume: Option<PathBuf>,
    #[command(flatten)]
    pub run: RunOptions,
}

/// Runs `train` and returns the run directory.
pub fn run(a: TrainArgs) -> anyhow::Result<PathBuf> {
    anyhow::ensure!(
        a.source.steps != Some(0),
        "--steps 0: a run trains for at least one env step"
    );
    match &a.resume {
        Some(path) => {
            let (trainer, run_dir) = resumed(&a, path)?;
            training::train_in(trainer, &run_dir, a.run)?;
            Ok(run_dir)
        }
        None => training::train(&a.source, a.out.clone(), a.run),
    }
}

/// A resumed run keeps its own config (in the checkpoint); flags that
/// would change it are refused by name rather than ignored. Only `--steps`
/// (extend or shorten the run), `--out` and `--quiet` apply.
fn refuse_ignored_on_resume(s: &TrainSource) -> anyhow::Result<()> {
    let ignored: Vec<&str> = [
        (s.config.is_some(), "--config"),
        (s.profile != "default", "--profile"),
        (s.algo != "ppo", "--algo"),
        (s.maps.is_some(), "--maps"),
        (s.seed.is_some(), "--seed"),
        (s.robots.is_some(), "--robots"),
        (s.separate_policies, "--separate-policies"),
        (!s.set.is_empty(), "--set"),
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

/// The run `--resume` names, at its last checkpoint (its length changed
/// to `--steps`, if given), and its directory.
fn resumed(a: &TrainArgs, path: &Path) -> anyhow::Result<(Trainer, PathBuf)> {
    refuse_ignored_on_resume(&a.source)?;
    let mut t = checkpoint::resume(path)?;
    if let Some(s) = a.source.steps {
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
