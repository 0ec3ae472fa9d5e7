//! N envs stepped as one batch, for training.
//!
//! All observations live in one contiguous row-major `n x obs_dim` f32
//! buffer; a step writes only what changed in each env's row, and nothing is
//! allocated per step. An env whose episode ends is reset at once (its row
//! then holds the new episode's first observation, as in Stable-Baselines3);
//! the observation it ended on is kept in `final_observations`, so that a
//! learner can bootstrap a truncated episode from it.
//!
//! A *fleet* batch (`new_fleet`) groups consecutive envs into fleets of
//! `robots` robots on one map (see [`crate::fleet`]): env `i` is robot
//! `i % robots` of fleet `i / robots`, and a fleet's robots step, share
//! their samples, end and reset together.
//!
//! With more maps than envs, an env moves on to another map at each reset
//! (env `i`'s `k`-th episode runs on map `(i + k * n) mod maps`), so that
//! every map of a large training pool is used; with at most as many maps as
//! envs, env `i` stays on map `i mod maps`. With level replay
//! (`set_level_replay`) the next map is drawn by its score instead
//! ([`crate::level_replay`]).

use std::sync::Arc;

use crate::audit_env::{EnvCore, EnvSnapshot, StepInfo};
use crate::config::EnvConfig;
use crate::error::EnvError;
use crate::fleet::fleet_starts;
use crate::level_replay::{LevelReplay, LevelReplayConfig};
use crate::map::{Cell, GridMap};
use crate::reward::EpisodeConfig;

#[derive(Debug, Clone)]
pub struct VecEnv {
    envs: Vec<EnvCore>,
    /// One env per map, when there are more maps than envs (else empty).
    pool: Vec<EnvCore>,
    /// The map index and episode count of each env.
    map_index: Vec<usize>,
    episodes: Vec<u64>,
    obs_dim: usize,
    num_actions: usize,
    obs: Vec<f32>,
    final_obs: Vec<f32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    infos: Vec<Option<StepInfo>>,
    /// Robots per fleet (1: independent envs).
    robots: usize,
    /// A fleet's episode limits (its robots' own cores are unlimited).
    fleet_episode: EpisodeConfig,
    /// Per map: where a fleet's robots start.
    starts: Vec<Vec<Cell>>,
    /// Per map, per robot of a fleet: the cells its target waypoints keep
    /// to (`set_territories`); empty: none.
    territories: Vec<Vec<Vec<bool>>>,
    /// Robots of a fleet pass through each other (`set_pass_through`).
    pass_through: bool,
    /// Scratch: the other robots' cells.
    occupied: Vec<Cell>,
    /// Draws each next map from the pool by score (`set_level_replay`).
    levels: Option<LevelReplay>,
}

impl VecEnv {
    /// `n` envs; env `i` runs on `maps[i % maps.len()]`. Every map must give
    /// observations of the same size (same map size for `global`).
    pub fn new(maps: &[Arc<GridMap>], n: usize, config: EnvConfig) -> Result<Self, EnvError> {
        Self::new_fleet(maps, n, 1, config)
    }

    /// `fleets` fleets of `robots` robots: `fleets * robots` envs. Fleet `f`
    /// runs on `maps[f % maps.len()]` (rotating as for single envs).
    pub fn new_fleet(
        maps: &[Arc<GridMap>],
        fleets: usize,
        robots: usize,
        config: EnvConfig,
    ) -> Result<Self, EnvError> {
        if robots == 0 {
            return Err(EnvError::config("robots", "a fleet has at least one robot"));
        }
        let fleet_episode = config.episode;
        let mut core_config = config;
        if robots > 1 {
            // The fleet decides when its episode ends.
            core_config.episode = EpisodeConfig::unlimited();
        }
        let starts = maps
            .iter()
            .map(|m| fleet_starts(m, robots))
            .collect::<Result<Vec<_>, _>>()?;
        let mut v = Self::build(maps, fleets * robots, robots, core_config)?;
        v.fleet_episode = fleet_episode;
        v.starts = starts;
        v.reset(0);
        Ok(v)
    }

    fn build(
        maps: &[Arc<GridMap>],
        n: usize,
        robots: usize,
        config: EnvConfig,
    ) -> Result<Self, EnvError> {
        if maps.is_empty() || n == 0 {
            return Err(EnvError::config(
                "num_envs",
                "needs at least one map and one env",
            ));
        }
        let groups = n / robots;
        let rotate = maps.len() > groups;
        let pool = if rotate {
            maps.iter()
                .map(|m| EnvCore::new(m.clone(), config))
                .collect::<Result<Vec<_>, _>>()?
        } else {
            Vec::new()
        };
        let envs = (0..n)
            .map(|i| match pool.get(i / robots) {
                Some(p) => Ok(p.clone()),
                None => EnvCore::new(maps[(i / robots) % maps.len()].clone(), config),
            })
            .collect::<Result<Vec<_>, _>>()?;
        let obs_dim = envs[0].obs_dim();
        if let Some((i, e)) = envs
            .iter()
            .chain(&pool)
            .enumerate()
            .find(|(_, e)| e.obs_dim() != obs_dim)
        {
            return Err(EnvError::Batch {
                index: i,
                message: format!(
                    "map {} gives {}-float observations but map {} gives {obs_dim}; \
                     use maps of one size or an egocentric observation",
                    e.map().name,
                    e.obs_dim(),
                    envs[0].map().name
                ),
            });
        }
        let num_actions = envs[0].num_actions();
        let v = Self {
            obs: vec![0.0; n * obs_dim],
            final_obs: vec![0.0; n * obs_dim],
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            infos: vec![None; n],
            map_index: (0..n).map(|i| (i / robots) % maps.len()).collect(),
            episodes: vec![0; n],
            pool,
            envs,
            obs_dim,
            num_actions,
            robots,
            fleet_episode: config.episode,
            starts: Vec::new(),
            territories: Vec::new(),
            pass_through: false,
            occupied: Vec::with_capacity(robots),
            levels: None,
        };
        Ok(v)
    }

    /// Robots per fleet.
    pub fn robots(&self) -> usize {
        self.robots
    }

    /// Resets every env; env `i`'s sensor noise is seeded from `(seed, i)`.
    pub fn reset(&mut self, seed: u64) {
        let d = self.obs_dim;
        for (i, (env, row)) in self
            .envs
            .iter_mut()
            .zip(self.obs.chunks_exact_mut(d))
            .enumerate()
        {
            let m = self.map_index[i];
            let start = self.starts[m][i % self.robots];
            env.reset_at(Some(env_seed(seed, i)), start, row);
            keep_to_territory(env, &self.territories, m, i % self.robots, row);
        }
        self.refresh_robots();
        self.rewards.fill(0.0);
        self.terminated.fill(false);
        self.truncated.fill(false);
        self.infos.fill(None);
    }

    /// Steps every env with its action. Actions are checked first: on an
    /// error no env has moved.
    pub fn step(&mut self, actions: &[usize]) -> Result<(), EnvError> {
        if actions.len() != self.envs.len() {
            return Err(EnvError::config(
                "actions",
                format!("{} actions for {} envs", actions.len(), self.envs.len()),
            ));
        }
        if let Some(i) = actions.iter().position(|&a| a >= self.num_actions) {
            return Err(EnvError::Batch {
                index: i,
                message: format!(
                    "action {} is out of range (0 to {})",
                    actions[i],
                    self.num_actions - 1
                ),
            });
        }
        if self.robots > 1 {
            return self.step_fleets(actions);
        }
        let d = self.obs_dim;
        for (i, (env, row)) in self
            .envs
            .iter_mut()
            .zip(self.obs.chunks_exact_mut(d))
            .enumerate()
        {
            let info = env.step_into(actions[i], row)?;
            self.rewards[i] = info.reward;
            self.terminated[i] = info.terminated;
            self.truncated[i] = info.truncated;
            self.infos[i] = Some(info);
            if info.done() {
                self.final_obs[i * d..(i + 1) * d].copy_from_slice(row);
                if !self.pool.is_empty() {
                    self.episodes[i] += 1;
                    let (k, groups) = (self.episodes[i], self.rewards.len());
                    let m = next_map(&mut self.levels, i, k, groups, self.pool.len());
                    self.map_index[i] = m;
                    env.switch_map(&self.pool[m]);
                }
                env.reset_into(None, row);
            }
        }
        Ok(())
    }

    /// One lockstep of every fleet: robots move in id order (a move into a
    /// cell another robot stands on is a collision, unless they pass
    /// through), then every unique sample is shared with the fleet's other
    /// robots; the fleet's episode ends when
    /// its robots' rewards sum to `max_reward` per robot (terminated) or after
    /// `max_steps` (truncated), for all its robots at once.
    fn step_fleets(&mut self, actions: &[usize]) -> Result<(), EnvError> {
        let n = self.robots;
        for lo in (0..self.envs.len()).step_by(n) {
            self.move_fleet(lo, &actions[lo..lo + n])?;
            let (terminated, truncated) = self.fleet_episode_over(lo);
            for r in lo..lo + n {
                self.terminated[r] = terminated;
                self.truncated[r] = truncated;
                if let Some(info) = self.infos[r].as_mut() {
                    info.terminated = terminated;
                    info.truncated = truncated;
                }
            }
            if terminated || truncated {
                self.next_fleet_episode(lo);
            }
            self.refresh_group(lo);
        }
        Ok(())
    }

    /// The robots of the fleet from env `lo` take `actions` in id order,
    /// then share their samples (at once with `pass_through`).
    fn move_fleet(&mut self, lo: usize, actions: &[usize]) -> Result<(), EnvError> {
        let (d, n) = (self.obs_dim, self.robots);
        for (r, &action) in (lo..).zip(actions) {
            self.occupied.clear();
            if !self.pass_through {
                self.occupied.extend(
                    (lo..lo + n)
                        .filter(|&q| q != r)
                        .map(|q| self.envs[q].position()),
                );
            }
            let row = &mut self.obs[r * d..(r + 1) * d];
            let info = self.envs[r].step_among(action, row, &self.occupied)?;
            self.rewards[r] = info.reward;
            self.infos[r] = Some(info);
            if self.pass_through {
                // Two robots may stand on one cell: share at once, so
                // the later one's sample of it is a repeat.
                self.share(lo, r);
            }
        }
        if !self.pass_through {
            for r in lo..lo + n {
                self.share(lo, r);
            }
        }
        Ok(())
    }

    /// Whether the episode of the fleet from env `lo` is over: terminated
    /// (its rewards sum to `max_reward` per robot, or with
    /// `end_when_all_sampled` every robot knows every cell sampled),
    /// truncated (out of steps or time).
    fn fleet_episode_over(&self, lo: usize) -> (bool, bool) {
        let fleet = &self.envs[lo..lo + self.robots];
        let total: f32 = fleet.iter().map(EnvCore::episode_reward).sum();
        let terminated = total >= self.fleet_episode.max_reward * self.robots as f32
            || (self.fleet_episode.end_when_all_sampled && fleet.iter().all(EnvCore::all_sampled));
        // The fleet's clock is its slowest robot's.
        let seconds = fleet.iter().map(EnvCore::elapsed).fold(0.0, f32::max);
        let truncated = !terminated && self.fleet_episode.out_of_time(fleet[0].steps(), seconds);
        (terminated, truncated)
    }

    /// Keeps the final observations of the fleet from env `lo`, then starts
    /// its next episode (on the pool's next map, if any).
    fn next_fleet_episode(&mut self, lo: usize) {
        let (d, n) = (self.obs_dim, self.robots);
        // The final observations show the others where they stand
        // after this step (the bootstrap's V(s_final) reads them).
        self.refresh_group(lo);
        self.final_obs[lo * d..(lo + n) * d].copy_from_slice(&self.obs[lo * d..(lo + n) * d]);
        let mut m = self.map_index[lo];
        if !self.pool.is_empty() {
            let k = self.episodes[lo] + 1;
            let groups = self.envs.len() / n;
            m = next_map(&mut self.levels, lo / n, k, groups, self.pool.len());
            for r in lo..lo + n {
                self.episodes[r] = k;
                self.map_index[r] = m;
                self.envs[r].switch_map(&self.pool[m]);
            }
        }
        for r in lo..lo + n {
            let row = &mut self.obs[r * d..(r + 1) * d];
            self.envs[r].reset_at(None, self.starts[m][r - lo], row);
            keep_to_territory(&mut self.envs[r], &self.territories, m, r - lo, row);
        }
    }

    /// Keeps every fleet robot's target waypoints to its territory, from
    /// now on and after every reset, as a fleet mission does
    /// (`EnvCore::set_territory`): `owners[m][c]` is the robot (0 to
    /// robots - 1) owning cell `c` of map `m` (the maps given to
    /// `new_fleet`, in order), any other value a cell of no robot. Refused
    /// without target waypoints, for a lone robot, or when the owners do
    /// not fit the maps.
    pub fn set_territories(&mut self, owners: &[Vec<usize>]) -> Result<(), EnvError> {
        let bad = |m: String| Err(EnvError::config("territories", m));
        if self.robots < 2 || !self.envs[0].config().target_waypoints {
            return bad("need fleets of 2 or more robots with target waypoints".into());
        }
        if owners.len() != self.starts.len() {
            return bad(format!(
                "{} splits for {} maps",
                owners.len(),
                self.starts.len()
            ));
        }
        let mut territories = Vec::with_capacity(owners.len());
        for (m, owner) in owners.iter().enumerate() {
            let cells = self.map_len(m);
            if owner.len() != cells {
                return bad(format!(
                    "map {m} has {cells} cells, its split {}",
                    owner.len()
                ));
            }
            territories.push(
                (0..self.robots)
                    .map(|r| owner.iter().map(|&o| o == r).collect())
                    .collect(),
            );
        }
        self.territories = territories;
        let d = self.obs_dim;
        for (i, (env, row)) in self
            .envs
            .iter_mut()
            .zip(self.obs.chunks_exact_mut(d))
            .enumerate()
        {
            let m = self.map_index[i];
            keep_to_territory(env, &self.territories, m, i % self.robots, row);
        }
        Ok(())
    }

    /// Draws every env's (or fleet's) next map from the pool by
    /// prioritized level replay, its scores reported through
    /// `level_replay_mut`, instead of in turn; draws are seeded from
    /// `seed`. Refused without a pool to draw from (no more maps than
    /// fleets: every env keeps its map).
    pub fn set_level_replay(
        &mut self,
        config: LevelReplayConfig,
        seed: u64,
    ) -> Result<(), EnvError> {
        if self.pool.is_empty() {
            return Err(EnvError::config(
                "level_replay",
                format!(
                    "needs more maps than the {} fleets of envs (each keeps its map)",
                    self.envs.len() / self.robots
                ),
            ));
        }
        self.levels = Some(LevelReplay::new(
            config,
            self.pool.len(),
            self.envs.len(),
            seed,
        )?);
        Ok(())
    }

    /// The level replay sampler, to report the learner's scores to (none
    /// without `set_level_replay`).
    pub fn level_replay_mut(&mut self) -> Option<&mut LevelReplay> {
        self.levels.as_mut()
    }

    pub fn level_replay(&self) -> Option<&LevelReplay> {
        self.levels.as_ref()
    }

    /// Cells of map `m` (of the maps given to `new_fleet`).
    fn map_len(&self, m: usize) -> usize {
        match self.pool.get(m) {
            Some(proto) => proto.map().len(),
            // Without a pool, fleet m is on map m (there are no more maps
            // than fleets).
            None => self.envs[m * self.robots].map().len(),
        }
    }

    /// Shares robot `r`'s sample of this step, if unique, with the other
    /// robots of fleet `lo`.
    fn share(&mut self, lo: usize, r: usize) {
        let Some(StepInfo {
            unique: true,
            score: Some(score),
            waypoint,
            ..
        }) = self.infos[r]
        else {
            return;
        };
        let d = self.obs_dim;
        for q in (lo..lo + self.robots).filter(|&q| q != r) {
            let row = &mut self.obs[q * d..(q + 1) * d];
            self.envs[q].mark_sampled(waypoint, score, row);
        }
    }

    /// Robots of a fleet pass through each other (`true`) instead of
    /// blocking: a move into another robot's cell is made, not a
    /// collision, and each sample is shared as soon as it is taken (so no
    /// two robots sample one cell). Training only: a policy that does not
    /// see the others (no robots channel) learns, in lockstep, to stand in
    /// deadlocks of two robots each moving into the other's cell. Default
    /// false.
    pub fn set_pass_through(&mut self, pass: bool) {
        self.pass_through = pass;
    }

    /// Rewrites the robots channel (if the config has one) of fleet `lo`'s
    /// robots from where the others stand.
    fn refresh_group(&mut self, lo: usize) {
        let (d, n) = (self.obs_dim, self.robots);
        if n < 2 || !self.envs[lo].config().robots_channel {
            return;
        }
        for r in lo..lo + n {
            self.occupied.clear();
            self.occupied.extend(
                (lo..lo + n)
                    .filter(|&q| q != r)
                    .map(|q| self.envs[q].position()),
            );
            self.envs[r].write_robots(&self.occupied, &mut self.obs[r * d..(r + 1) * d]);
        }
    }

    fn refresh_robots(&mut self) {
        for lo in (0..self.envs.len()).step_by(self.robots.max(1)) {
            self.refresh_group(lo);
        }
    }

    pub fn num_envs(&self) -> usize {
        self.envs.len()
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn num_actions(&self) -> usize {
        self.num_actions
    }
    /// `num_envs x obs_dim`, row-major: the observation each env acts on next.
    pub fn observations(&self) -> &[f32] {
        &self.obs
    }
    /// Row `i` is the observation env `i` ended its episode on, valid where
    /// the last step terminated or truncated it.
    /// Every env's action mask (`EnvCore::action_mask`), `n x num_actions`
    /// row-major, into `out`.
    pub fn action_masks(&self, out: &mut [bool]) {
        for (e, core) in self.envs.iter().enumerate() {
            core.action_mask(&mut out[e * self.num_actions..(e + 1) * self.num_actions]);
        }
    }

    /// Actions that are target waypoints (`EnvCore::target_actions`).
    pub fn target_actions(&self) -> usize {
        self.envs[0].target_actions()
    }

    /// Every env's target truth (`EnvCore::target_truth`), `n x
    /// target_actions`.
    pub fn target_truths(&self, out: &mut [f32]) {
        let r = self.target_actions();
        for (e, core) in self.envs.iter().enumerate() {
            core.target_truth(&mut out[e * r..(e + 1) * r]);
        }
    }

    pub fn final_observations(&self) -> &[f32] {
        &self.final_obs
    }
    pub fn rewards(&self) -> &[f32] {
        &self.rewards
    }
    pub fn terminated(&self) -> &[bool] {
        &self.terminated
    }
    pub fn truncated(&self) -> &[bool] {
        &self.truncated
    }
    /// The last step's info per env (`None` before the first step).
    pub fn infos(&self) -> &[Option<StepInfo>] {
        &self.infos
    }
    /// Every env's episode state.
    pub fn snapshot(&self) -> VecEnvSnapshot {
        VecEnvSnapshot {
            envs: self.envs.iter().map(EnvCore::snapshot).collect(),
            map_index: self.map_index.clone(),
            episodes: self.episodes.clone(),
            levels: self.levels.clone(),
        }
    }

    /// Restores a snapshot (same maps, same number of envs) and rewrites the
    /// observations.
    pub fn restore(&mut self, snapshot: &VecEnvSnapshot) -> Result<(), EnvError> {
        let n = self.envs.len();
        if snapshot.envs.len() != n || snapshot.map_index.len() != n || snapshot.episodes.len() != n
        {
            return Err(EnvError::config(
                "env snapshot",
                format!("{} envs saved, {n} running", snapshot.envs.len()),
            ));
        }
        self.check_levels(snapshot.levels.as_ref())?;
        let d = self.obs_dim;
        let rows = self.obs.chunks_exact_mut(d);
        for (i, ((env, row), s)) in self
            .envs
            .iter_mut()
            .zip(rows)
            .zip(&snapshot.envs)
            .enumerate()
        {
            let m = snapshot.map_index[i];
            if !self.pool.is_empty() {
                let proto = self.pool.get(m).ok_or_else(|| EnvError::Batch {
                    index: i,
                    message: format!("map {m} is not among the {} maps", self.pool.len()),
                })?;
                env.switch_map(proto);
            }
            env.restore(s, row).map_err(|e| EnvError::Batch {
                index: i,
                message: e.to_string(),
            })?;
            keep_to_territory(env, &self.territories, m, i % self.robots, row);
        }
        self.map_index.clone_from(&snapshot.map_index);
        self.episodes.clone_from(&snapshot.episodes);
        self.levels.clone_from(&snapshot.levels);
        self.refresh_robots();
        Ok(())
    }

    /// A snapshot's level replay state fits this batch: present exactly
    /// when this batch replays levels, for its pool and envs.
    fn check_levels(&self, saved: Option<&LevelReplay>) -> Result<(), EnvError> {
        match (saved, &self.levels) {
            (None, None) => Ok(()),
            (Some(s), Some(_)) => s.check_fits(self.pool.len(), self.envs.len()),
            (None, Some(_)) => Err(EnvError::config(
                "env snapshot",
                "has no level replay state, but this run replays levels",
            )),
            (Some(_), None) => Err(EnvError::config(
                "env snapshot",
                "has a level replay state, but this run does not replay levels",
            )),
        }
    }

    /// Which map (index into the maps given to `new`) each env is on.
    pub fn map_indices(&self) -> &[usize] {
        &self.map_index
    }

    pub fn envs(&self) -> &[EnvCore] {
        &self.envs
    }
}

/// The episode state of a whole `VecEnv`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VecEnvSnapshot {
    pub envs: Vec<EnvSnapshot>,
    pub map_index: Vec<usize>,
    pub episodes: Vec<u64>,
    /// The level replay sampler's state, if the batch replays levels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub levels: Option<LevelReplay>,
}

/// The map of fleet (or lone env) `g`'s `k`-th episode, of `groups`
/// fleets on a pool of `maps`: drawn by level replay, else the pool in
/// turn, `(g + k * groups) mod maps`.
fn next_map(
    levels: &mut Option<LevelReplay>,
    g: usize,
    k: u64,
    groups: usize,
    maps: usize,
) -> usize {
    match levels {
        Some(levels) => levels.draw(),
        None => ((g as u64 + k * groups as u64) % maps as u64) as usize,
    }
}

/// A well-mixed seed for env `i` of a batch seeded with `seed` (SplitMix64).
pub fn env_seed(seed: u64, i: usize) -> u64 {
    let mut z = seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Sets robot `r`'s territory on map `m` (none set: nothing) and rewrites
/// its targets in `row`.
fn keep_to_territory(
    env: &mut EnvCore,
    territories: &[Vec<Vec<bool>>],
    m: usize,
    r: usize,
    row: &mut [f32],
) {
    if let Some(t) = territories.get(m) {
        env.set_territory(Some(t[r].clone()), row);
    }
}
