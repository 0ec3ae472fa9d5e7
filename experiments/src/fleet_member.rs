//! One robot of a fleet mission in its own process (`auditrl agent
//! --checkpoint`, started by `auditrl fleet --processes`): the same robot
//! as in `mission.rs`, but on the wall clock and over the network as it
//! comes, instead of a discrete-event interleaving.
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
use auditrl_agents::evaluation::EvalMode;
use auditrl_agents::policy::{LoopGuard, Policy};
use auditrl_comms::{FleetLink, Heard, RobotId, ZenohLink};
use auditrl_env::{fleet_starts, Cell, EnvCore, GridMap, Trial, WaypointRecord};
use clap::Args;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

use crate::commands::agent::print_json;

#[derive(Debug, Clone, Args)]
pub struct MemberArgs {
    /// Start cell `ROW,COL` (default: the fleet's start cells, by id).
    #[arg(long)]
    pub start: Option<String>,
    /// Mission seconds per wall second.
    #[arg(long, default_value_t = 20.0)]
    pub speedup: f64,
    /// Steps this robot may take (default: twice the map's free cells).
    #[arg(long)]
    pub budget: Option<u32>,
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

pub fn run(
    a: &MemberArgs,
    link: &mut ZenohLink,
    map: GridMap,
    policy: Policy,
    fleet_size: usize,
    linger: f64,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.speedup.is_finite() && a.speedup > 0.0,
        "--speedup must be a positive number, got {}",
        a.speedup
    );
    let map = Arc::new(map);
    let id = link.robot();
    let env_cfg = crate::mission::mission_env(&policy);
    let obs_dim = env_cfg.obs_dim(map.rows(), map.cols());
    policy
        .check_env(&env_cfg, obs_dim)
        .with_context(|| format!("the policy cannot run on map {}", map.name))?;
    let start = match &a.start {
        Some(s) => parse_cell(s)?,
        None => fleet_starts(&map, fleet_size.max(id as usize + 1))?[id as usize],
    };
    anyhow::ensure!(
        map.contains(start) && !map.is_obstacle(start),
        "--start {start} is not a free cell of {}",
        map.name
    );
    let budget = a
        .budget
        .unwrap_or_else(|| crate::mission::default_budget(&map));
    let threshold = env_cfg.sensor.dirty_threshold;
    let dirty: Vec<Cell> = map.dirty_cells(threshold).collect();
    let mode = EvalMode::new(a.sample_actions, !a.sample_actions);

    if fleet_size > 1
        && !link.wait_until(Duration::from_secs(30), |v| v.members.len() >= fleet_size)
    {
        tracing::warn!(
            "robot {id}: only {:?} joined within 30 s; starting anyway",
            link.members()
        );
    }
    // What the fleet already holds (a restarted robot recovers it here).
    if !link.wait_until(Duration::from_secs(10), |v| v.syncing == 0) {
        tracing::warn!("robot {id}: the join sync did not finish in 10 s");
    }
    let set = link.sampled_set();
    print_json(&SyncedLine {
        event: "synced".into(),
        robot: id,
        members: link.members(),
        samples: set.sample_count(),
        digest: format!("{:016x}", set.digest()),
    })?;

    let mut env = EnvCore::new(map.clone(), env_cfg)?;
    let mut obs = vec![0.0; obs_dim];
    let seed = auditrl_env::vec_env::env_seed(a.seed, id as usize);
    env.reset_at(Some(seed), start, &mut obs);
    let mut trial = Trial::starting_at(&map, &env_cfg, start);
    let mut guard = LoopGuard::new();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let deltas = env_cfg.action_set.deltas();
    let mut others: BTreeMap<RobotId, Cell> = BTreeMap::new();
    let mut heard = 0usize;
    let t0 = Instant::now();
    let clock = |t: Instant| a.clock_offset + t.duration_since(t0).as_secs_f64() * a.speedup;
    let mut steps = 0u32;
    let cell_size = map.cell_size as f64;
    let reason = loop {
        for h in link.receive() {
            match h {
                Heard::Sample { sample, .. } => {
                    if env.mark_sampled(sample.cell, sample.score, &mut obs) {
                        heard += 1;
                    }
                    trial.mark_known(sample.cell);
                }
                Heard::Pose { robot, pose } => {
                    others.insert(robot, pose.cell);
                }
            }
        }
        let members = link.members();
        others.retain(|r, _| members.contains(r) && *r != id);
        let found = dirty.iter().filter(|&&c| env.is_sampled(c)).count();
        if !dirty.is_empty() && found as f64 / dirty.len() as f64 >= a.recall {
            break format!("recall target {:.0} % reached", a.recall * 100.0);
        }
        if steps >= budget {
            break "budget spent".to_string();
        }
        let occupied: Vec<Cell> = others.values().copied().collect();
        env.write_robots(&occupied, &mut obs);
        let mut action = mode.choose(&policy, &mut guard, &obs, &mut rng)?;
        let pos = env.position();
        let (dr, dc) = deltas[action >> 1];
        let target = map
            .offset(pos, dr, dc)
            .filter(|c| !map.is_obstacle(*c) && !occupied.contains(c))
            .unwrap_or(pos);
        let mut vetoed = false;
        if action & 1 == 1 && env.is_sampled(target) {
            action &= !1;
            vetoed = true;
        }
        let started = clock(Instant::now());
        let info = env.step_among(action, &mut obs, &occupied)?;
        trial.record(&info);
        steps += 1;
        let to = info.waypoint;
        let done_at = started
            + crate::mission::step_seconds(
                &info,
                &env_cfg,
                cell_size,
                crate::mission::MissionConfig::default().seconds_per_stay,
            );
        let (x, y) = map.cell_centre(to);
        link.publish_pose(to, [x, y, 0.0], started)?;
        if let Some(score) = info.score {
            link.publish_sample(to, score, done_at)?;
        }
        let traffic = link.traffic();
        print_json(&StepLine {
            event: "step".into(),
            robot: id,
            time: done_at,
            record: *trial.waypoints.last().context("a waypoint")?,
            truly_dirty: info.truly_dirty,
            vetoed,
            heard,
            members: members.clone(),
            messages: traffic.messages,
            bytes: traffic.payload_bytes,
        })?;
        // Until the action is done, in wall time.
        let wall = Duration::from_secs_f64(((done_at - a.clock_offset) / a.speedup).max(0.0));
        let wake = t0 + wall;
        let now = Instant::now();
        if wake > now {
            std::thread::sleep(wake - now);
        }
    };
    let traffic = link.traffic();
    print_json(&DoneLine {
        event: "done".into(),
        robot: id,
        time: clock(Instant::now()),
        steps,
        reason,
        messages: traffic.messages,
        bytes: traffic.payload_bytes,
        drops: link.drops().values().sum(),
    })?;
    // Stay a moment to serve the set to whoever joins late.
    let end = Instant::now() + Duration::from_secs_f64(linger.max(0.0));
    while Instant::now() < end {
        let _ = link.receive();
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}
