//! `auditrl env show MAP` and `auditrl env step MAP --actions ...`: the tools
//! a researcher uses to look at a map and check the reward function by hand.

use std::sync::Arc;

use anyhow::Context as _;
use auditrl_env::{load_map, AuditEnv, GridMap};
use auditrl_env::{Cell, StepInfo};
use clap::{Args, Subcommand};
use serde::Serialize;

use crate::config::EnvArgs;

#[derive(Debug, Subcommand)]
pub enum EnvCommand {
    /// Print a map with its dirt.
    Show(ShowArgs),
    /// Play actions and print one JSON line per transition.
    Step(StepArgs),
}

#[derive(Debug, Args)]
pub struct ShowArgs {
    /// A built-in name (paper-1 ... paper-4), a generator spec
    /// (gen:20x20:clusters:seed=7) or a map file.
    pub map: String,
}

#[derive(Debug, Args)]
pub struct StepArgs {
    /// A built-in name, a generator spec or a map file.
    pub map: String,
    /// Comma-separated action indices, a = 2 * move + sample.
    #[arg(long, value_delimiter = ',', required = true)]
    pub actions: Vec<usize>,
    /// Seed of the sensor noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also print each observation.
    #[arg(long)]
    pub obs: bool,
    #[command(flatten)]
    pub env: EnvArgs,
}

pub fn run(cmd: EnvCommand) -> anyhow::Result<()> {
    match cmd {
        EnvCommand::Show(a) => {
            let map = load_map(&a.map)?;
            print!("{}", describe(&map));
            Ok(())
        }
        EnvCommand::Step(a) => step(a),
    }
}

/// A map with its dirt, a header and a legend.
pub fn describe(map: &GridMap) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let dirty: Vec<f32> = map.dirty_cells(0.0).map(|c| map.dirt(c)).collect();
    let mean = if dirty.is_empty() {
        0.0
    } else {
        dirty.iter().sum::<f32>() / dirty.len() as f32
    };
    let _ = writeln!(
        s,
        "{}: {} rows x {} cols of {:.2} m, start {} facing east",
        map.name,
        map.rows(),
        map.cols(),
        map.cell_size,
        map.start()
    );
    let _ = writeln!(
        s,
        "free cells {}, obstacles {}, dirty cells {} (mean level {:.2})",
        map.free_cells().count(),
        map.len() - map.free_cells().count(),
        dirty.len(),
        mean
    );
    let width = map.cols();
    let label = |c: usize| char::from(b'0' + (c % 10) as u8);
    let _ = writeln!(s, "\n     {}", (0..width).map(label).collect::<String>());
    for r in 0..map.rows() {
        let row: String = (0..width)
            .map(|c| map.cell_char(Cell::new(r as u16, c as u16)))
            .collect();
        let _ = writeln!(s, "{r:>4} {row}");
    }
    let _ = writeln!(
        s,
        "\n# obstacle  . clean  1-9 dirt 0.1-0.9  * dirt 1.0  S start (clean)"
    );
    s
}

fn step(a: StepArgs) -> anyhow::Result<()> {
    let map = Arc::new(load_map(&a.map)?);
    let config = a.env.resolve()?;
    let mut env = AuditEnv::new(map, config)?;
    env.reset(Some(a.seed));
    for (i, &action) in a.actions.iter().enumerate() {
        let t = env
            .step(action)
            .with_context(|| format!("action {} of --actions (index {i})", action))?;
        // Serialised directly (not through serde_json::Value) so that f32
        // values print as f32: 0.3, not 0.30000001192092896.
        let line = TransitionLine {
            step: t.info.step,
            position: t.info.waypoint,
            action,
            reward: t.reward,
            terminated: t.terminated,
            truncated: t.truncated,
            info: &t.info,
            obs: a.obs.then_some(t.obs),
        };
        println!("{}", serde_json::to_string(&line)?);
        let done = t.terminated || t.truncated;
        if done && i + 1 < a.actions.len() {
            tracing::info!("episode over after step {}; resetting", i + 1);
            env.reset(None);
        }
    }
    Ok(())
}

/// One line of `env step`'s output.
#[derive(Serialize)]
struct TransitionLine<'a> {
    step: u32,
    position: Cell,
    action: usize,
    reward: f32,
    terminated: bool,
    truncated: bool,
    info: &'a StepInfo,
    #[serde(skip_serializing_if = "Option::is_none")]
    obs: Option<&'a [f32]>,
}
