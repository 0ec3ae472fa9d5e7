//! A fleet audit mission (`auditrl fleet`): N robots, each with its own
//! policy instance, its own view of the world and (when sharing) its own
//! Zenoh session, explore one map until the fleet has found a share of the
//! dirt (the recall target) or every robot has spent its step budget.
//!
//! Time. Each robot has its own mission clock, advanced by the paper's
//! motion model: a move takes its length over the top speed (0.25 m/s), a
//! sample the time per sample (5 s), a stay or a blocked move a control
//! period (1 s). The mission is a discrete-event simulation: the robot whose
//! clock is earliest acts next (ties: lowest id), so robots interleave as
//! they would in real time, and a run is reproducible. An action takes
//! effect when the robot starts it (it occupies its next cell at once, and
//! its sample is shared then, stamped with the time it completes).
//!
//! Sharing. A robot publishes each sample on its Zenoh session; before the
//! next robot acts, every other robot's session has merged it (so the
//! interleaving, not the network's timing, decides what a robot knows). A
//! robot takes in what it heard before each decision: a cell sampled by
//! anyone is sampled in its observation. A robot never samples a cell it
//! knows to be sampled (the sample is vetoed, and counted); without sharing
//! it knows only its own samples, so robots sample each other's cells.
//!
//! Collisions. A robot may not move into a cell another robot stands on: it
//! stays (a collision in its trial table).

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context};
use auditrl_agents::evaluation::EvalMode;
use auditrl_agents::policy::{ActMode, LoopGuard, Policy};
use auditrl_comms::zenoh_link::{free_port, loopback_endpoint};
use auditrl_comms::{FleetLink, Heard, RobotId, Validator, ZenohLink, ZenohOptions};
use auditrl_env::{fleet_starts, Cell, EnvConfig, EnvCore, EpisodeConfig, GridMap, Trial};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// How long to wait for Zenoh (membership at start, delivery of a sample).
const WAIT: Duration = Duration::from_secs(10);

#[derive(Debug, Clone)]
pub struct MissionConfig {
    pub robots: usize,
    /// Share samples over Zenoh (false: every robot works alone).
    pub share: bool,
    /// End once the fleet has sampled this share of the dirty cells.
    pub recall_target: f64,
    /// Steps per robot; default twice the map's free cells.
    pub budget: Option<u32>,
    pub mode: EvalMode,
    /// Seeds each robot's sensor noise and action sampling, (seed, robot).
    pub seed: u64,
    /// Seconds a stay or a blocked move takes.
    pub seconds_per_stay: f64,
    /// Fault injection: this robot's session is closed (as in a crash) once
    /// its clock passes this many seconds.
    pub lose: Option<(RobotId, f64)>,
}

impl Default for MissionConfig {
    fn default() -> Self {
        Self {
            robots: 3,
            share: true,
            recall_target: 0.9,
            budget: None,
            mode: EvalMode {
                act: ActMode::Greedy,
                loop_guard: true,
            },
            seed: 0,
            seconds_per_stay: 1.0,
            lose: None,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct RobotReport {
    pub robot: RobotId,
    pub trial: Trial,
    pub steps: u32,
    /// Samples not taken because the robot knew the cell was sampled.
    pub vetoed_samples: usize,
    /// Samples of others it took in.
    pub heard_samples: usize,
    /// Its clock when it stopped, seconds.
    pub end_time: f64,
    /// When it was lost (fault injection), seconds.
    pub lost_at: Option<f64>,
    pub messages_sent: u64,
    pub bytes_sent: u64,
    pub payloads_dropped: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct MissionReport {
    pub map: String,
    pub robots: usize,
    pub share: bool,
    pub budget: u32,
    pub dirty_cells: usize,
    /// (time s, fleet recall) after every sample that found a dirty cell.
    pub recall_curve: Vec<(f64, f64)>,
    pub recall: f64,
    pub samples: usize,
    /// Samples of a cell some robot had sampled before.
    pub duplicates: usize,
    pub type_i: usize,
    pub type_ii: usize,
    pub collisions: usize,
    pub time_to_50: Option<f64>,
    pub time_to_90: Option<f64>,
    /// When the mission ended, seconds of mission time.
    pub end_time: f64,
    pub end_reason: String,
    pub messages_sent: u64,
    pub bytes_sent: u64,
    pub per_robot: Vec<RobotReport>,
    /// What the others saw of a lost robot: (robot, lost at, members after).
    pub lost: Vec<(RobotId, f64, Vec<RobotId>)>,
}

struct Robot {
    id: RobotId,
    env: EnvCore,
    obs: Vec<f32>,
    policy: Policy,
    guard: LoopGuard,
    rng: ChaCha8Rng,
    clock: f64,
    steps: u32,
    trial: Trial,
    link: Option<ZenohLink>,
    vetoed: usize,
    heard: usize,
    done: bool,
    lost_at: Option<f64>,
    traffic: (u64, u64, u64),
}

/// How long a step takes a robot, by the paper's motion model: the move's
/// length over the top speed, plus the time per sample if it sampled; a
/// stay or a blocked move takes `seconds_per_stay` (a control period).
pub fn step_seconds(
    info: &auditrl_env::StepInfo,
    env: &EnvConfig,
    cell_size: f64,
    seconds_per_stay: f64,
) -> f64 {
    let (from, to) = (info.from, info.waypoint);
    let cells = (from.row as f64 - to.row as f64).hypot(from.col as f64 - to.col as f64);
    let mut t = cells * cell_size / env.max_speed as f64;
    if info.score.is_some() {
        t += env.seconds_per_sample as f64;
    }
    if t == 0.0 {
        t = seconds_per_stay;
    }
    t
}

/// Steps per robot when a mission names none: twice the map's free cells.
pub fn default_budget(map: &GridMap) -> u32 {
    2 * map.free_cells().count() as u32
}

/// The env settings a mission runs a policy with: the policy's own, with
/// the episode limits lifted (the mission decides when to stop).
pub fn mission_env(policy: &Policy) -> EnvConfig {
    let mut env = *policy.env_config();
    env.episode = EpisodeConfig {
        max_reward: f32::MAX,
        max_steps: u32::MAX,
    };
    env
}

pub fn run_mission(
    map: Arc<GridMap>,
    policies: Vec<Policy>,
    cfg: &MissionConfig,
) -> anyhow::Result<MissionReport> {
    let n = cfg.robots;
    if policies.len() != n {
        bail!("{} policies for {n} robots", policies.len());
    }
    let env_cfg = mission_env(&policies[0]);
    let obs_dim = env_cfg.obs_dim(map.rows(), map.cols());
    for p in &policies {
        p.check_env(&env_cfg, obs_dim)
            .with_context(|| format!("the policy cannot run on map {}", map.name))?;
    }
    let budget = cfg.budget.unwrap_or_else(|| default_budget(&map));
    let starts = fleet_starts(&map, n)?;
    let threshold = env_cfg.sensor.dirty_threshold;
    let dirty: BTreeSet<Cell> = map.dirty_cells(threshold).collect();

    // One Zenoh session per robot, each connected to all before it.
    let mut links: Vec<Option<ZenohLink>> = (0..n).map(|_| None).collect();
    if cfg.share {
        let ports: Vec<u16> = (0..n).map(|_| free_port()).collect::<Result<_, _>>()?;
        let validator = Validator {
            fleet: format!("mission-{}", ports[0]),
            rows: map.rows() as u16,
            cols: map.cols() as u16,
            max_payload: auditrl_comms::message::DEFAULT_MAX_PAYLOAD,
        };
        for i in 0..n {
            let options = ZenohOptions {
                listen: vec![loopback_endpoint(ports[i])],
                connect: ports[..i].iter().map(|&p| loopback_endpoint(p)).collect(),
                ..ZenohOptions::default()
            };
            links[i] = Some(ZenohLink::open(i as RobotId, validator.clone(), &options)?);
        }
        let all: Vec<RobotId> = (0..n as RobotId).collect();
        for l in links.iter().flatten() {
            if !l.wait_for_members(&all, WAIT) {
                bail!(
                    "robot {} sees only {:?} of the fleet",
                    l.robot(),
                    l.members()
                );
            }
        }
        // Let the join syncs finish before anyone samples, so that what is
        // sent does not depend on the network's timing.
        for l in links.iter().flatten() {
            if !l.wait_until(WAIT, |v| v.syncing == 0) {
                bail!("robot {} did not finish syncing with the fleet", l.robot());
            }
        }
    }

    let mut robots: Vec<Robot> = policies
        .into_iter()
        .zip(links)
        .enumerate()
        .map(|(i, (policy, link))| -> anyhow::Result<Robot> {
            let mut env = EnvCore::new(map.clone(), env_cfg)?;
            let mut obs = vec![0.0; obs_dim];
            let seed = auditrl_env::vec_env::env_seed(cfg.seed, i);
            env.reset_at(Some(seed), starts[i], &mut obs);
            Ok(Robot {
                id: i as RobotId,
                env,
                obs,
                policy,
                guard: LoopGuard::new(),
                rng: ChaCha8Rng::seed_from_u64(seed ^ 0x5eed),
                clock: 0.0,
                steps: 0,
                trial: Trial::starting_at(&map, &env_cfg, starts[i]),
                link,
                vetoed: 0,
                heard: 0,
                done: false,
                lost_at: None,
                traffic: (0, 0, 0),
            })
        })
        .collect::<Result<_, _>>()?;

    tracing::debug!(robots = n, share = cfg.share, "mission starts");
    let deltas = env_cfg.action_set.deltas();
    let cell_size = map.cell_size as f64;
    // Ground truth over the whole fleet.
    let mut sampled_by: BTreeMap<Cell, RobotId> = BTreeMap::new();
    let mut found: BTreeSet<Cell> = BTreeSet::new();
    let mut samples: Vec<(f64, Cell)> = Vec::new();
    let mut duplicates = 0usize;
    let mut lost = Vec::new();
    let mut end_reason = "every robot spent its budget".to_string();
    let mut end_time = 0.0f64;

    // The robot whose clock is earliest acts next.
    while let Some(r) = (0..n)
        .filter(|&i| !robots[i].done)
        .min_by(|&a, &b| robots[a].clock.total_cmp(&robots[b].clock))
    {
        if let Some((who, at)) = cfg.lose {
            if who as usize == r && robots[r].clock >= at {
                let robot = &mut robots[r];
                robot.done = true;
                robot.lost_at = Some(robot.clock);
                if let Some(l) = robot.link.take() {
                    let t = l.traffic();
                    robot.traffic = (t.messages, t.payload_bytes, 0);
                    drop(l); // the session closes, as a crash would
                }
                let clock = robot.clock;
                let mut seen = Vec::new();
                for other in robots.iter().filter(|o| !o.done) {
                    if let Some(l) = &other.link {
                        if !l.wait_until(WAIT, |v| !v.members.contains(&who)) {
                            bail!("robot {} never saw robot {who} leave", other.id);
                        }
                        seen = l.members();
                    }
                }
                tracing::warn!(robot = who, at = clock, "robot lost");
                lost.push((who, clock, seen));
                continue;
            }
        }
        // A lost robot still stands where it stopped.
        let others: Vec<Cell> = (0..n)
            .filter(|&q| q != r)
            .map(|q| robots[q].env.position())
            .collect();
        let robot = &mut robots[r];

        // Take in what the fleet sampled.
        if let Some(link) = robot.link.as_mut() {
            for h in link.receive() {
                if let Heard::Sample { sample, .. } = h {
                    if robot
                        .env
                        .mark_sampled(sample.cell, sample.score, &mut robot.obs)
                    {
                        robot.heard += 1;
                    }
                    robot.trial.mark_known(sample.cell);
                }
            }
        }

        // Decide (the robots channel, if the policy has one, shows where
        // the others stand now).
        robot.env.write_robots(&others, &mut robot.obs);
        let mut action =
            cfg.mode
                .choose(&robot.policy, &mut robot.guard, &robot.obs, &mut robot.rng)?;
        let pos = robot.env.position();
        let (dr, dc) = deltas[action >> 1];
        let target = map
            .offset(pos, dr, dc)
            .filter(|c| !map.is_obstacle(*c) && !others.contains(c))
            .unwrap_or(pos);
        if action & 1 == 1 && robot.env.is_sampled(target) {
            action &= !1;
            robot.vetoed += 1;
        }

        // Act.
        let info = robot.env.step_among(action, &mut robot.obs, &others)?;
        robot.trial.record(&info);
        robot.steps += 1;
        let to = info.waypoint;
        robot.clock += step_seconds(&info, &env_cfg, cell_size, cfg.seconds_per_stay);
        let now = robot.clock;
        if robot.steps >= budget {
            robot.done = true;
        }
        if let Some(score) = info.score {
            match sampled_by.entry(to) {
                std::collections::btree_map::Entry::Occupied(_) => duplicates += 1,
                std::collections::btree_map::Entry::Vacant(v) => {
                    v.insert(robot.id);
                }
            }
            samples.push((now, to));
            if dirty.contains(&to) {
                found.insert(to);
            }
            let published = match robot.link.as_mut() {
                Some(link) => Some(link.publish_sample(to, score, now)?),
                None => None,
            };
            let id = robot.id;
            if let Some(s) = published {
                for other in robots.iter().filter(|o| o.id != id && o.lost_at.is_none()) {
                    if let Some(l) = &other.link {
                        if !l.wait_until(WAIT, |v| v.set.contains((id, s.epoch, s.seq))) {
                            bail!("robot {} never got robot {id}'s sample {}", other.id, s.seq);
                        }
                    }
                }
            }
        }
        let robot = &mut robots[r];
        if let Some(link) = robot.link.as_mut() {
            let (x, y) = map.cell_centre(to);
            link.publish_pose(to, [x, y, 0.0], now)?;
        }
        end_time = end_time.max(now);
        if !dirty.is_empty() && found.len() as f64 / dirty.len() as f64 >= cfg.recall_target {
            end_reason = format!("recall target {:.0} % reached", cfg.recall_target * 100.0);
            end_time = now;
            break;
        }
    }

    let per_robot: Vec<RobotReport> = robots
        .into_iter()
        .map(|r| {
            let (messages, bytes, drops) = match &r.link {
                Some(l) => (
                    l.traffic().messages,
                    l.traffic().payload_bytes,
                    l.drops().values().sum(),
                ),
                None => r.traffic,
            };
            RobotReport {
                robot: r.id,
                steps: r.steps,
                vetoed_samples: r.vetoed,
                heard_samples: r.heard,
                end_time: r.clock,
                lost_at: r.lost_at,
                messages_sent: messages,
                bytes_sent: bytes,
                payloads_dropped: drops,
                trial: r.trial,
            }
        })
        .collect();
    Ok(assemble(
        Outcomes {
            map: map.name.clone(),
            share: cfg.share,
            budget,
            dirty: &dirty,
            samples,
            duplicates,
            end_time,
            end_reason,
            lost,
        },
        per_robot,
    ))
}

/// What a mission produced, before its totals.
pub struct Outcomes<'a> {
    pub map: String,
    pub share: bool,
    pub budget: u32,
    /// The map's truly dirty cells.
    pub dirty: &'a BTreeSet<Cell>,
    /// (time the sample completed, cell), every robot's.
    pub samples: Vec<(f64, Cell)>,
    pub duplicates: usize,
    pub end_time: f64,
    pub end_reason: String,
    pub lost: Vec<(RobotId, f64, Vec<RobotId>)>,
}

/// The fleet totals of a mission from its robots' reports and samples
/// (shared by in-process missions and `fleet --processes`).
pub fn assemble(o: Outcomes<'_>, per_robot: Vec<RobotReport>) -> MissionReport {
    let Outcomes {
        map,
        share,
        budget,
        dirty,
        mut samples,
        duplicates,
        end_time,
        end_reason,
        lost,
    } = o;
    let n = per_robot.len();
    // The recall curve, in mission time.
    samples.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut seen = BTreeSet::new();
    let mut recall_curve = Vec::new();
    for &(t, c) in &samples {
        if dirty.contains(&c) && seen.insert(c) {
            recall_curve.push((t, seen.len() as f64 / dirty.len() as f64));
        }
    }
    let time_to = |share: f64| {
        recall_curve
            .iter()
            .find(|&&(_, r)| r >= share - 1e-9)
            .map(|&(t, _)| t)
    };
    let (time_to_50, time_to_90) = (time_to(0.5), time_to(0.9));
    MissionReport {
        map,
        robots: n,
        share,
        budget,
        dirty_cells: dirty.len(),
        recall: if dirty.is_empty() {
            1.0
        } else {
            recall_curve.last().map_or(0.0, |&(_, r)| r)
        },
        recall_curve,
        samples: samples.len(),
        duplicates,
        type_i: per_robot.iter().map(|r| r.trial.type_i_errors()).sum(),
        type_ii: per_robot.iter().map(|r| r.trial.type_ii_errors()).sum(),
        collisions: per_robot.iter().map(|r| r.trial.collisions()).sum(),
        time_to_50,
        time_to_90,
        end_time,
        end_reason,
        messages_sent: per_robot.iter().map(|r| r.messages_sent).sum(),
        bytes_sent: per_robot.iter().map(|r| r.bytes_sent).sum(),
        per_robot,
        lost,
    }
}
