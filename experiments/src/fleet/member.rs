//! One robot of a fleet mission in its own process (`auditrl agent
//! --checkpoint` or `--baseline`, started by `auditrl fleet --processes`):
//! the same robot and step as in `mission.rs` (`audit_robot.rs`), but on
//! the wall clock and over the network as it comes, instead of a
//! discrete-event interleaving.
//!
//! Each step the robot takes in what it heard (samples: the cell is
//! sampled in its observation; poses: where the others stand), stops if
//! the fleet's recall target is reached or its budget spent, acts (a
//! sample of a cell it knows sampled is vetoed; a move into another
//! robot's last known cell is a collision), publishes its pose and sample
//! when the action starts (the sample stamped with the time it completes,
//! as in `mission.rs`), then sleeps until the action is done: the paper's
//! motion model in mission seconds, `speedup` of them per wall second.
//!
//! It prints one JSON line per step (`StepLine`) and a last one when it
//! stops (`DoneLine`), which is all `fleet --processes` needs to write the
//! mission up, even for a robot whose process was killed.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::Context;
use auditrl_comms::{FleetLink, Heard, RobotId, ZenohLink};
use auditrl_env::{fleet_starts, Cell, GridMap, WaypointRecord};
use clap::Args;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

use crate::commands::agent::print_json;
use crate::fleet::audit_robot::AuditRobot;
use crate::fleet::controller::Controller;

#[derive(Debug, Clone, Args)]
pub struct MemberArgs {
    /// Start cell `ROW,COL` (default: the fleet's start cells, by id).
    #[arg(long)]
    pub start: Option<String>,
    /// Mission seconds per wall second.
    #[arg(long, default_value_t = 20.0)]
    pub speedup: f64,
    /// Steps this robot may take (default: twice the map's free cells, or
    /// no limit with a time budget).
    #[arg(long)]
    pub budget: Option<u32>,
    /// Mission seconds this robot may spend.
    #[arg(long)]
    pub time_budget: Option<f64>,
    /// Stop once the fleet has sampled this share of the dirty cells.
    #[arg(long, default_value_t = 0.9)]
    pub recall: f64,
    /// Mission time at which this robot starts (a restarted robot goes on
    /// from where it stopped).
    #[arg(long, default_value_t = 0.0)]
    pub clock_offset: f64,
    /// Sample actions from the policy instead of greedy + loop guard.
    #[arg(long)]
    pub sample_actions: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// One step of a robot, as printed.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StepLine {
    pub event: String,
    pub robot: RobotId,
    /// Mission time when the step completes, seconds.
    pub time: f64,
    pub record: WaypointRecord,
    pub truly_dirty: bool,
    pub vetoed: bool,
    /// Samples of others taken in so far.
    pub heard: usize,
    /// The fleet's members as this robot saw them at this step.
    pub members: Vec<RobotId>,
    pub messages: u64,
    pub bytes: u64,
    /// The (epoch, seq) the link gave this step's sample, if it sampled.
    #[serde(default)]
    pub sample_id: Option<(u64, u64)>,
}

/// The last line of a robot that stopped by itself.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DoneLine {
    pub event: String,
    pub robot: RobotId,
    pub time: f64,
    pub steps: u32,
    pub reason: String,
    pub messages: u64,
    pub bytes: u64,
    pub drops: u64,
    /// The fleet's set as this robot holds it when done: per source
    /// (robot, epoch), how many of its samples.
    #[serde(default)]
    pub held: Vec<(RobotId, u64, u64)>,
}

/// Its line once it has joined and synced: what it recovered.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SyncedLine {
    pub event: String,
    pub robot: RobotId,
    pub members: Vec<RobotId>,
    /// Samples of the fleet's set it holds (recovered at join).
    pub samples: usize,
    pub digest: String,
}

fn parse_cell(s: &str) -> anyhow::Result<Cell> {
    let (r, c) = s
        .split_once(',')
        .with_context(|| format!("--start {s:?}: expected ROW,COL"))?;
    Ok(Cell::new(
        r.trim()
            .parse()
            .with_context(|| format!("--start {s:?}: row"))?,
        c.trim()
            .parse()
            .with_context(|| format!("--start {s:?}: col"))?,
    ))
}

/// Waits for the fleet's members and the join sync (a restarted robot
/// recovers the fleet's set here) and prints what it holds.
fn join(link: &ZenohLink, fleet_size: usize) -> anyhow::Result<()> {
    let id = link.robot();
    if fleet_size > 1
        && !link.wait_until(Duration::from_secs(30), |v| v.members.len() >= fleet_size)
    {
        tracing::warn!(
            "robot {id}: only {:?} joined within 30 s; starting anyway",
            link.members()
        );
    }
    if !link.wait_until(Duration::from_secs(10), |v| v.syncing == 0) {
        tracing::warn!("robot {id}: the join sync did not finish in 10 s");
    }
    // A second session under a live robot's id stops before its first step.
    link.check_unique()
        .with_context(|| format!("robot {id} is already in the fleet"))?;
    let set = link.sampled_set();
    print_json(&SyncedLine {
        event: "synced".into(),
        robot: id,
        members: link.members(),
        samples: set.sample_count(),
        digest: format!("{:016x}", set.digest()),
    })
}

/// Runs one robot of a fleet mission until it stops, printing a line per
/// step and a last one, then stays `linger` wall seconds to serve the
/// fleet's set to whoever joins late.
pub fn run(
    a: &MemberArgs,
    link: &mut ZenohLink,
    map: GridMap,
    controller: Controller,
    fleet_size: usize,
    linger: f64,
) -> anyhow::Result<()> {
    check(a)?;
    let map = Arc::new(map);
    let id = link.robot();
    let env_cfg = controller.mission_env(&auditrl_env::EnvConfig::default());
    let start = start_cell(a, &map, id, fleet_size)?;
    let budget = crate::fleet::mission::step_budget(a.budget, a.time_budget, &map);
    let dirty = map.dirty_cells(env_cfg.sensor.dirty_threshold).collect();
    join(link, fleet_size)?;
    let robot = AuditRobot::new(id, map, env_cfg, controller, start, a.seed)?;
    let mut member = Member {
        a,
        budget,
        dirty,
        others: BTreeMap::new(),
        t0: Instant::now(),
        robot,
    };
    let reason = loop {
        let members = member.listen(link);
        let now = member.clock(Instant::now());
        if let Some(reason) = member.stop_reason(now) {
            break reason;
        }
        let done_at = member.step(link, members, now)?;
        member.sleep_until(done_at);
    };
    let now = member.clock(Instant::now());
    report_done(link, id, now, member.robot.steps, reason)?;
    let end = Instant::now() + Duration::from_secs_f64(linger.max(0.0));
    while Instant::now() < end {
        let _ = link.receive();
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}

fn check(a: &MemberArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.speedup.is_finite() && a.speedup > 0.0,
        "--speedup must be a positive number, got {}",
        a.speedup
    );
    if let Some(t) = a.time_budget {
        anyhow::ensure!(
            t.is_finite() && t > 0.0,
            "--time-budget must be a positive number of mission seconds, got {t}"
        );
    }
    Ok(())
}

/// `--start`, or the fleet's start cell for this robot's id.
fn start_cell(
    a: &MemberArgs,
    map: &GridMap,
    id: RobotId,
    fleet_size: usize,
) -> anyhow::Result<Cell> {
    let start = match &a.start {
        Some(s) => parse_cell(s)?,
        None => fleet_starts(map, fleet_size.max(id as usize + 1))?[id as usize],
    };
    anyhow::ensure!(
        map.contains(start) && !map.is_obstacle(start),
        "--start {start} is not a free cell of {}",
        map.name
    );
    Ok(start)
}

/// A robot process's state between steps.
struct Member<'a> {
    a: &'a MemberArgs,
    budget: Option<u32>,
    /// The map's truly dirty cells, for the fleet's recall target.
    dirty: Vec<Cell>,
    /// Where the other members last said they stood.
    others: BTreeMap<RobotId, Cell>,
    /// The wall time its mission clock started (after the join, once its
    /// robot is built).
    t0: Instant,
    robot: AuditRobot,
}

impl Member<'_> {
    /// Mission seconds at wall time `t`.
    fn clock(&self, t: Instant) -> f64 {
        self.a.clock_offset + t.duration_since(self.t0).as_secs_f64() * self.a.speedup
    }

    /// Takes in what reached it (samples into its observation, the
    /// others' poses) and returns the members as it sees them.
    fn listen(&mut self, link: &mut ZenohLink) -> Vec<RobotId> {
        for h in link.receive() {
            match h {
                Heard::Sample { sample, .. } => self.robot.hear(&sample),
                Heard::Pose { robot, pose } => {
                    self.others.insert(robot, pose.cell);
                }
            }
        }
        let members = link.members();
        let id = link.robot();
        self.others.retain(|r, _| members.contains(r) && *r != id);
        members
    }

    /// Why it stops at mission time `now`, if it does: the fleet's recall
    /// target, its steps or its time spent.
    fn stop_reason(&self, now: f64) -> Option<String> {
        let found = self
            .dirty
            .iter()
            .filter(|&&c| self.robot.env.is_sampled(c))
            .count();
        if !self.dirty.is_empty() && found as f64 / self.dirty.len() as f64 >= self.a.recall {
            return Some(format!(
                "recall target {:.0} % reached",
                self.a.recall * 100.0
            ));
        }
        if self.budget.is_some_and(|b| self.robot.steps >= b) {
            return Some("budget spent".to_string());
        }
        (self.a.time_budget)
            .filter(|&t| now >= t)
            .map(|t| format!("time budget of {t:.0} s spent"))
    }

    /// Acts at mission time `started`, publishes its pose and sample as
    /// the action starts (the sample stamped with the time it completes),
    /// prints the step and returns that time.
    fn step(
        &mut self,
        link: &mut ZenohLink,
        members: Vec<RobotId>,
        started: f64,
    ) -> anyhow::Result<f64> {
        let occupied: Vec<Cell> = self.others.values().copied().collect();
        let step = self.robot.step(&occupied)?;
        let to = step.info.waypoint;
        let done_at = started + step.seconds;
        let (x, y) = self.robot.env.map().cell_centre(to);
        link.publish_pose(to, [x, y, 0.0], started)?;
        let sample_id = match step.info.score {
            Some(score) => {
                let s = link.publish_sample(to, score, done_at)?;
                Some((s.epoch, s.seq))
            }
            None => None,
        };
        let traffic = link.traffic();
        print_json(&StepLine {
            event: "step".into(),
            robot: link.robot(),
            time: done_at,
            record: *self.robot.trial.waypoints.last().context("a waypoint")?,
            truly_dirty: step.info.truly_dirty,
            vetoed: step.vetoed,
            heard: self.robot.heard,
            members,
            messages: traffic.messages,
            bytes: traffic.payload_bytes,
            sample_id,
        })?;
        Ok(done_at)
    }

    /// Sleeps until mission time `t` in wall time: the action takes as
    /// long as the motion model says, `speedup` times faster.
    fn sleep_until(&self, t: f64) {
        let wall = Duration::from_secs_f64(((t - self.a.clock_offset) / self.a.speedup).max(0.0));
        let wake = self.t0 + wall;
        let now = Instant::now();
        if wake > now {
            std::thread::sleep(wake - now);
        }
    }
}

/// The member's last line: why it stopped, its traffic, and how many
/// samples of each robot's incarnation it holds.
fn report_done(
    link: &ZenohLink,
    id: RobotId,
    time: f64,
    steps: u32,
    reason: String,
) -> anyhow::Result<()> {
    let traffic = link.traffic();
    print_json(&DoneLine {
        event: "done".into(),
        robot: id,
        time,
        steps,
        reason,
        messages: traffic.messages,
        bytes: traffic.payload_bytes,
        drops: link.drops().values().sum(),
        held: link
            .sampled_set()
            .sources()
            .map(|((r, e), n)| (r, e, n))
            .collect(),
    })
}
