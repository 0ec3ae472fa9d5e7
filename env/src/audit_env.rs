//! The dirt-exploration MDP for one robot (sections 4.1 and 5), Gym style.
//!
//! Each step the robot moves to the next waypoint (a blocked move leaves it
//! where it is and costs R_collision), then, if the action samples, the audit
//! sensor scores the cell it stands on. The episode terminates once the
//! cumulative reward reaches `episode.max_reward` and is truncated after
//! `episode.max_steps` steps; the two are reported apart so that learners
//! bootstrap through truncation only.

use std::sync::Arc;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::action::{Action, ActionSet};
use crate::config::EnvConfig;
use crate::error::{EnvError, MapError};
use crate::estimate::BestRate;
use crate::map::{Cell, GridMap};
use crate::observation::{sampled_value, ObservationEncoder};
use crate::reward::{RewardConfig, RewardTerms, SampleOutcome};
use crate::targets::{write_features, TargetFinder, Targets, TARGET_RULES};

/// What happened in one step, beyond the reward: the waypoint reached, the
/// sampling decision, the audit score and the reward terms that fired.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepInfo {
    /// 1 for the first step of an episode.
    pub step: u32,
    /// The cell the robot stood on before the step.
    pub from: Cell,
    /// The waypoint: the cell the robot stands on after the move (`from`
    /// again after a collision or a stay).
    pub waypoint: Cell,
    pub action: Action,
    /// The move was blocked (obstacle, off the map, another robot).
    pub collided: bool,
    /// The audit score, when the action sampled.
    pub score: Option<f32>,
    /// The sample was the first of its cell (false when not sampling).
    pub unique: bool,
    /// Ground truth: the waypoint's dirt level is above the dirty threshold.
    pub truly_dirty: bool,
    /// Mission seconds the step took (`EnvConfig::step_seconds`).
    pub seconds: f32,
    pub terms: RewardTerms,
    pub reward: f32,
    /// Cumulative reward of the episode after this step.
    pub episode_reward: f32,
    pub terminated: bool,
    pub truncated: bool,
}

impl StepInfo {
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// The state of one robot's episode, writing its observation into a slice it
/// does not own (so a vectorised env can keep all observations in one buffer).
#[derive(Debug, Clone)]
pub struct EnvCore {
    map: Arc<GridMap>,
    config: EnvConfig,
    encoder: ObservationEncoder,
    deltas: &'static [(i32, i32)],
    num_actions: usize,
    /// With target waypoints: their finder, and the targets of the state
    /// the observation shows.
    finder: Option<TargetFinder>,
    targets: Targets,
    /// Ground truth per cell: dirt level above the dirty threshold.
    truly_dirty: Vec<bool>,
    /// `config.reward` on this map (`RewardConfig::on_map`).
    reward: RewardConfig,
    // Episode state.
    pos: Cell,
    /// The sampled channel, row-major: 0 = not sampled, else `sampled_value`.
    sampled: Vec<f32>,
    steps: u32,
    /// Samples this robot took in the episode (not the cells others marked).
    own_samples: u32,
    /// Free cells of the map, and of them those not sampled yet (by this
    /// robot or, marked, by others): `episode.end_when_all_sampled` ends
    /// the episode at 0.
    free_cells: u32,
    unsampled: u32,
    /// Mission seconds since the episode began.
    elapsed: f32,
    episode_reward: f32,
    done: bool,
    rng: ChaCha8Rng,
}

impl EnvCore {
    pub fn new(map: Arc<GridMap>, config: EnvConfig) -> Result<Self, EnvError> {
        config.validate()?;
        check_reachable(&map, config.action_set)?;
        let threshold = config.sensor.dirty_threshold;
        let truly_dirty: Vec<bool> = map
            .cells()
            .map(|c| !map.is_obstacle(c) && map.dirt(c) > threshold)
            .collect();
        let free_cells = map.free_cells().count() as u32;
        Ok(Self {
            encoder: ObservationEncoder::with_robots_channel(
                config.observation,
                &map,
                config.robots_channel,
            )
            .with_summary(&map, config.summary_regions)
            .with_targets(config.targets_len()),
            deltas: config.action_set.deltas(),
            num_actions: config.num_actions(),
            finder: config.target_waypoints.then(|| {
                let mut finder = TargetFinder::new(&map, config.target_yields);
                if config.target_likely {
                    finder = finder.with_likely(BestRate::for_robot(&config, map.cell_size));
                }
                if config.target_fresh {
                    finder = finder.with_fresh(&map);
                }
                finder
            }),
            targets: [None; TARGET_RULES],
            reward: config
                .reward
                .on_map(truly_dirty.iter().filter(|&&d| d).count()),
            truly_dirty,
            pos: map.start(),
            sampled: vec![0.0; map.len()],
            steps: 0,
            own_samples: 0,
            free_cells,
            unsampled: free_cells,
            elapsed: 0.0,
            episode_reward: 0.0,
            done: false,
            rng: ChaCha8Rng::seed_from_u64(0),
            map,
            config,
        })
    }

    pub fn map(&self) -> &Arc<GridMap> {
        &self.map
    }
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }
    pub fn obs_dim(&self) -> usize {
        self.encoder.dim()
    }
    pub fn num_actions(&self) -> usize {
        self.num_actions
    }
    pub fn position(&self) -> Cell {
        self.pos
    }
    pub fn steps(&self) -> u32 {
        self.steps
    }
    /// Samples this robot took in the episode (cells another robot of the
    /// fleet sampled, `mark_sampled`, are not counted).
    pub fn own_samples(&self) -> u32 {
        self.own_samples
    }
    /// Mission seconds since the episode began.
    pub fn elapsed(&self) -> f32 {
        self.elapsed
    }
    pub fn episode_reward(&self) -> f32 {
        self.episode_reward
    }
    pub fn is_done(&self) -> bool {
        self.done
    }
    /// The sampled channel (see `observation`): 0 = not sampled.
    pub fn sampled_channel(&self) -> &[f32] {
        &self.sampled
    }
    /// Whether every free cell of the map is sampled: nothing is left to
    /// find.
    pub fn all_sampled(&self) -> bool {
        self.unsampled == 0
    }
    pub fn is_sampled(&self, cell: Cell) -> bool {
        self.sampled[self.map.index(cell)] > 0.0
    }

    /// The actions that are not known to be wasted, into `out` (one per
    /// action, true = allowed): a move into an obstacle or off the map is
    /// out, and so is sampling a cell already sampled (where the move ends).
    /// Stay without sampling is always allowed, so at least one action is.
    /// Other robots are not obstacles here: they move.
    ///
    /// With target waypoints, while any target is left the moves are out
    /// and the targets there are in: a masked policy chooses targets.
    pub fn action_mask(&self, out: &mut [bool]) {
        let moves = 2 * self.deltas.len();
        if self.targets.iter().any(Option::is_some) {
            out[..moves].fill(false);
            for (o, t) in out[moves..].iter_mut().zip(&self.targets) {
                *o = t.is_some();
            }
            return;
        }
        out[moves..].fill(false);
        for (p, &(dr, dc)) in self.deltas.iter().enumerate() {
            let to = self
                .map
                .offset(self.pos, dr, dc)
                .filter(|&c| !self.map.is_obstacle(c));
            out[2 * p] = to.is_some();
            out[2 * p + 1] = to.is_some_and(|c| !self.is_sampled(c));
        }
    }

    /// Starts a new episode and writes its first observation. `Some(seed)`
    /// reseeds the sensor noise; `None` continues the current stream.
    pub fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        let start = self.map.start();
        self.reset_at(seed, start, obs);
    }

    /// `reset_into`, starting on `start` (a free cell) rather than the map's
    /// start: robots of a fleet start side by side.
    pub fn reset_at(&mut self, seed: Option<u64>, start: Cell, obs: &mut [f32]) {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        self.pos = start;
        self.sampled.fill(0.0);
        self.unsampled = self.free_cells;
        self.steps = 0;
        self.own_samples = 0;
        self.elapsed = 0.0;
        self.episode_reward = 0.0;
        self.done = false;
        self.encoder.write_full(&self.sampled, self.pos, obs);
        self.refresh_targets(obs);
    }

    /// Keeps the target waypoints' rules to `territory` (see
    /// `TargetFinder::set_territory`) and rewrites their features in `obs`;
    /// nothing without target waypoints.
    pub fn set_territory(&mut self, territory: Option<Vec<bool>>, obs: &mut [f32]) {
        if let Some(f) = self.finder.as_mut() {
            f.set_territory(territory);
            self.refresh_targets(obs);
        }
    }

    /// The target waypoints of the current state (all none without them).
    pub fn targets(&self) -> &Targets {
        &self.targets
    }

    /// Actions that are target waypoints (the rules in use; 0 without
    /// target waypoints): the last ones of the action set.
    pub fn target_actions(&self) -> usize {
        self.num_actions - 2 * self.deltas.len()
    }

    /// Ground truth for each target action, into `out` (one per target
    /// action): 1 if its target cell is truly dirty, 0 if clean, -1 where
    /// the rule has no target. Not an observation: a training signal
    /// (`TrainConfig::target_dirt_loss`), which no policy sees when acting.
    pub fn target_truth(&self, out: &mut [f32]) {
        for (o, t) in out.iter_mut().zip(&self.targets) {
            *o = t.map_or(-1.0, |t| {
                self.truly_dirty[self.map.index(t.cell)] as u8 as f32
            });
        }
    }

    /// The move-and-sample action (`2 * p + S`) that `action` takes: itself
    /// for a move, the first move towards its target for a target action
    /// (a stay if that rule has no target). `action` must be in range.
    pub fn resolve_action(&self, action: usize) -> usize {
        match self.target_rule_of(action) {
            None => action,
            Some(k) => self.targets[k].map_or(0, |t| t.action()),
        }
    }

    /// Whether `action` is a target waypoint (the rule's index follows the
    /// move-and-sample actions) rather than a move of the action set.
    pub fn is_target_action(&self, action: usize) -> bool {
        self.target_rule_of(action).is_some()
    }

    /// The rule a target action stands for; `None` for a move.
    fn target_rule_of(&self, action: usize) -> Option<usize> {
        action.checked_sub(2 * self.deltas.len())
    }

    /// Finds the target waypoints again and writes their features into
    /// `obs` (nothing without target waypoints).
    fn refresh_targets(&mut self, obs: &mut [f32]) {
        let Some(finder) = self.finder.as_mut() else {
            return;
        };
        let map = &self.map;
        let sensor = &self.config.sensor;
        self.targets = finder.find(map, self.pos, &self.sampled, sensor, self.deltas);
        let range = self.encoder.targets_range();
        write_features(
            finder,
            &self.targets,
            &self.config,
            map,
            self.pos,
            &self.sampled,
            &mut obs[range],
        );
    }

    /// Moves by movement `m` of the action set unless an obstacle, the map's
    /// edge or an `occupied` cell is in the way; false for a collision.
    fn move_by(&mut self, m: usize, occupied: &[Cell]) -> bool {
        let (dr, dc) = self.deltas[m];
        if (dr, dc) == (0, 0) {
            return true;
        }
        match self.map.offset(self.pos, dr, dc) {
            Some(next) if !self.map.is_obstacle(next) && !occupied.contains(&next) => {
                self.pos = next;
                true
            }
            _ => false,
        }
    }

    /// The first sample of the free cell at index `i`: its value in the
    /// sampled channel, one cell fewer left unsampled.
    fn record_sample(&mut self, i: usize, score: f32) {
        self.sampled[i] = sampled_value(score);
        self.unsampled -= 1;
    }

    /// Samples the robot's cell: the sensor's score and what it was (a
    /// first sample of the cell is recorded in the sampled channel).
    fn sample_here(&mut self) -> (f32, SampleOutcome) {
        let i = self.map.index(self.pos);
        let sensor = &self.config.sensor;
        let score = sensor.score(self.map.dirt_levels()[i], &mut self.rng);
        let dirty = sensor.is_dirty(score);
        let unique = self.sampled[i] == 0.0;
        if unique {
            self.record_sample(i, score);
        }
        (score, SampleOutcome { dirty, unique })
    }

    /// Takes one step and updates `obs`, which must hold the observation this
    /// env wrote last (by `reset_into` or `step_into`): only what changed is
    /// written.
    #[inline]
    pub fn step_into(&mut self, action: usize, obs: &mut [f32]) -> Result<StepInfo, EnvError> {
        self.step_among(action, obs, &[])
    }

    /// Rewrites the robots channel of `obs` (if the config has one) from the
    /// other robots' cells.
    pub fn write_robots(&self, others: &[Cell], obs: &mut [f32]) {
        self.encoder.write_robots(self.pos, others, obs);
    }

    /// Records that `cell` was sampled with `score` by another robot of the
    /// fleet, and updates `obs`. Returns false if this robot knew it already,
    /// or if `cell` is an obstacle (no robot samples one: a peer that says
    /// so is wrong).
    pub fn mark_sampled(&mut self, cell: Cell, score: f32, obs: &mut [f32]) -> bool {
        let i = self.map.index(cell);
        if self.sampled[i] > 0.0 || self.map.is_obstacle(cell) {
            return false;
        }
        self.record_sample(i, score);
        self.encoder
            .write_sampled_cell(&self.sampled, self.pos, cell, obs);
        self.refresh_targets(obs);
        true
    }

    /// Puts the robot on `cell` (where a real robot's localisation says it
    /// is) and updates `obs`; no reward, no step counted. Deployment uses
    /// it with [`mark_sampled`](Self::mark_sampled) to keep the policy's
    /// observation in step with the robot.
    pub fn relocate(&mut self, cell: Cell, obs: &mut [f32]) -> Result<(), EnvError> {
        if !self.map.contains(cell) || self.map.is_obstacle(cell) {
            return Err(EnvError::Map(MapError::invalid(
                &self.map.name,
                format!("cell {cell} is off the map or an obstacle"),
            )));
        }
        let from = self.pos;
        self.pos = cell;
        self.encoder.update(&self.sampled, from, cell, None, obs);
        self.refresh_targets(obs);
        Ok(())
    }

    /// `step_into` among other robots: a move into a cell of `occupied` is a
    /// collision, as into an obstacle.
    #[inline]
    pub fn step_among(
        &mut self,
        action: usize,
        obs: &mut [f32],
        occupied: &[Cell],
    ) -> Result<StepInfo, EnvError> {
        if action >= self.num_actions {
            return Err(EnvError::ActionOutOfRange {
                action,
                set: self.config.action_set.name(),
                count: self.num_actions,
            });
        }
        if self.done {
            return Err(EnvError::EpisodeOver);
        }
        let action = self.resolve_action(action);
        let act = Action {
            movement: action >> 1,
            sample: action & 1 == 1,
        };
        let from = self.pos;
        let collided = !self.move_by(act.movement, occupied);
        let to = self.pos;
        let i = self.map.index(to);
        let (score, outcome) = act.sample.then(|| self.sample_here()).unzip();
        let unique = outcome.is_some_and(|o| o.unique);
        let terms = self.reward.terms(collided, outcome);
        let reward = terms.total();
        let moved = if to == from { 0.0 } else { 1.0 };
        let seconds = self
            .config
            .step_seconds(moved, self.map.cell_size, act.sample);
        self.steps += 1;
        self.own_samples += act.sample as u32;
        self.elapsed += seconds;
        self.episode_reward += reward;
        let episode = &self.config.episode;
        let terminated = self.episode_reward >= episode.max_reward
            || (episode.end_when_all_sampled && self.all_sampled());
        let truncated = !terminated && episode.out_of_time(self.steps, self.elapsed);
        self.done = terminated || truncated;
        self.encoder
            .update(&self.sampled, from, to, unique.then_some(to), obs);
        self.refresh_targets(obs);
        Ok(StepInfo {
            step: self.steps,
            from,
            waypoint: to,
            action: act,
            collided,
            score,
            unique,
            truly_dirty: self.truly_dirty[i],
            seconds,
            terms,
            reward,
            episode_reward: self.episode_reward,
            terminated,
            truncated,
        })
    }
}

/// An env's episode state, enough to restore it exactly (for resuming
/// training from a checkpoint).
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct EnvSnapshot {
    pub position: Cell,
    /// Sampled-channel values of the sampled cells, by row-major index.
    pub sampled: Vec<(u32, f32)>,
    pub steps: u32,
    /// This robot's samples (absent in snapshots written before it
    /// existed: 0).
    #[serde(default)]
    pub own_samples: u32,
    /// Mission seconds (absent in snapshots written before it existed).
    #[serde(default)]
    pub elapsed: f32,
    pub episode_reward: f32,
    pub done: bool,
    /// The sensor-noise stream: seed and position in it.
    pub rng_seed: [u8; 32],
    pub rng_word_pos: u128,
}

impl EnvCore {
    /// Moves this env onto the map of `proto` (an env built for it with the
    /// same config), keeping its own sensor-noise stream. The episode must
    /// then be reset.
    pub fn switch_map(&mut self, proto: &EnvCore) {
        self.map = proto.map.clone();
        self.encoder = proto.encoder.clone();
        self.finder.clone_from(&proto.finder);
        self.truly_dirty.clone_from(&proto.truly_dirty);
        self.reward = proto.reward;
        self.free_cells = proto.free_cells;
        self.sampled.resize(proto.sampled.len(), 0.0);
        self.done = true;
    }

    pub fn snapshot(&self) -> EnvSnapshot {
        EnvSnapshot {
            position: self.pos,
            sampled: self
                .sampled
                .iter()
                .enumerate()
                .filter(|(_, &v)| v > 0.0)
                .map(|(i, &v)| (i as u32, v))
                .collect(),
            steps: self.steps,
            own_samples: self.own_samples,
            elapsed: self.elapsed,
            episode_reward: self.episode_reward,
            done: self.done,
            rng_seed: self.rng.get_seed(),
            rng_word_pos: self.rng.get_word_pos(),
        }
    }

    /// Restores a snapshot taken on an env of the same map and writes its
    /// observation.
    pub fn restore(&mut self, s: &EnvSnapshot, obs: &mut [f32]) -> Result<(), EnvError> {
        let bad = |m: String| EnvError::config("env snapshot", m);
        if !self.map.contains(s.position) || self.map.is_obstacle(s.position) {
            return Err(bad(format!(
                "position {} is not a free cell of {}",
                s.position, self.map.name
            )));
        }
        self.sampled.fill(0.0);
        for &(i, v) in &s.sampled {
            let i = i as usize;
            if i >= self.sampled.len()
                || !(0.5..=1.0).contains(&v)
                || self.map.is_obstacle(self.map.cell_at(i))
            {
                return Err(bad(format!(
                    "sampled cell {i} = {v} does not fit {}",
                    self.map.name
                )));
            }
            self.sampled[i] = v;
        }
        let sampled = self.sampled.iter().filter(|&&v| v > 0.0).count() as u32;
        self.unsampled = self.free_cells - sampled;
        self.pos = s.position;
        self.steps = s.steps;
        self.own_samples = s.own_samples;
        self.elapsed = s.elapsed;
        self.episode_reward = s.episode_reward;
        self.done = s.done;
        self.rng = ChaCha8Rng::from_seed(s.rng_seed);
        self.rng.set_word_pos(s.rng_word_pos);
        self.encoder.write_full(&self.sampled, self.pos, obs);
        self.refresh_targets(obs);
        Ok(())
    }
}

/// Refuses a map on which some free cell cannot be reached from the start
/// with this action set (the paper set has no west move).
pub fn check_reachable(map: &GridMap, set: ActionSet) -> Result<(), EnvError> {
    let reach = map.reachable_from(map.start(), set.moving_deltas());
    if let Some(cell) = map.free_cells().find(|&c| !reach[map.index(c)]) {
        let hint = match set {
            ActionSet::Paper => {
                " (the paper action set moves only north, east and south of the start heading east; use action_set = compass)"
            }
            ActionSet::Compass => "",
        };
        return Err(MapError::Invalid {
            map: map.name.clone(),
            message: format!(
                "free cell {cell} cannot be reached from the start {} with the {} action set{hint}",
                map.start(),
                set.name()
            ),
        }
        .into());
    }
    Ok(())
}

/// One step's result, Gym style: `(obs, reward, terminated, truncated, info)`.
#[derive(Debug)]
pub struct Transition<'a> {
    pub obs: &'a [f32],
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
    pub info: StepInfo,
}

/// One robot's env with its own observation buffer: the Gym-style API.
#[derive(Debug, Clone)]
pub struct AuditEnv {
    core: EnvCore,
    obs: Vec<f32>,
}

impl AuditEnv {
    pub fn new(map: Arc<GridMap>, config: EnvConfig) -> Result<Self, EnvError> {
        let core = EnvCore::new(map, config)?;
        let mut obs = vec![0.0; core.obs_dim()];
        let mut core = core;
        core.reset_into(Some(0), &mut obs);
        Ok(Self { core, obs })
    }

    /// Starts an episode and returns its first observation.
    pub fn reset(&mut self, seed: Option<u64>) -> &[f32] {
        self.core.reset_into(seed, &mut self.obs);
        &self.obs
    }

    /// Takes one step. Errors on an action out of range or a finished episode.
    pub fn step(&mut self, action: usize) -> Result<Transition<'_>, EnvError> {
        let info = self.core.step_into(action, &mut self.obs)?;
        Ok(Transition {
            obs: &self.obs,
            reward: info.reward,
            terminated: info.terminated,
            truncated: info.truncated,
            info,
        })
    }

    pub fn observation(&self) -> &[f32] {
        &self.obs
    }
    pub fn core(&self) -> &EnvCore {
        &self.core
    }
    pub fn map(&self) -> &Arc<GridMap> {
        self.core.map()
    }
    pub fn config(&self) -> &EnvConfig {
        self.core.config()
    }
    pub fn position(&self) -> Cell {
        self.core.position()
    }
    pub fn obs_dim(&self) -> usize {
        self.core.obs_dim()
    }
    pub fn num_actions(&self) -> usize {
        self.core.num_actions()
    }
}
