//! Deployment (`auditrl deploy`): the paper's Algorithm 2 driving one robot
//! over the robot protocol (`auditrl_comms::robot`).
//!
//! Each step: take in the robot's pose (its localisation), put the robot
//! on that cell of the policy's observation, let the policy act (greedy,
//! with the loop guard, by default), send the waypoint goal (the next
//! cell's centre, heading as at the start), wait until the goal is reached
//! (within the tolerance) or has failed, then, if the action samples, send
//! the sampling command and wait for the audit score; record the waypoint;
//! repeat until the episode ends (the policy's reward cap or step limit,
//! or with `episode.end_when_all_sampled` once every free cell is sampled).
//!
//! A move the map says is blocked is not sent: the robot stays, as in the
//! env (a collision). A failed goal is recorded and the robot carries on
//! from where its pose says it is. A message that does not parse, a score
//! outside [0, 1] or a pose off the map is refused (logged and counted) and
//! does not count as the robot answering. When nothing valid comes from the
//! robot for `timeout`, deployment stops and the partial report is kept.
//!
//! Ground truth for the trial table: a sampled waypoint is dirty when its
//! audit score is above `dirty_threshold` (the paper's 0.25); a waypoint
//! not sampled is judged by the map's dirt layer (the dirt laid out for the
//! trial), which is all a Type-II error can be measured against.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use crate::fleet::controller::Controller;
use anyhow::{bail, Context};
use auditrl_comms::robot::{
    angle_diff, to_json, GoalMsg, GoalState, GoalStatusMsg, PoseMsg, RobotKeys, RobotMsgError,
    Ros2Keys, SampleCmd, ScoreMsg,
};
use auditrl_comms::robot_link::{Received, RobotLink};
use auditrl_comms::ZenohOptions;
use auditrl_env::reward::SampleOutcome;
use auditrl_env::ros_map::MapFrame;
use auditrl_env::{Cell, Decision, EnvCore, GridMap, Trial};
use nalgebra::{Isometry2, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::sync::Arc;

#[derive(Debug, Clone)]
pub struct DeployConfig {
    pub robot: String,
    /// A goal is reached within this distance, metres (the paper's 0.4).
    pub goal_tolerance_m: f64,
    /// ...and this heading error, radians (0.2).
    pub yaw_tolerance: f64,
    /// Stop when nothing valid comes from the robot for this long.
    pub timeout: Duration,
    /// A goal not reached in this long (wall time) counts as failed.
    pub goal_timeout: Duration,
    /// A score above this is dirty (the paper's real sensor: 0.25).
    pub dirty_threshold: f32,
    /// Steps of the episode (default: the policy's episode limit; a
    /// heuristic's: twice the map's free cells).
    pub max_steps: Option<u32>,
    /// Seeds action sampling (with `--sample`).
    pub seed: u64,
    /// Speak ROS 2 for goal and pose.
    pub ros2: Option<Ros2Keys>,
}

impl DeployConfig {
    pub fn new(robot: &str) -> Self {
        Self {
            robot: robot.into(),
            goal_tolerance_m: 0.4,
            yaw_tolerance: 0.2,
            timeout: Duration::from_secs(30),
            goal_timeout: Duration::from_secs(600),
            dirty_threshold: auditrl_env::sensor::REAL_SENSOR_DIRTY_THRESHOLD,
            max_steps: None,
            seed: 0,
            ros2: None,
        }
    }
}

/// One waypoint as the robot did it.
#[derive(Debug, Clone, Serialize)]
pub struct DeployWaypoint {
    pub index: usize,
    pub action: usize,
    /// The goal sent (map frame), or None for a move the map blocks.
    pub goal: Option<(f64, f64, f64)>,
    /// "reached", "blocked by the map", or "failed: <reason>".
    pub goal_result: String,
    /// The pose the robot reported after the goal (map frame).
    pub pose: (f64, f64, f64),
    pub cell: Cell,
    pub decision: Decision,
    pub score: Option<f64>,
    pub outcome: auditrl_env::Outcome,
    /// The robot's clock when the waypoint was done, seconds.
    pub time: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct DeployReport {
    pub robot: String,
    pub map: String,
    pub trial: Trial,
    pub waypoints: Vec<DeployWaypoint>,
    /// Path length summed over the poses heard, metres.
    pub driven_m: f64,
    /// Robot clock from the first pose to the last message, seconds.
    pub robot_time_s: f64,
    pub wall_time_s: f64,
    pub failed_goals: usize,
    pub episode_reward: f64,
    /// Refused payloads by reason.
    pub refused: BTreeMap<String, u64>,
    /// Why deployment ended.
    pub ended: String,
    /// False when it stopped early (the robot stopped answering).
    pub complete: bool,
}

enum Event {
    Pose(PoseMsg),
    Status(GoalStatusMsg),
    Score(ScoreMsg),
}

struct Robot<'a> {
    link: RobotLink,
    keys: RobotKeys,
    /// Where the pose comes from and the goal goes (JSON or ROS 2 keys).
    pose_key: String,
    goal_key: String,
    cfg: &'a DeployConfig,
    frame: MapFrame,
    pose: Option<PoseMsg>,
    first_time: Option<f64>,
    last_time: f64,
    last_heard: Instant,
    driven_m: f64,
    refused: BTreeMap<String, u64>,
}

impl Robot<'_> {
    fn refuse(&mut self, kind: &str, message: String) {
        let n = self.refused.entry(kind.to_string()).or_insert(0);
        *n += 1;
        if *n <= 3 {
            tracing::warn!("refused: {message}");
        }
    }

    /// What a payload on one of our keys says, or why it is refused
    /// (kind, message); None for a key we do not read.
    fn decode(&self, r: &Received) -> Option<Result<Event, (&'static str, String)>> {
        let (key, bytes) = (r.key.as_str(), r.payload.as_slice());
        let refused = |kind: &'static str| move |e: RobotMsgError| (kind, e.to_string());
        Some(if key == self.pose_key {
            let pose = match &self.cfg.ros2 {
                Some(_) => PoseMsg::decode_ros2(key, bytes),
                None => PoseMsg::decode(key, bytes),
            };
            pose.map_err(refused("malformed pose")).and_then(|p| {
                match self.frame.cell_of(&iso(p.x, p.y)) {
                    Some(_) => Ok(Event::Pose(p)),
                    None => Err((
                        "pose off the map",
                        format!("{key}: pose ({:.2}, {:.2}) is off the map", p.x, p.y),
                    )),
                }
            })
        } else if key == self.keys.goal_status() {
            GoalStatusMsg::decode(key, bytes)
                .map(Event::Status)
                .map_err(refused("malformed goal status"))
        } else if key == self.keys.score() {
            ScoreMsg::decode(key, bytes).map(Event::Score).map_err(|e| {
                let kind = match e {
                    RobotMsgError::BadScore { .. } => "score outside [0, 1]",
                    _ => "malformed score",
                };
                (kind, e.to_string())
            })
        } else {
            return None;
        })
    }

    /// Takes in a payload: a valid one updates what we know of the robot
    /// (and counts as it answering); a refused one is counted.
    fn parse(&mut self, r: Received) -> Option<Event> {
        let event = match self.decode(&r)? {
            Ok(e) => e,
            Err((kind, message)) => {
                self.refuse(kind, message);
                return None;
            }
        };
        self.last_heard = Instant::now();
        let time = match &event {
            Event::Pose(p) => Some(p.time),
            Event::Score(s) => Some(s.time),
            Event::Status(_) => None,
        };
        if let Some(t) = time {
            self.first_time.get_or_insert(t);
            self.last_time = self.last_time.max(t);
        }
        if let Event::Pose(p) = &event {
            if let Some(old) = self.pose {
                self.driven_m += (p.x - old.x).hypot(p.y - old.y);
            }
            self.pose = Some(*p);
        }
        Some(event)
    }

    /// Waits for an event `pick` accepts. `Ok(None)` at `deadline`; an
    /// error when the robot has said nothing valid for the timeout (if
    /// `silence_stops`).
    fn wait_for<T>(
        &mut self,
        what: &str,
        deadline: Instant,
        silence_stops: bool,
        mut pick: impl FnMut(&Self, &Event) -> Option<T>,
    ) -> anyhow::Result<Option<T>> {
        loop {
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let silent_for = now.duration_since(self.last_heard);
            if silence_stops && silent_for >= self.cfg.timeout {
                bail!(
                    "robot {} stopped answering: nothing valid on {} for {:.0} s while waiting for {what}",
                    self.cfg.robot,
                    self.keys.all(),
                    silent_for.as_secs_f64()
                );
            }
            let wait = (deadline - now)
                .min(self.cfg.timeout.saturating_sub(silent_for))
                .max(Duration::from_millis(1));
            if let Some(r) = self.link.recv_timeout(wait)? {
                if let Some(e) = self.parse(r) {
                    if let Some(t) = pick(self, &e) {
                        return Ok(Some(t));
                    }
                }
            }
        }
    }

    fn near(&self, goal: &GoalMsg) -> bool {
        self.pose.is_some_and(|p| {
            (p.x - goal.x).hypot(p.y - goal.y) <= self.cfg.goal_tolerance_m
                && angle_diff(p.yaw, goal.yaw).abs() <= self.cfg.yaw_tolerance
        })
    }

    /// Sends `goal` and waits for its end: Ok(None) reached, Ok(Some(why))
    /// failed.
    fn drive(&mut self, goal: &GoalMsg) -> anyhow::Result<Option<String>> {
        let payload = match &self.cfg.ros2 {
            Some(_) => auditrl_comms::ros2::encode(&goal.to_ros2(self.last_time)),
            None => to_json(goal),
        };
        self.link.put(&self.goal_key, payload)?;
        let deadline = Instant::now() + self.cfg.goal_timeout;
        let what = format!("goal {} to be reached", goal.id);
        let ended = match &self.cfg.ros2 {
            // Nav2's goal has no status topic here: reached = the pose is
            // within the tolerance. AMCL publishes as the robot moves, so a
            // robot silent for the timeout while short of its goal has
            // stopped answering (or is stuck: raise --timeout for that).
            Some(_) => {
                if self.near(goal) {
                    Some(None)
                } else {
                    self.wait_for(&what, deadline, true, |me, e| {
                        matches!(e, Event::Pose(_) if me.near(goal)).then_some(None)
                    })?
                }
            }
            None => self.wait_for(&what, deadline, true, |_, e| match e {
                Event::Status(s) if s.id == goal.id => match s.status {
                    GoalState::Active => None,
                    GoalState::Succeeded => Some(None),
                    GoalState::Failed => Some(Some(
                        s.reason.clone().unwrap_or_else(|| "no reason given".into()),
                    )),
                },
                _ => None,
            })?,
        };
        Ok(match ended {
            Some(r) => r,
            None => Some(format!(
                "not reached within {:.0} s",
                self.cfg.goal_timeout.as_secs_f64()
            )),
        })
    }

    fn sample(&mut self, id: u64) -> anyhow::Result<ScoreMsg> {
        self.link
            .put(&self.keys.sample(), to_json(&SampleCmd { id }))?;
        let far = Instant::now() + Duration::from_secs(365 * 24 * 3600);
        let s = self.wait_for(
            &format!("the score of sample {id}"),
            far,
            true,
            |_, e| match e {
                Event::Score(s) if s.id == id => Some(*s),
                _ => None,
            },
        )?;
        s.context("no score")
    }
}

fn iso(x: f64, y: f64) -> Isometry2<f64> {
    Isometry2::new(Vector2::new(x, y), 0.0)
}

/// Where a waypoint's goal left the robot.
struct GoalOutcome {
    /// The goal sent (map frame), or None for a move the map blocks.
    goal: Option<(f64, f64, f64)>,
    /// "reached", "blocked by the map", or "failed: <reason>".
    result: String,
    /// The move did not happen as the policy chose it (a collision).
    blocked: bool,
    /// The cell the robot is on now.
    cell: Cell,
}

impl<'a> Robot<'a> {
    /// Opens the Zenoh session that reads the robot's pose, goal status
    /// and scores and writes its goals and sampling commands.
    fn open(
        cfg: &'a DeployConfig,
        frame: MapFrame,
        options: &ZenohOptions,
    ) -> anyhow::Result<Self> {
        let keys = RobotKeys::new(&cfg.robot);
        let mut allowed = vec![keys.all()];
        let mut reads = vec![keys.score()];
        let (pose_key, goal_key) = match &cfg.ros2 {
            Some(r) => {
                allowed.extend([r.goal_pose.clone(), r.amcl_pose.clone()]);
                (r.amcl_pose.clone(), r.goal_pose.clone())
            }
            None => {
                reads.push(keys.goal_status());
                (keys.pose(), keys.goal())
            }
        };
        reads.push(pose_key.clone());
        let writes = [goal_key.clone(), keys.sample()];
        let link = RobotLink::open(options, &reads, &writes, &allowed)
            .context("opening deploy's Zenoh session")?;
        Ok(Self {
            link,
            keys,
            pose_key,
            goal_key,
            cfg,
            frame,
            pose: None,
            first_time: None,
            last_time: 0.0,
            last_heard: Instant::now(),
            driven_m: 0.0,
            refused: BTreeMap::new(),
        })
    }

    /// Where the robot is: its first pose and the free cell under it, once
    /// someone reads the goals.
    fn locate(&mut self, map: &GridMap) -> anyhow::Result<(PoseMsg, Cell)> {
        let robot = &self.cfg.robot;
        let deadline = Instant::now() + self.cfg.timeout;
        let pose = self
            .wait_for("its first pose", deadline, true, |_, e| match e {
                Event::Pose(p) => Some(*p),
                _ => None,
            })
            .and_then(|p| p.context("no pose"))
            .with_context(|| format!("robot {robot} is not there"))?;
        if !self.link.wait_for_reader(&self.goal_key, self.cfg.timeout) {
            bail!(
                "nobody subscribes to {}: is the robot's bridge up?",
                self.goal_key
            );
        }
        let cell = map_cell(map, &self.frame, &pose).with_context(|| {
            format!(
                "the robot's pose ({:.2}, {:.2}) is not on a free cell of {}",
                pose.x, pose.y, map.name
            )
        })?;
        Ok((pose, cell))
    }

    /// Drives from `cell` to the neighbour `target` (None: the map blocks
    /// the move, which is not sent). An error when the robot stopped
    /// answering.
    fn move_to(
        &mut self,
        map: &GridMap,
        cell: Cell,
        target: Option<Cell>,
        id: u64,
        heading: f64,
    ) -> anyhow::Result<GoalOutcome> {
        let Some(t) = target else {
            let result = "blocked by the map".to_string();
            return Ok(GoalOutcome {
                goal: None,
                result,
                blocked: true,
                cell,
            });
        };
        let p = self.frame.pose_of(t, 0.0);
        let (x, y) = (p.translation.x, p.translation.y);
        let goal = GoalMsg {
            id,
            x,
            y,
            yaw: heading,
        };
        let sent = Some((goal.x, goal.y, goal.yaw));
        Ok(match self.drive(&goal)? {
            None => {
                if !self.near(&goal) {
                    tracing::warn!(
                        id,
                        "the robot says goal {id} succeeded, but its pose is beyond the tolerance"
                    );
                }
                GoalOutcome {
                    goal: sent,
                    result: "reached".into(),
                    blocked: false,
                    cell: t,
                }
            }
            Some(why) => {
                tracing::warn!(id, "goal failed: {why}");
                // Carry on from where the robot is.
                let here = self.pose.and_then(|p| map_cell(map, &self.frame, &p));
                let result = format!("failed: {why}");
                GoalOutcome {
                    goal: sent,
                    result,
                    blocked: true,
                    cell: here.unwrap_or(cell),
                }
            }
        })
    }
}

/// The episode on the robot: the env that holds the policy's view, the
/// trial table and the waypoints so far.
struct Episode {
    map: Arc<GridMap>,
    frame: MapFrame,
    env_cfg: auditrl_env::EnvConfig,
    env: EnvCore,
    obs: Vec<f32>,
    trial: Trial,
    waypoints: Vec<DeployWaypoint>,
    failed_goals: usize,
    cell: Cell,
    start_pose: PoseMsg,
    /// Every goal keeps the start's heading.
    heading: f64,
    rng: ChaCha8Rng,
}

impl Episode {
    /// The episode at the robot's start cell, the env reset with `seed`.
    fn start(
        map: Arc<GridMap>,
        frame: MapFrame,
        env_cfg: auditrl_env::EnvConfig,
        start: Cell,
        start_pose: PoseMsg,
        seed: u64,
    ) -> anyhow::Result<Self> {
        let mut env = EnvCore::new(map.clone(), env_cfg)?;
        let mut obs = vec![0.0; env_cfg.obs_dim(map.rows(), map.cols())];
        env.reset_at(Some(seed), start, &mut obs);
        let mut run = Episode {
            trial: Trial::starting_at(&map, &env_cfg, start),
            map,
            frame,
            env_cfg,
            env,
            obs,
            waypoints: Vec::new(),
            failed_goals: 0,
            cell: start,
            start_pose,
            heading: frame.origin.rotation.angle(),
            rng: ChaCha8Rng::seed_from_u64(seed),
        };
        run.trial.start_location = run.grid_xy(&start_pose);
        Ok(run)
    }

    fn grid_xy(&self, p: &PoseMsg) -> (f32, f32) {
        let (x, y) = self.frame.to_grid(p.x, p.y);
        (x as f32, y as f32)
    }

    /// One waypoint: the controller acts, the robot drives (and samples),
    /// the trial records it. Ok(Some(why)) when the robot stopped
    /// answering; an error for a fault of ours.
    fn step(
        &mut self,
        controller: &mut Controller,
        robot: &mut Robot,
        step: u32,
    ) -> anyhow::Result<Option<String>> {
        let action = controller.choose(&self.env, &self.obs, &[], &mut self.rng)?;
        let sample = action & 1 == 1;
        let (dr, dc) = self.env_cfg.action_set.deltas()[action >> 1];
        let map = &self.map;
        let target = map
            .offset(self.cell, dr, dc)
            .filter(|c| !map.is_obstacle(*c));
        let id = step as u64 + 1;
        let moved = match robot.move_to(map, self.cell, target, id, self.heading) {
            Ok(m) => m,
            Err(e) => return Ok(Some(format!("{e:#}"))),
        };
        // A goal that was sent and did not take the robot there failed.
        self.failed_goals += (moved.goal.is_some() && moved.blocked) as usize;
        self.cell = moved.cell;
        self.env.relocate(self.cell, &mut self.obs)?;
        let score = match sample.then(|| robot.sample(id)).transpose() {
            Ok(s) => s.map(|s| s.score),
            Err(e) => return Ok(Some(format!("{e:#}"))),
        };
        let unique = !self.env.is_sampled(self.cell);
        if let Some(s) = score {
            self.env.mark_sampled(self.cell, s as f32, &mut self.obs);
        }
        self.record(action, score, unique, moved, robot)?;
        Ok(None)
    }

    /// Writes one done waypoint into the trial table (its reward too) and
    /// the deployment's own record of goals and poses; `score` is the
    /// sample's, None when the waypoint took none.
    fn record(
        &mut self,
        action: usize,
        score: Option<f64>,
        unique: bool,
        moved: GoalOutcome,
        robot: &Robot,
    ) -> anyhow::Result<()> {
        let dirty_threshold = self.env_cfg.sensor.dirty_threshold;
        let cell = self.cell;
        let truly_dirty = match score {
            Some(s) => s as f32 > dirty_threshold,
            None => self.map.dirt(cell) > dirty_threshold,
        };
        let pose = robot.pose.unwrap_or(self.start_pose);
        let decision = if score.is_some() {
            Decision::Sample
        } else {
            Decision::NotSample
        };
        let xy = self.grid_xy(&pose);
        let level = score.map(|s| s as f32);
        self.trial
            .push(cell, xy, decision, truly_dirty, level, moved.blocked);
        let outcome = score.map(|s| SampleOutcome {
            dirty: s as f32 > dirty_threshold,
            unique,
        });
        self.trial.total_reward += self.env_cfg.reward.terms(moved.blocked, outcome).total() as f64;
        let rec = self.trial.waypoints.last().copied().context("a waypoint")?;
        tracing::info!(
            waypoint = rec.index,
            cell = %cell,
            decision = decision.label(),
            score = ?score,
            result = rec.outcome.label(),
            "waypoint done"
        );
        self.waypoints.push(DeployWaypoint {
            index: rec.index,
            action,
            goal: moved.goal,
            goal_result: moved.result,
            pose: (pose.x, pose.y, pose.yaw),
            cell,
            decision,
            score,
            outcome: rec.outcome,
            time: robot.last_time,
        });
        Ok(())
    }
}

/// Runs Algorithm 2 with `controller` (a policy or a heuristic) on the
/// robot. Errors before the first waypoint (no session, no pose) are
/// returned; a robot that stops answering later ends the run with
/// `complete = false` and the report of what was done.
pub fn run_deploy(
    controller: &mut Controller,
    map: Arc<GridMap>,
    frame: MapFrame,
    options: &ZenohOptions,
    cfg: &DeployConfig,
) -> anyhow::Result<DeployReport> {
    let started = Instant::now();
    let mut env_cfg = controller.mission_env(&auditrl_env::EnvConfig::default());
    env_cfg.sensor.dirty_threshold = cfg.dirty_threshold;
    controller.check_env(&env_cfg, &map)?;
    let episode = controller.episode(&map);
    let max_steps = cfg.max_steps.unwrap_or(episode.max_steps);
    let mut robot = Robot::open(cfg, frame, options)?;
    let (start_pose, start) = robot.locate(&map)?;
    tracing::info!(
        robot = cfg.robot,
        map = map.name,
        x = start_pose.x,
        y = start_pose.y,
        cell = %start,
        max_steps,
        "deployment starts"
    );
    let mut run = Episode::start(map.clone(), frame, env_cfg, start, start_pose, cfg.seed)?;
    let mut ended = format!("{max_steps} steps done");
    let mut complete = true;
    for step in 0..max_steps {
        if let Some(why) = run.step(controller, &mut robot, step)? {
            (ended, complete) = (why, false);
            break;
        }
        if run.trial.total_reward >= episode.max_reward as f64 {
            ended = format!("reward cap {} reached", episode.max_reward);
            break;
        }
        if episode.end_when_all_sampled && run.env.all_sampled() {
            ended = "every free cell sampled".to_string();
            break;
        }
    }
    let reward = run.trial.total_reward;
    Ok(DeployReport {
        robot: cfg.robot.clone(),
        map: map.name.clone(),
        trial: run.trial,
        waypoints: run.waypoints,
        driven_m: robot.driven_m,
        robot_time_s: robot.last_time - robot.first_time.unwrap_or(0.0),
        wall_time_s: started.elapsed().as_secs_f64(),
        failed_goals: run.failed_goals,
        episode_reward: reward,
        refused: robot.refused,
        ended,
        complete,
    })
}

/// The free cell under a pose, if any.
fn map_cell(map: &GridMap, frame: &MapFrame, p: &PoseMsg) -> Option<Cell> {
    frame
        .cell_of(&iso(p.x, p.y))
        .filter(|c| !map.is_obstacle(*c))
}
