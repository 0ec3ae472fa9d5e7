//! A fleet audit mission (`auditrl fleet`): N robots, each with its own
//! controller (a policy instance or a heuristic), its own view of the world
//! and (when sharing) its own Zenoh session, explore one map until the
//! fleet has found a share of the dirt (the recall target) or every robot
//! has spent its budget: a time budget in mission seconds (the audit's
//! measure) or a step budget. A single-robot audit is a 1-robot mission.
//!
//! Time. Each robot has its own mission clock, advanced by the paper's
//! motion model (`EnvConfig::step_seconds`, in `StepInfo::seconds`): a move takes its length over
//! the top speed (0.25 m/s), a sample the time per sample (5 s), a stay or
//! a blocked move a control period (1 s). With a time budget a robot stops
//! once its clock reaches it; a sample that completes after the budget does
//! not count towards the recall at the budget. The mission is a discrete-event simulation: the robot whose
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

use std::collections::BTreeSet;
use std::sync::Arc;
use std::time::Duration;

use anyhow::bail;
use auditrl_comms::zenoh_link::{free_port, loopback_endpoint};
use auditrl_comms::{FleetLink, Heard, RobotId, Validator, ZenohLink, ZenohOptions};
use auditrl_env::{fleet_starts, Cell, EnvConfig, GridMap, Trial};
use serde::Serialize;

use crate::fleet::audit_robot::AuditRobot;
use crate::fleet::controller::{Controller, ControllerSpec};

/// How long to wait for Zenoh (membership at start, delivery of a sample).
const WAIT: Duration = Duration::from_secs(10);

#[derive(Debug, Clone)]
pub struct MissionConfig {
    pub robots: usize,
    /// Share samples over Zenoh (false: every robot works alone).
    pub share: bool,
    /// End once the fleet has sampled this share of the dirty cells.
    pub recall_target: f64,
    /// Steps per robot; default twice the map's free cells, or no step
    /// limit when there is a time budget.
    pub budget: Option<u32>,
    /// Mission seconds per robot.
    pub time_budget: Option<f64>,
    /// Seeds each robot's sensor noise and action sampling, (seed, robot).
    pub seed: u64,
    /// The env of heuristic controllers (sensor, motion model); a policy
    /// brings its own.
    pub heuristic_env: EnvConfig,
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
            time_budget: None,
            seed: 0,
            heuristic_env: EnvConfig::default(),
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

/// Where robot time went, seconds: driving (the path at the top speed),
/// sampling, and the rest (stays, and waits for a path to clear).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TimeSplit {
    pub driving: f64,
    pub sampling: f64,
    pub other: f64,
}

impl RobotReport {
    /// This robot's time to the end of its mission, split.
    pub fn time_split(&self) -> TimeSplit {
        let t = &self.trial;
        TimeSplit {
            driving: t.path_length_m / t.max_speed,
            sampling: t.samples as f64 * t.seconds_per_sample,
            // `time_taken_s` is the other two's sum.
            other: (self.end_time - t.time_taken_s()).max(0.0),
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct MissionReport {
    pub map: String,
    /// What drove the robots (`coverage`, `learned (sampled)`, ...).
    pub controller: String,
    pub robots: usize,
    pub share: bool,
    /// Steps per robot; none when only the time budget ends the mission.
    pub budget: Option<u32>,
    /// Mission seconds per robot, if the mission had a time budget.
    pub time_budget: Option<f64>,
    pub dirty_cells: usize,
    /// (time s, fleet recall) after every sample that found a dirty cell.
    pub recall_curve: Vec<(f64, f64)>,
    /// Fleet recall at the end (at the time budget, if there was one).
    pub recall: f64,
    pub samples: usize,
    /// (time the sample completed, the cell is truly dirty), every sample
    /// that counts, in time order: any budget's figures follow from it.
    pub sample_times: Vec<(f64, bool)>,
    /// The cell of each of `sample_times` (not written: the study reads
    /// what kind of cell each was).
    #[serde(skip)]
    pub sample_cells: Vec<Cell>,
    /// Samples per dirty cell found (None: none found).
    pub samples_per_find: Option<f64>,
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

impl MissionReport {
    /// Every robot's time to the end of the mission, split and summed: a
    /// fleet that needs more robot-seconds than one robot alone loses them
    /// here (e.g. driving to territories far from the start).
    pub fn time_split(&self) -> TimeSplit {
        self.per_robot
            .iter()
            .map(RobotReport::time_split)
            .fold(TimeSplit::default(), |a, b| TimeSplit {
                driving: a.driving + b.driving,
                sampling: a.sampling + b.sampling,
                other: a.other + b.other,
            })
    }
}

/// A robot of an in-process mission: the shared robot and its mission state.
struct MissionRobot {
    robot: AuditRobot,
    clock: f64,
    link: Option<ZenohLink>,
    done: bool,
    lost_at: Option<f64>,
    traffic: (u64, u64, u64),
}

/// Steps per robot when a mission names none: twice the map's free cells.
pub fn default_budget(map: &GridMap) -> u32 {
    2 * map.free_cells().count() as u32
}

/// A robot's step budget: the one given; none with a time budget (the
/// clock ends the mission); else [`default_budget`]. Both runtimes (and a
/// restarted robot process) take it from here, so they stop alike.
pub fn step_budget(budget: Option<u32>, time_budget: Option<f64>, map: &GridMap) -> Option<u32> {
    match (budget, time_budget) {
        (Some(b), _) => Some(b),
        (None, Some(_)) => None,
        (None, None) => Some(default_budget(map)),
    }
}

/// Attempts at opening a mission's sessions: a port found free can be
/// taken by another process before Zenoh binds it, and one such race
/// should not end a study of thousands of missions.
const OPEN_ATTEMPTS: usize = 3;

/// [`try_open_links`], again on fresh ports if it fails.
fn open_links(map: &GridMap, n: usize) -> anyhow::Result<Vec<Option<ZenohLink>>> {
    let mut attempt = 1;
    loop {
        match try_open_links(map, n) {
            Ok(links) => return Ok(links),
            Err(e) if attempt < OPEN_ATTEMPTS => {
                tracing::warn!(attempt, "opening the mission's sessions again: {e:#}");
                attempt += 1;
            }
            Err(e) => return Err(e),
        }
    }
}

/// One Zenoh session per robot on loopback, each connected to all before
/// it, all members seen and the join syncs done (so that what is sent does
/// not depend on the network's timing).
fn try_open_links(map: &GridMap, n: usize) -> anyhow::Result<Vec<Option<ZenohLink>>> {
    let ports: Vec<u16> = (0..n).map(|_| free_port()).collect::<Result<_, _>>()?;
    let validator = Validator {
        fleet: format!("mission-{}", ports[0]),
        rows: map.rows() as u16,
        cols: map.cols() as u16,
        max_payload: auditrl_comms::message::DEFAULT_MAX_PAYLOAD,
    };
    let mut links = Vec::with_capacity(n);
    for i in 0..n {
        let options = ZenohOptions {
            listen: vec![loopback_endpoint(ports[i])],
            connect: ports[..i].iter().map(|&p| loopback_endpoint(p)).collect(),
            ..ZenohOptions::default()
        };
        links.push(ZenohLink::open(i as RobotId, validator.clone(), &options)?);
    }
    let all: Vec<RobotId> = (0..n as RobotId).collect();
    for l in &links {
        if !l.wait_for_members(&all, WAIT) {
            bail!(
                "robot {} sees only {:?} of the fleet",
                l.robot(),
                l.members()
            );
        }
    }
    for l in &links {
        if !l.wait_until(WAIT, |v| v.syncing == 0) {
            bail!("robot {} did not finish syncing with the fleet", l.robot());
        }
    }
    Ok(links.into_iter().map(Some).collect())
}

/// Closes robot `r`'s session (fault injection) and waits until every
/// other robot has seen it leave; returns (robot, clock, members after).
fn lose_robot(
    robots: &mut [MissionRobot],
    r: usize,
) -> anyhow::Result<(RobotId, f64, Vec<RobotId>)> {
    let who = robots[r].robot.id;
    let lost = &mut robots[r];
    lost.done = true;
    lost.lost_at = Some(lost.clock);
    if let Some(l) = lost.link.take() {
        let t = l.traffic();
        lost.traffic = (t.messages, t.payload_bytes, 0);
        drop(l); // the session closes, as a crash would
    }
    let clock = lost.clock;
    let mut seen = Vec::new();
    for other in robots.iter().filter(|o| !o.done) {
        if let Some(l) = &other.link {
            if !l.wait_until(WAIT, |v| !v.members.contains(&who)) {
                bail!("robot {} never saw robot {who} leave", other.robot.id);
            }
            seen = l.members();
        }
    }
    tracing::warn!(robot = who, at = clock, "robot lost");
    Ok((who, clock, seen))
}

/// Publishes robot `r`'s sample and waits until every live robot's session
/// has merged it (so the interleaving, not the network, decides who knows).
fn share_sample(
    robots: &mut [MissionRobot],
    r: usize,
    cell: Cell,
    score: f32,
    now: f64,
) -> anyhow::Result<()> {
    let id = robots[r].robot.id;
    let Some(link) = robots[r].link.as_mut() else {
        return Ok(());
    };
    let s = link.publish_sample(cell, score, now)?;
    for other in robots
        .iter()
        .filter(|o| o.robot.id != id && o.lost_at.is_none())
    {
        if let Some(l) = &other.link {
            if !l.wait_until(WAIT, |v| v.set.contains((id, s.epoch, s.seq))) {
                bail!(
                    "robot {} never got robot {id}'s sample {}",
                    other.robot.id,
                    s.seq
                );
            }
        }
    }
    Ok(())
}

/// A mission of `cfg.robots` robots, each driven by its own instance of
/// `controller` (a heuristic's territory: its share of the fleet).
pub fn run_with(
    map: Arc<GridMap>,
    controller: &ControllerSpec,
    cfg: &MissionConfig,
) -> anyhow::Result<MissionReport> {
    let controllers = controller.build_fleet(&map, cfg.robots, cfg.share)?;
    run_mission(map, controllers, cfg)
}

pub fn run_mission(
    map: Arc<GridMap>,
    controllers: Vec<Controller>,
    cfg: &MissionConfig,
) -> anyhow::Result<MissionReport> {
    let n = cfg.robots;
    check_mission(&controllers, cfg)?;
    let label = controllers[0].label();
    let env_cfg = controllers[0].mission_env(&cfg.heuristic_env);
    let budget = step_budget(cfg.budget, cfg.time_budget, &map);
    let starts = fleet_starts(&map, n)?;
    let dirty: BTreeSet<Cell> = map.dirty_cells(env_cfg.sensor.dirty_threshold).collect();
    let mut robots = start_robots(&map, controllers, env_cfg, &starts, cfg)?;
    tracing::debug!(
        robots = n,
        share = cfg.share,
        controller = label,
        "mission starts"
    );
    let flight = fly(&mut robots, &map, &dirty, cfg, budget)?;
    let per_robot: Vec<RobotReport> = robots.iter().map(robot_report).collect();
    // Every session at once, with one settle time (not one per robot).
    ZenohLink::close_all(robots.into_iter().filter_map(|r| r.link));
    Ok(assemble(
        Outcomes {
            map: map.name.clone(),
            controller: label,
            share: cfg.share,
            budget,
            time_budget: cfg.time_budget,
            dirty: &dirty,
            samples: flight.truth.samples,
            end_time: flight.end_time,
            end_reason: flight.end_reason,
            lost: flight.lost,
        },
        per_robot,
    ))
}

/// One controller for each robot, and a time budget of positive seconds.
fn check_mission(controllers: &[Controller], cfg: &MissionConfig) -> anyhow::Result<()> {
    let n = cfg.robots;
    if n == 0 || controllers.len() != n {
        bail!("{} controllers for {n} robots", controllers.len());
    }
    if let Some(t) = cfg.time_budget {
        if !(t.is_finite() && t > 0.0) {
            bail!("time budget {t} s: it must be a positive number of mission seconds");
        }
    }
    Ok(())
}

/// What a mission's step loop leaves: the ground truth, the robots lost
/// (with when and who heard of it) and why and when it ended.
struct Flight {
    truth: Truth,
    lost: Vec<(RobotId, f64, Vec<RobotId>)>,
    end_reason: String,
    end_time: f64,
}

/// The mission's step loop: the robot whose clock is earliest acts next,
/// until every robot is done or the fleet reaches the recall target.
fn fly(
    robots: &mut [MissionRobot],
    map: &GridMap,
    dirty: &BTreeSet<Cell>,
    cfg: &MissionConfig,
    budget: Option<u32>,
) -> anyhow::Result<Flight> {
    let mut flight = Flight {
        truth: Truth::default(),
        lost: Vec::new(),
        end_reason: match cfg.time_budget {
            Some(t) => format!("time budget of {t:.0} s spent"),
            None => "every robot spent its budget".to_string(),
        },
        end_time: 0.0,
    };
    while let Some(r) = (0..robots.len())
        .filter(|&i| !robots[i].done)
        .min_by(|&a, &b| robots[a].clock.total_cmp(&robots[b].clock))
    {
        if let Some((who, at)) = cfg.lose {
            if who as usize == r && robots[r].clock >= at {
                flight.lost.push(lose_robot(robots, r)?);
                continue;
            }
        }
        let now = act(robots, r, map, dirty, &mut flight.truth, cfg, budget)?;
        let spent = now.min(cfg.time_budget.unwrap_or(f64::INFINITY));
        flight.end_time = flight.end_time.max(spent);
        let found = flight.truth.found.len() as f64;
        if !dirty.is_empty() && found / dirty.len() as f64 >= cfg.recall_target {
            flight.end_reason = format!("recall target {:.0} % reached", cfg.recall_target * 100.0);
            flight.end_time = now;
            break;
        }
    }
    Ok(flight)
}

/// Every robot at its start, each with its link when the fleet shares.
fn start_robots(
    map: &Arc<GridMap>,
    controllers: Vec<Controller>,
    env_cfg: EnvConfig,
    starts: &[Cell],
    cfg: &MissionConfig,
) -> anyhow::Result<Vec<MissionRobot>> {
    let n = controllers.len();
    let links = if cfg.share {
        open_links(map, n)?
    } else {
        (0..n).map(|_| None).collect()
    };
    (controllers.into_iter().zip(links).enumerate())
        .map(|(i, (controller, link))| {
            let id = i as RobotId;
            let robot = AuditRobot::new(id, map.clone(), env_cfg, controller, starts[i], cfg.seed)?;
            Ok(MissionRobot {
                robot,
                clock: 0.0,
                link,
                done: false,
                lost_at: None,
                traffic: (0, 0, 0),
            })
        })
        .collect()
}

/// The fleet's ground truth: the dirty cells found (within the time
/// budget) and every sample.
#[derive(Default)]
struct Truth {
    found: BTreeSet<Cell>,
    samples: Vec<(f64, Cell)>,
}

/// Robot `r` hears what reached it, takes one step and, if it sampled,
/// shares the sample; its pose goes out either way. Returns its clock.
fn act(
    robots: &mut [MissionRobot],
    r: usize,
    map: &GridMap,
    dirty: &BTreeSet<Cell>,
    truth: &mut Truth,
    cfg: &MissionConfig,
    budget: Option<u32>,
) -> anyhow::Result<f64> {
    // A lost robot still stands where it stopped.
    let others: Vec<Cell> = (0..robots.len())
        .filter(|&q| q != r)
        .map(|q| robots[q].robot.env.position())
        .collect();
    let me = &mut robots[r];
    if let Some(link) = me.link.as_mut() {
        for h in link.receive() {
            if let Heard::Sample { sample, .. } = h {
                me.robot.hear(&sample);
            }
        }
    }
    let step = me.robot.step(&others)?;
    me.clock += step.seconds;
    let now = me.clock;
    me.done =
        budget.is_some_and(|b| me.robot.steps >= b) || cfg.time_budget.is_some_and(|t| now >= t);
    let to = step.info.waypoint;
    if let Some(score) = step.info.score {
        truth.samples.push((now, to));
        if dirty.contains(&to) && cfg.time_budget.is_none_or(|t| now <= t) {
            truth.found.insert(to);
        }
        share_sample(robots, r, to, score, now)?;
    }
    if let Some(link) = robots[r].link.as_mut() {
        let (x, y) = map.cell_centre(to);
        link.publish_pose(to, [x, y, 0.0], now)?;
    }
    Ok(now)
}

fn robot_report(r: &MissionRobot) -> RobotReport {
    let (messages, bytes, drops) = match &r.link {
        Some(l) => (
            l.traffic().messages,
            l.traffic().payload_bytes,
            l.drops().values().sum(),
        ),
        None => r.traffic,
    };
    RobotReport {
        robot: r.robot.id,
        steps: r.robot.steps,
        vetoed_samples: r.robot.vetoed,
        heard_samples: r.robot.heard,
        end_time: r.clock,
        lost_at: r.lost_at,
        messages_sent: messages,
        bytes_sent: bytes,
        payloads_dropped: drops,
        trial: r.robot.trial.clone(),
    }
}

/// What a mission produced, before its totals.
pub struct Outcomes<'a> {
    pub map: String,
    pub controller: String,
    pub share: bool,
    pub budget: Option<u32>,
    pub time_budget: Option<f64>,
    /// The map's truly dirty cells.
    pub dirty: &'a BTreeSet<Cell>,
    /// (time the sample completed, cell), every robot's.
    pub samples: Vec<(f64, Cell)>,
    pub end_time: f64,
    pub end_reason: String,
    pub lost: Vec<(RobotId, f64, Vec<RobotId>)>,
}

/// The fleet totals of a mission from its robots' reports and samples
/// (shared by in-process missions and `fleet --processes`).
pub fn assemble(o: Outcomes<'_>, per_robot: Vec<RobotReport>) -> MissionReport {
    let Outcomes {
        map,
        controller,
        share,
        budget,
        time_budget,
        dirty,
        mut samples,
        end_time,
        end_reason,
        lost,
    } = o;
    let n = per_robot.len();
    // Samples of a cell already sampled, by any robot, at any time.
    let distinct: BTreeSet<Cell> = samples.iter().map(|&(_, c)| c).collect();
    let duplicates = samples.len() - distinct.len();
    // The recall curve, in mission time.
    samples.sort_by(|a, b| a.0.total_cmp(&b.0));
    // A sample that completes after the time budget does not count.
    samples.retain(|&(t, _)| time_budget.is_none_or(|b| t <= b));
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
        controller,
        robots: n,
        share,
        budget,
        time_budget,
        samples_per_find: (!seen.is_empty()).then(|| samples.len() as f64 / seen.len() as f64),
        dirty_cells: dirty.len(),
        recall: if dirty.is_empty() {
            1.0
        } else {
            recall_curve.last().map_or(0.0, |&(_, r)| r)
        },
        recall_curve,
        sample_times: samples
            .iter()
            .map(|&(t, c)| (t, dirty.contains(&c)))
            .collect(),
        sample_cells: samples.iter().map(|&(_, c)| c).collect(),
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
