//! The emulated audit robot (`auditrl sim-robot`): it stands in for BELUGA
//! behind the robot protocol (`auditrl_comms::robot`), so that deployment
//! runs end to end without hardware.
//!
//! Model. The robot plans with A* on the map's grid (the paper's global
//! planner; 8-connected by default, as a costmap planner moves), drives the
//! cell centres of the path and ends exactly on the goal, at the top speed
//! (0.25 m/s) and turning in place at once. A goal off the map, in an
//! obstacle or not reachable is answered `failed` with the reason. A sample
//! takes `seconds_per_sample` (press, wind, capture) and scores the cell it
//! stands on: its dirt level plus Gaussian noise, clamped to [0, 1]; a
//! sample asked for while driving is taken on arrival.
//!
//! Time. The robot's clock runs `speedup` times faster than the wall clock;
//! poses are published every `pose_period` seconds of robot time while it
//! drives or samples and every second (robot time) while it stands.

use std::time::{Duration, Instant};

use anyhow::Context;
use auditrl_comms::robot::{
    to_json, GoalMsg, GoalState, GoalStatusMsg, PoseMsg, RobotKeys, Ros2Keys, SampleCmd, ScoreMsg,
};
use auditrl_comms::robot_link::{Received, RobotLink};
use auditrl_comms::ZenohOptions;
use auditrl_env::path::astar;
use auditrl_env::ros_map::MapFrame;
use auditrl_env::sensor::SensorConfig;
use auditrl_env::{Cell, GridMap};
use nalgebra::{Isometry2, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[derive(Debug, Clone)]
pub struct SimRobotConfig {
    /// Robot seconds per wall second.
    pub speedup: f64,
    /// Top speed, m/s (the paper's 0.25).
    pub max_speed: f64,
    /// Press, wind and capture, robot seconds.
    pub seconds_per_sample: f64,
    /// Standard deviation of the sensor's Gaussian noise.
    pub noise_sigma: f32,
    /// A* moves diagonally too.
    pub diagonal: bool,
    /// Robot seconds between poses while moving or sampling.
    pub pose_period: f64,
    /// Speak ROS 2 (goal on `goal_pose`, pose on `amcl_pose`).
    pub ros2: Option<Ros2Keys>,
    /// Seeds the sensor noise.
    pub seed: u64,
    /// Fault injection: after this many goals the robot stops answering
    /// (it stays up but says nothing more), as a hung robot would.
    pub stop_after_goals: Option<u64>,
    /// Exit after this many wall seconds without a command (None: never).
    pub idle_exit: Option<f64>,
    /// Fault injection: before each score, publish a score outside [0, 1]
    /// and a pose off the map (what deploy must refuse).
    pub inject_garbage: bool,
}

impl Default for SimRobotConfig {
    fn default() -> Self {
        Self {
            speedup: 1.0,
            max_speed: 0.25,
            seconds_per_sample: 5.0,
            noise_sigma: 0.0,
            diagonal: true,
            pose_period: 0.1,
            ros2: None,
            seed: 0,
            stop_after_goals: None,
            idle_exit: None,
            inject_garbage: false,
        }
    }
}

/// What the emulated robot is doing.
enum Task {
    Idle,
    /// Driving the remaining points of a path to goal `id`.
    Driving {
        id: u64,
        points: Vec<(f64, f64)>,
        yaw: f64,
    },
    /// Sampling for goal `id`; done at this robot time.
    Sampling {
        id: u64,
        until: f64,
    },
}

pub struct SimRobot {
    map: GridMap,
    frame: MapFrame,
    cfg: SimRobotConfig,
    keys: RobotKeys,
    link: RobotLink,
    pose: (f64, f64, f64),
    task: Task,
    sensor: SensorConfig,
    rng: ChaCha8Rng,
    goals: u64,
    silent: bool,
    /// Ids for ROS 2 goals, which carry none.
    next_ros2_id: u64,
    /// A sample asked for while driving: taken on arrival (a robot does not
    /// sample on the move).
    pending_sample: Option<u64>,
}

impl SimRobot {
    /// Opens the robot's session; it stands on the map's start cell,
    /// heading along the grid's columns (east of the grid).
    pub fn open(
        map: GridMap,
        frame: MapFrame,
        name: &str,
        options: &ZenohOptions,
        cfg: SimRobotConfig,
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(
            cfg.speedup.is_finite() && cfg.speedup > 0.0,
            "--speedup must be a positive number, got {}",
            cfg.speedup
        );
        let keys = RobotKeys::new(name);
        let (reads, writes) = match &cfg.ros2 {
            Some(r) => (
                vec![r.goal_pose.clone(), keys.sample()],
                vec![r.amcl_pose.clone(), keys.goal_status(), keys.score()],
            ),
            None => (
                vec![keys.goal(), keys.sample()],
                vec![keys.pose(), keys.goal_status(), keys.score()],
            ),
        };
        let mut allowed = vec![keys.all()];
        if let Some(r) = &cfg.ros2 {
            allowed.extend([r.goal_pose.clone(), r.amcl_pose.clone()]);
        }
        let link = RobotLink::open(options, &reads, &writes, &allowed)
            .context("opening the robot's Zenoh session")?;
        let start = frame.pose_of(map.start(), 0.0);
        let sensor = SensorConfig {
            noise_sigma: cfg.noise_sigma,
            dirty_threshold: 0.0,
        };
        let rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        Ok(Self {
            pose: (
                start.translation.x,
                start.translation.y,
                start.rotation.angle(),
            ),
            map,
            frame,
            keys,
            link,
            task: Task::Idle,
            sensor,
            rng,
            goals: 0,
            silent: false,
            next_ros2_id: 0,
            pending_sample: None,
            cfg,
        })
    }

    fn put(&self, key: &str, payload: Vec<u8>) -> anyhow::Result<()> {
        if self.silent {
            return Ok(());
        }
        self.link.put(key, payload)?;
        Ok(())
    }

    fn publish_pose(&self, time: f64) -> anyhow::Result<()> {
        let (x, y, yaw) = self.pose;
        match &self.cfg.ros2 {
            Some(r) => {
                use auditrl_comms::ros2;
                let mut covariance = ros2::Covariance::default();
                // AMCL's usual order of magnitude: 5 cm, 3 degrees.
                covariance.0[0] = 0.0025;
                covariance.0[7] = 0.0025;
                covariance.0[35] = 0.0027;
                let msg = ros2::PoseWithCovarianceStamped {
                    header: ros2::Header {
                        stamp: ros2::Time::from_secs(time),
                        frame_id: "map".into(),
                    },
                    pose: ros2::PoseWithCovariance {
                        pose: ros2::Pose::planar(x, y, yaw),
                        covariance,
                    },
                };
                self.put(&r.amcl_pose, ros2::encode(&msg))
            }
            None => self.put(&self.keys.pose(), to_json(&PoseMsg { x, y, yaw, time })),
        }
    }

    fn status(&self, id: u64, status: GoalState, reason: Option<String>) -> anyhow::Result<()> {
        self.put(
            &self.keys.goal_status(),
            to_json(&GoalStatusMsg { id, status, reason }),
        )
    }

    /// The A* path (cell centres, then the goal itself) to a goal, or why
    /// there is none.
    fn plan(&self, goal: &GoalMsg) -> Result<Vec<(f64, f64)>, String> {
        let at = |x: f64, y: f64| self.frame.cell_of(&Isometry2::new(Vector2::new(x, y), 0.0));
        let to = at(goal.x, goal.y)
            .ok_or_else(|| format!("goal ({:.2}, {:.2}) is off the map", goal.x, goal.y))?;
        if self.map.is_obstacle(to) {
            return Err(format!(
                "goal ({:.2}, {:.2}) is in an obstacle (cell {to})",
                goal.x, goal.y
            ));
        }
        let from: Cell = at(self.pose.0, self.pose.1).ok_or("the robot is off the map")?;
        let cells = astar(&self.map, from, to, self.cfg.diagonal)
            .ok_or_else(|| format!("no path from cell {from} to cell {to}"))?;
        let mut points: Vec<(f64, f64)> = cells
            .iter()
            .skip(1)
            .take(cells.len().saturating_sub(2))
            .map(|&c| {
                let p = self.frame.pose_of(c, 0.0);
                (p.translation.x, p.translation.y)
            })
            .collect();
        points.push((goal.x, goal.y));
        Ok(points)
    }

    fn on_message(&mut self, r: Received, now: f64) -> anyhow::Result<()> {
        let goal = match &self.cfg.ros2 {
            Some(k) if r.key == k.goal_pose => {
                self.next_ros2_id += 1;
                Some(GoalMsg::decode_ros2(&r.key, &r.payload, self.next_ros2_id))
            }
            None if r.key == self.keys.goal() => Some(GoalMsg::decode(&r.key, &r.payload)),
            _ => None,
        };
        if let Some(goal) = goal {
            let goal = match goal {
                Ok(g) => g,
                Err(e) => {
                    tracing::warn!("goal refused: {e}");
                    return Ok(());
                }
            };
            self.goals += 1;
            if self.cfg.stop_after_goals.is_some_and(|n| self.goals > n) {
                if !self.silent {
                    tracing::warn!(
                        goals = self.goals - 1,
                        "fault injection: the robot stops answering"
                    );
                }
                self.silent = true;
                return Ok(());
            }
            match self.plan(&goal) {
                Ok(points) => {
                    tracing::debug!(id = goal.id, points = points.len(), "goal accepted");
                    self.status(goal.id, GoalState::Active, None)?;
                    self.task = Task::Driving {
                        id: goal.id,
                        points,
                        yaw: goal.yaw,
                    };
                }
                Err(reason) => {
                    tracing::info!(id = goal.id, "goal failed: {reason}");
                    self.status(goal.id, GoalState::Failed, Some(reason))?;
                    self.task = Task::Idle;
                }
            }
        } else if r.key == self.keys.sample() {
            match SampleCmd::decode(&r.key, &r.payload) {
                Ok(cmd) => match self.task {
                    Task::Driving { .. } => self.pending_sample = Some(cmd.id),
                    _ => {
                        self.task = Task::Sampling {
                            id: cmd.id,
                            until: now + self.cfg.seconds_per_sample,
                        }
                    }
                },
                Err(e) => tracing::warn!("sample command refused: {e}"),
            }
        }
        Ok(())
    }

    /// Moves the robot on to robot time `now`; answers what completes.
    fn advance(&mut self, dt: f64, now: f64) -> anyhow::Result<()> {
        match &mut self.task {
            Task::Idle => {}
            Task::Driving { id, points, yaw } => {
                drive(&mut self.pose, points, self.cfg.max_speed * dt);
                if points.is_empty() {
                    self.pose.2 = *yaw;
                    let id = *id;
                    self.task = match self.pending_sample.take() {
                        Some(id) => Task::Sampling {
                            id,
                            until: now + self.cfg.seconds_per_sample,
                        },
                        None => Task::Idle,
                    };
                    self.publish_pose(now)?;
                    self.status(id, GoalState::Succeeded, None)?;
                }
            }
            Task::Sampling { id, until } => {
                if now >= *until {
                    let id = *id;
                    self.task = Task::Idle;
                    self.answer_sample(id, now)?;
                }
            }
        }
        Ok(())
    }

    /// The sample `id` is done: its score goes out (after a rogue
    /// robot's garbage, with `inject_garbage`).
    fn answer_sample(&mut self, id: u64, now: f64) -> anyhow::Result<()> {
        let cell = self
            .frame
            .cell_of(&Isometry2::new(Vector2::new(self.pose.0, self.pose.1), 0.0));
        let dirt = cell.map_or(0.0, |c| self.map.dirt(c));
        let score = self.sensor.score(dirt, &mut self.rng) as f64;
        let send = |robot: &Self, score: f64| {
            let msg = ScoreMsg {
                id,
                score,
                time: now,
            };
            robot.put(&robot.keys.score(), to_json(&msg))
        };
        if self.cfg.inject_garbage {
            send(self, 1.5)?;
            let (x, y, yaw) = self.pose;
            self.pose = (x - 1000.0, y, yaw);
            self.publish_pose(now)?;
            self.pose = (x, y, yaw);
        }
        send(self, score)
    }

    /// Runs until the session closes or the idle exit.
    pub fn run(&mut self) -> anyhow::Result<()> {
        let t0 = Instant::now();
        let speedup = self.cfg.speedup;
        let clock = move |t: Instant| t.duration_since(t0).as_secs_f64() * speedup;
        let mut last = 0.0;
        let mut last_pose = f64::NEG_INFINITY;
        let mut last_command = Instant::now();
        self.publish_pose(0.0)?;
        loop {
            let busy = !matches!(self.task, Task::Idle);
            let period = if busy { self.cfg.pose_period } else { 1.0 };
            let now = clock(Instant::now());
            if now - last_pose >= period {
                self.publish_pose(now)?;
                last_pose = now;
            }
            // Wake for the next pose or when a message comes.
            let wait = ((last_pose + period - now) / self.cfg.speedup).clamp(0.0005, 0.5);
            if let Some(r) = self.link.recv_timeout(Duration::from_secs_f64(wait))? {
                last_command = Instant::now();
                let now = clock(Instant::now());
                self.advance(now - last, now)?;
                last = now;
                self.on_message(r, now)?;
            }
            let now = clock(Instant::now());
            self.advance(now - last, now)?;
            last = now;
            if let Some(idle) = self.cfg.idle_exit {
                if last_command.elapsed().as_secs_f64() > idle {
                    tracing::info!("no command for {idle} s: sim-robot exits");
                    return Ok(());
                }
            }
        }
    }
}

/// Drives `pose` along `points` (reached ones removed) for `budget`
/// metres, heading along the leg it is on.
fn drive(pose: &mut (f64, f64, f64), points: &mut Vec<(f64, f64)>, mut budget: f64) {
    while budget > 0.0 && !points.is_empty() {
        let (tx, ty) = points[0];
        let (dx, dy) = (tx - pose.0, ty - pose.1);
        let d = (dx * dx + dy * dy).sqrt();
        if d <= budget {
            (pose.0, pose.1) = (tx, ty);
            budget -= d;
            points.remove(0);
        } else {
            pose.0 += dx / d * budget;
            pose.1 += dy / d * budget;
            pose.2 = dy.atan2(dx);
            budget = 0.0;
        }
    }
}
