//! `auditrl deploy`: a trained policy drives one robot (Algorithm 2; see
//! `deploy.rs`), and the trial is written up as in the paper's Tables 5-6.
//!
//! OUT/deploy.md    summary and the trial table (map-frame locations)
//! OUT/trial.csv    the trial table
//! OUT/deploy.json  everything, with the goal results and poses
//! OUT/config.json  the resolved command (seed included)
//! OUT/trial.png    the path on the map
//! OUT/hotspots.png dirt hot spots from the scores (kernel density)

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context};
use auditrl_agents::evaluation::EvalMode;
use auditrl_comms::robot::Ros2Keys;
use auditrl_env::load_map_framed;
use auditrl_env::trial::percent;
use clap::Args;
use serde::Serialize;

use crate::fleet::controller::ControllerSpec;
use crate::report::kde::scored_points;
use crate::report::plots;
use crate::robot::deploy::{run_deploy, DeployConfig, DeployReport};
use crate::zenoh_args::ZenohArgs;

#[derive(Debug, Args, Serialize)]
pub struct DeployArgs {
    /// The trained policy (a run or checkpoint directory).
    #[arg(long, required_unless_present = "baseline")]
    pub checkpoint: Option<PathBuf>,
    /// A heuristic drives the robot instead (random, coverage, wall-follow,
    /// corner, adaptive[:S], bayes).
    #[arg(long, conflicts_with = "checkpoint")]
    pub baseline: Option<String>,
    /// The robot's map (a ROS `map.yaml[@CELL]`, or any map spec).
    #[arg(long)]
    pub map: String,
    /// A PGM dirt layer for a ROS map: the ground truth of skipped
    /// waypoints (default: the near-obstacles dirt model).
    #[arg(long)]
    pub dirt: Option<PathBuf>,
    /// The robot's name: its keys are auditrl/robot/<name>/.
    #[arg(long)]
    pub robot: String,
    /// Speak ROS 2 for goal and pose (`goal_pose`, `amcl_pose`).
    #[arg(long)]
    pub ros2: bool,
    /// ROS 2 namespace of the robot's topics.
    #[arg(long, requires = "ros2")]
    pub namespace: Option<String>,
    /// Goal tolerance, metres.
    #[arg(long, default_value_t = 0.4)]
    pub tolerance: f64,
    /// Goal heading tolerance, radians.
    #[arg(long, default_value_t = 0.2)]
    pub yaw_tolerance: f64,
    /// Stop when the robot says nothing valid for this many seconds.
    #[arg(long, default_value_t = 30.0)]
    pub timeout: f64,
    /// A goal not reached in this many seconds counts as failed.
    #[arg(long, default_value_t = 600.0)]
    pub goal_timeout: f64,
    /// An audit score above this is dirty.
    #[arg(long, default_value_t = 0.25)]
    pub dirty_threshold: f32,
    /// Episode steps (default: the policy's episode limit).
    #[arg(long)]
    pub max_steps: Option<u32>,
    /// Sample actions from the policy instead of greedy + loop guard.
    #[arg(long)]
    pub sample: bool,
    /// No loop guard (pure argmax, exactly Algorithm 2).
    #[arg(long)]
    pub no_guard: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value = "runs/deploy")]
    pub out: PathBuf,
    #[command(flatten)]
    #[serde(skip)]
    pub zenoh: ZenohArgs,
}

fn seconds(what: &str, s: f64) -> anyhow::Result<Duration> {
    Duration::try_from_secs_f64(s).with_context(|| format!("--{what} {s}: not a duration"))
}

pub fn run(a: DeployArgs) -> anyhow::Result<()> {
    let (map, frame) = load_map_framed(&a.map, a.dirt.as_deref())
        .with_context(|| format!("loading map {}", a.map))?;
    let spec = ControllerSpec::from_flags(
        a.checkpoint.as_deref(),
        a.baseline.as_deref(),
        EvalMode::new(a.sample, !a.sample && !a.no_guard),
    )?;
    let mut controller = spec.build(&map, 0, 1, false)?;
    let cfg = DeployConfig {
        goal_tolerance_m: a.tolerance,
        yaw_tolerance: a.yaw_tolerance,
        timeout: seconds("timeout", a.timeout)?,
        goal_timeout: seconds("goal-timeout", a.goal_timeout)?,
        dirty_threshold: a.dirty_threshold,
        max_steps: a.max_steps,
        seed: a.seed,
        ros2: a.ros2.then(|| Ros2Keys::new(a.namespace.as_deref())),
        ..DeployConfig::new(&a.robot)
    };
    if !(0.0..1.0).contains(&cfg.dirty_threshold) {
        bail!(
            "--dirty-threshold must be in [0, 1), got {}",
            cfg.dirty_threshold
        );
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    std::fs::write(a.out.join("config.json"), serde_json::to_string_pretty(&a)?)?;
    tracing::info!(
        seed = a.seed,
        controller = spec.label(),
        map = a.map,
        robot = a.robot,
        ros2 = a.ros2,
        "deploy"
    );
    let map = Arc::new(map);
    let report = run_deploy(
        &mut controller,
        map.clone(),
        frame,
        &a.zenoh.options()?,
        &cfg,
    )?;
    write_report(&a, &map, &report)?;
    println!("{}", summary(&report));
    println!("report: {}", a.out.join("deploy.md").display());
    if !report.complete {
        bail!(
            "{}; the partial report is in {}",
            report.ended,
            a.out.display()
        );
    }
    Ok(())
}

fn summary(r: &DeployReport) -> String {
    let t = &r.trial;
    format!(
        "robot {}: {} waypoints, {} samples, decision accuracy {}, recall {}, {} failed goals, \
         path {:.1} m driven ({:.1} m between waypoints), robot time {:.0} s; ended: {}",
        r.robot,
        t.waypoints.len(),
        t.samples,
        percent(t.decision_accuracy()),
        percent(t.recall()),
        r.failed_goals,
        r.driven_m,
        t.path_length_m,
        r.robot_time_s,
        r.ended
    )
}

fn write_report(
    a: &DeployArgs,
    map: &auditrl_env::GridMap,
    r: &DeployReport,
) -> anyhow::Result<()> {
    let t = &r.trial;
    std::fs::write(a.out.join("deploy.md"), report_markdown(a, r))?;
    std::fs::write(a.out.join("trial.csv"), t.to_csv())?;
    std::fs::write(a.out.join("deploy.json"), serde_json::to_string_pretty(r)?)?;
    plots::trial_map(
        &a.out.join("trial.png"),
        &format!("Robot {} on {}", r.robot, r.map),
        map,
        &[("robot", t)],
    )?;
    let points = scored_points([t]);
    plots::hotspots(
        &a.out.join("hotspots.png"),
        &format!("Dirt hot spots, robot {} on {}", r.robot, r.map),
        map,
        &points,
        map.cell_size as f64,
    )?;
    Ok(())
}

/// `deploy.md`: what drove the robot, the run's totals and its waypoints.
fn report_markdown(a: &DeployArgs, r: &DeployReport) -> String {
    let t = &r.trial;
    let mut md = format!(
        "# Deployment of `{}` on robot {} ({})\n\n{}\n\n",
        match (&a.checkpoint, &a.baseline) {
            (Some(c), _) => c.display().to_string(),
            (None, b) => format!("heuristic {}", b.as_deref().unwrap_or_default()),
        },
        r.robot,
        r.map,
        summary(r)
    );
    let _ = writeln!(
        md,
        "| metric | value |\n|---|---|\n| waypoints | {} |\n| successes | {} |\n| Type-I errors | {} |\n| Type-II errors | {} |\n| decision accuracy | {} |\n| samples | {} |\n| failed goals | {} |\n| path driven (poses) | {:.2} m |\n| path between waypoints | {:.2} m |\n| time taken (robot clock) | {:.1} s |\n| wall time | {:.1} s |\n| episode reward | {:.1} |\n| refused payloads | {} |\n| ended | {} |\n",
        t.waypoints.len(),
        t.successes(),
        t.type_i_errors(),
        t.type_ii_errors(),
        percent(t.decision_accuracy()),
        t.samples,
        r.failed_goals,
        r.driven_m,
        t.path_length_m,
        r.robot_time_s,
        r.wall_time_s,
        r.episode_reward,
        if r.refused.is_empty() {
            "none".to_string()
        } else {
            format!("{:?}", r.refused)
        },
        r.ended,
    );
    let _ = writeln!(
        md,
        "| Waypoint | Location on map (m) | Decision | Score | Result | Goal |\n|---|---|---|---|---|---|"
    );
    for w in &r.waypoints {
        let _ = writeln!(
            md,
            "| W{} | ({:.2}, {:.2}) | {} | {} | {} | {} |",
            w.index,
            w.pose.0,
            w.pose.1,
            w.decision.label(),
            w.score.map_or("-".into(), |s| format!("{s:.2}")),
            w.outcome.label(),
            w.goal_result
        );
    }
    md
}
