//! A run's `metrics.csv` (and its TensorBoard scalars) and learning curve.

use std::io::Write as _;
use std::path::Path;

use anyhow::Context as _;
use auditrl_agents::checkpoint;
use auditrl_agents::trainer::UpdateRecord;

use crate::report::plots::{line_chart, Series};
use crate::report::tensorboard::{update_scalars, EventWriter};

/// Draws `learning_curve.png`; a plot that fails is a warning, not a
/// failed run.
pub(super) fn plot_curve(run_dir: &Path, curve: &[(f64, f64)]) {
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
pub(super) struct Metrics {
    file: std::io::BufWriter<std::fs::File>,
    header_written: bool,
    pub(super) curve: Vec<(f64, f64)>,
    /// The same rows as TensorBoard scalars, at step = env steps.
    pub(super) tensorboard: Option<EventWriter>,
}

const BASE_COLUMNS: &str = "update,env_steps,wall_seconds,steps_per_second,learning_rate,episodes,reward_mean,reward_min,reward_max";

impl Metrics {
    pub(super) fn open(path: &Path, keep_through_update: u64) -> anyhow::Result<Self> {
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

    pub(super) fn write(&mut self, r: &UpdateRecord) -> anyhow::Result<()> {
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

    pub(super) fn flush(&mut self) -> anyhow::Result<()> {
        self.file.flush()?;
        if let Some(tb) = &mut self.tensorboard {
            tb.flush()?;
        }
        Ok(())
    }
}
