//! The rollout loop shared by every on-policy algorithm (SB3's
//! `OnPolicyAlgorithm.collect_rollouts` + `learn`): act in a `VecEnv`, fill
//! the rollout buffer, compute GAE, hand the rollout to the algorithm.
//!
//! Determinism: the network is initialised from `seed`; update `k` draws its
//! actions and minibatch order from its own stream `(seed, k)`. With the env
//! states, the weights and Adam's state saved in a checkpoint, a resumed run
//! continues exactly as an unbroken one (same seed, same thread count).

use std::sync::Arc;
use std::time::Instant;

use auditrl_env::vec_env::env_seed;
use auditrl_env::{expand_spec, load_map, EnvConfig, GridMap, VecEnv};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::algorithm::{AlgorithmConfig, OnPolicyAlgorithm, UpdateStats};
use crate::algorithms::ppo::PpoConfig;
use crate::buffer::{GaeConfig, RolloutBuffer};
use crate::distribution::{log_softmax, mask_logits, sample};
use crate::error::{AgentError, Result};
use crate::learner::Learner;
use crate::network::{ActorCritic, NetworkConfig};
use crate::optim::AdamConfig;
use crate::territory::territories;

/// The `mission` profile's training maps: 30 seeds of eight generated
/// families, every dirt model and layout, at sizes and densities the
/// held-out suite does not have (so a study's maps differ from these in
/// size and density, not only in seed).
pub const MISSION_MAPS: &[&str] = &[
    "gen:14x14:floor:open:dirt=0.08:seed=0..30",
    "gen:18x18:floor:rooms:dirt=0.12:seed=0..30",
    "gen:22x22:floor:open:dirt=0.18:seed=0..30",
    "gen:10x10:floor:corridors:dirt=0.18:seed=0..30",
    "gen:18x18:clusters:open:dirt=0.12:seed=0..30",
    "gen:22x22:clusters:rooms:dirt=0.08:seed=0..30",
    "gen:14x14:near-obstacles:corridors:dirt=0.25:seed=0..30",
    "gen:18x18:uniform:rooms:dirt=0.08:seed=0..30",
];

/// The `mission` profile's episode: mission seconds per training episode.
pub const MISSION_SECONDS: f32 = 1500.0;

/// Everything a training run is made of. Unknown fields are refused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Seeds the network's initialisation, the envs and every update's
    /// action sampling and minibatch shuffling.
    pub seed: u64,
    /// Maps the envs cycle through (names, generator specs or files).
    pub maps: Vec<String>,
    /// Env steps to train for (summed over envs).
    pub total_steps: u64,
    /// Parallel envs (Table 2's `num_workers`: 20).
    pub num_envs: usize,
    /// Robots per env. Above 1, each env is a fleet (`auditrl_env::fleet`):
    /// its robots share the sampled set and block each other, and all of
    /// them act with the one policy being trained (parameter sharing, as in
    /// IPPO/MAPPO), each from its own observation. Default 1.
    pub robots: usize,
    /// With `robots` above 1: train a separate policy per robot (robot r of
    /// every fleet acts with, and learns into, policy r; each has its own
    /// network, optimiser, rollout buffer and update), instead of one
    /// shared policy. Default false.
    pub separate_policies: bool,
    /// Not in the paper: with `robots` above 1 and target waypoints, each
    /// robot's target waypoints keep to its territory of the fleet's split
    /// (`crate::territory::territories`) until it is done, as they do in a
    /// fleet mission sharing its samples, so a policy trains on the fleets
    /// it will run in. Default false (every robot's rules see the whole
    /// map).
    pub territories: bool,
    /// Not in the paper: with `robots` above 1, the robots of a training
    /// fleet pass through each other instead of blocking, and each sample
    /// is shared as soon as it is taken (`VecEnv::set_pass_through`).
    /// Missions still block. Without it a policy that does not see the
    /// others (no robots channel) learns, in lockstep, to stand in
    /// deadlocks: two robots each moving into the other's cell for the
    /// rest of the episode (session 19, with `territories`: episodes of
    /// -1,000 and the policy's entropy near 0). Default false.
    pub pass_through: bool,
    /// Steps per env per rollout; a rollout is `num_envs * num_steps`
    /// transitions. Default 64: a few episodes of at most 35 steps per env.
    pub num_steps: usize,
    /// Adam's learning rate. Default 5e-4, annealed: measured on the paper
    /// maps, CleanRL's 2.5e-4 reached a mean reward of 5 only near 100k
    /// steps and 1e-3 (Table 2) was unstable (see the issue notes). The
    /// `paper` profile keeps Table 2's 1e-3.
    pub learning_rate: f64,
    /// Anneal the learning rate linearly to 0 over the run (CleanRL: true).
    pub anneal_lr: bool,
    /// Discount (Table 2: 0.99), per step unless `discount_seconds`.
    pub gamma: f32,
    /// Not in the paper: discount by mission time instead of by step. A
    /// step that took `dt` seconds (the paper's motion model: a 1 m move at
    /// 0.25 m/s is 4 s, a sample 5 s more) is discounted by
    /// `gamma^(dt / discount_seconds)`, so that a sample costs what its time
    /// costs. Default none (per step). The `mission` profile uses 4 s: gamma
    /// per 1 m move.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub discount_seconds: Option<f32>,
    /// Not in the paper: the logits' biases at initialisation, one per
    /// action (moves, then target rules), e.g. to start a policy near one
    /// rule's choice and let PPO improve on it. Default empty: all 0
    /// (CleanRL's).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub initial_logit_bias: Vec<f32>,
    /// GAE lambda (CleanRL, SB3: 0.95).
    pub gae_lambda: f32,
    /// Global gradient-norm clip (CleanRL, SB3: 0.5); `None` for none.
    pub max_grad_norm: Option<f64>,
    pub adam: AdamConfig,
    pub network: NetworkConfig,
    pub env: EnvConfig,
    pub algorithm: AlgorithmConfig,
    /// Write a checkpoint every this many updates (and at the end).
    pub checkpoint_every: u64,
    /// Not in the paper: prioritized level replay (Jiang et al., 2021;
    /// `auditrl_env::level_replay`). Each env's next map is drawn from the
    /// pool by its last episode's mean absolute GAE advantage, the maps the
    /// policy still mispredicts most often, instead of in turn. Needs more
    /// maps than envs. Default none (in turn). `--set level_replay={}`
    /// takes the paper's temperature 0.1 and staleness 0.1.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub level_replay: Option<auditrl_env::level_replay::LevelReplayConfig>,
    /// Not in the paper: an auxiliary loss of this weight (an auxiliary
    /// task, as UNREAL's, Jaderberg et al. 2017). A second head on the
    /// policy's last hidden layer predicts, for every target action,
    /// whether its target cell is truly dirty (`EnvCore::target_truth`),
    /// by binary cross-entropy added to every algorithm's loss. The
    /// rollout learns the outcome of the target it chose; this tells the
    /// network the outcome of every target it could have chosen, so its
    /// features learn where dirt lies on the map at hand. The head is
    /// never acted on; the truth is read in training only. Needs
    /// `env.target_waypoints`; sets `network.target_dirt_head`. Default
    /// none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub target_dirt_loss: Option<f32>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            maps: ["paper-1", "paper-2", "paper-3", "paper-4"]
                .map(String::from)
                .to_vec(),
            total_steps: 200_000,
            num_envs: 20,
            robots: 1,
            separate_policies: false,
            territories: false,
            pass_through: false,
            num_steps: 64,
            learning_rate: 5e-4,
            anneal_lr: true,
            gamma: 0.99,
            discount_seconds: None,
            initial_logit_bias: Vec::new(),
            gae_lambda: 0.95,
            max_grad_norm: Some(0.5),
            adam: AdamConfig::default(),
            network: NetworkConfig::default(),
            env: EnvConfig::default(),
            algorithm: AlgorithmConfig::default(),
            checkpoint_every: 25,
            level_replay: None,
            target_dirt_loss: None,
        }
    }
}

impl TrainConfig {
    /// Table 2 of the paper where it applies to PPO: lr 1e-3 (not annealed,
    /// as RLlib's default), 16 SGD epochs, minibatch 128, clip 0.2, gamma
    /// 0.99, 20 workers. `learning_starts` and `buffer_size` are off-policy
    /// settings PPO does not use.
    pub fn paper() -> Self {
        Self {
            learning_rate: 1e-3,
            anneal_lr: false,
            algorithm: AlgorithmConfig::Ppo(PpoConfig::paper()),
            ..Self::default()
        }
    }

    /// The default profile with an algorithm's own defaults, shared fields
    /// included (see [`Self::using_algorithm`]).
    pub fn with_algorithm(name: &str) -> Result<Self> {
        Self::default().using_algorithm(name)
    }

    /// A named profile trained by algorithm `algo`: the profile's maps, env,
    /// network and steps with the algorithm's update and its own defaults
    /// of the shared fields. `ppo` keeps the profile as it is; the `paper`
    /// profile is PPO's (Table 2) and takes no other.
    pub fn profile_with_algorithm(profile: &str, algo: &str) -> Result<Self> {
        match (profile, algo) {
            ("paper", "ppo") => Ok(Self::paper()),
            ("paper", other) => Err(AgentError::config(
                "algorithm",
                format!("the paper profile is PPO's (Table 2); {other} takes another profile"),
            )),
            (p, "ppo") => Self::profile(p),
            (p, other) => Self::profile(p)?.using_algorithm(other),
        }
    }

    /// This config with algorithm `name` and its own defaults of the shared
    /// fields: `a2c` takes SB3's lr 7e-4 (constant), 5 steps per rollout
    /// and n-step returns (gae_lambda 1); `vpg` Monte-Carlo returns
    /// (gae_lambda 1) and lr 1e-3 (constant); `ppo` and `ppo-kl` keep
    /// this config's.
    pub fn using_algorithm(self, name: &str) -> Result<Self> {
        let base = Self {
            algorithm: AlgorithmConfig::by_name(name)?,
            ..self
        };
        Ok(match name {
            "a2c" => Self {
                learning_rate: 7e-4,
                anneal_lr: false,
                num_steps: 5,
                gae_lambda: 1.0,
                ..base
            },
            "vpg" => Self {
                learning_rate: 1e-3,
                anneal_lr: false,
                gae_lambda: 1.0,
                ..base
            },
            _ => base,
        })
    }

    /// The audit mission, not the paper's episode: a policy trained to find
    /// dirt fast on maps it never saw (see the README's audit study).
    ///
    /// - **Maps**: [`MISSION_MAPS`], generated pools of every dirt model
    ///   and layout whose sizes (10-22) and densities (0.08-0.25) are all
    ///   other than the held-out suite's (12/16/20; 0.1/0.15/0.2).
    /// - **Episode**: a time budget, `max_seconds` of mission time (the
    ///   paper's motion model), no reward cap.
    /// - **Reward**: +1 per dirty cell found (`dirt`); no pay for a clean
    ///   unique sample (`unique` 0: the paper's eq. 5 pays for sampling
    ///   everything); repeats -1 and collisions -1, though masked.
    /// - **Time**: discounted per mission second (`discount_seconds` 4 s,
    ///   gamma per 1 m move), so a sample's 5 s cost what they cost.
    /// - **Actions** masked (`mask_actions`); compass moves; an 11 x 11
    ///   egocentric window and a 4 x 4 region summary of the whole map.
    /// - **Target waypoints** (`target_waypoints`): the policy chooses the
    ///   next cell to sample among the rules' proposals (nearest, by a
    ///   wall, in a corner, next to dirt found, a probe) and walks there by
    ///   a shortest path, instead of choosing each move (validation maps,
    ///   one robot: 38.4 % recall IQM at the budget against 35.7 % for the
    ///   same profile choosing moves, 2 seeds each; see the README).
    /// - **Target yields** (`target_yields`): what open floor, wall cells and
    ///   corners have yielded so far, beside the targets (validation maps:
    ///   40.4 % against 38.4 % without, the same 2 seeds; since session 11).
    /// - **Network** two tanh layers of 256 for 6 M steps (since session
    ///   20; until then three of 512 for 2 M, the paper's Fig. 3): they
    ///   train about 4x faster per step, and on the validation maps the
    ///   longer run found more (44.6 % against 41.1 %, five seeds each;
    ///   session 18, experiments/results/HISTORY.md).
    pub fn mission() -> Self {
        let mut env = EnvConfig {
            action_set: auditrl_env::ActionSet::Compass,
            observation: auditrl_env::ObservationLayout::Egocentric { k: 11 },
            mask_actions: true,
            summary_regions: 4,
            target_waypoints: true,
            target_yields: true,
            ..EnvConfig::default()
        };
        env.reward = auditrl_env::RewardConfig {
            dirt: 1.0,
            unique: 0.0,
            repeat: -1.0,
            collision: -1.0,
            clean_sample: 0.0,
            recall: None,
        };
        env.episode = auditrl_env::EpisodeConfig {
            max_steps: 2000,
            max_seconds: Some(MISSION_SECONDS),
            ..auditrl_env::EpisodeConfig::unlimited()
        };
        Self {
            maps: MISSION_MAPS.iter().map(|m| m.to_string()).collect(),
            total_steps: 6_000_000,
            discount_seconds: Some(4.0),
            network: NetworkConfig {
                hidden: vec![256, 256],
                ..NetworkConfig::default()
            },
            env,
            ..Self::default()
        }
    }

    /// A named profile: `default`, `paper` or `mission`.
    pub fn profile(name: &str) -> Result<Self> {
        match name {
            "default" => Ok(Self::default()),
            "paper" => Ok(Self::paper()),
            "mission" => Ok(Self::mission()),
            other => Err(AgentError::config(
                "profile",
                format!("unknown profile {other:?}; expected default, paper or mission"),
            )),
        }
    }

    pub fn validate(&self) -> Result<()> {
        if self.maps.is_empty() {
            return Err(AgentError::config("maps", "needs at least one map"));
        }
        if self.total_steps == 0 {
            return Err(AgentError::config("total_steps", "must be at least 1"));
        }
        for (field, n) in [("num_envs", self.num_envs), ("num_steps", self.num_steps)] {
            if n == 0 {
                return Err(AgentError::config(field, "must be at least 1"));
            }
        }
        if self.robots == 0 {
            return Err(AgentError::config("robots", "must be at least 1"));
        }
        if self.separate_policies && self.robots < 2 {
            return Err(AgentError::config(
                "separate_policies",
                "needs robots of 2 or more (one policy per robot of a fleet)",
            ));
        }
        if self.territories && (self.robots < 2 || !self.env.target_waypoints) {
            return Err(AgentError::config(
                "territories",
                "needs robots of 2 or more and env.target_waypoints",
            ));
        }
        if self.pass_through && self.robots < 2 {
            return Err(AgentError::config(
                "pass_through",
                "needs robots of 2 or more (a fleet)",
            ));
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return Err(AgentError::config("learning_rate", "must be positive"));
        }
        for (field, v) in [("gamma", self.gamma), ("gae_lambda", self.gae_lambda)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(AgentError::config(
                    field,
                    format!("must be in [0, 1], got {v}"),
                ));
            }
        }
        if let Some(t) = self.discount_seconds {
            if !(t.is_finite() && t > 0.0) {
                return Err(AgentError::config(
                    "discount_seconds",
                    format!("must be a positive number of seconds, got {t}"),
                ));
            }
        }
        if let Some(c) = self.max_grad_norm {
            if c.is_nan() || c <= 0.0 {
                return Err(AgentError::config("max_grad_norm", "must be positive"));
            }
        }
        if let Some(l) = &self.level_replay {
            l.validate()?;
        }
        self.validate_target_dirt()?;
        self.network.validate()?;
        // The env names its fields from its own table; here they sit under
        // `env`, as in the run's config file.
        self.env.validate().map_err(|e| match e {
            auditrl_env::EnvError::Config { field, message } => {
                AgentError::config(&format!("env.{field}"), message)
            }
            other => other.into(),
        })?;
        self.algorithm.validate()
    }

    fn validate_target_dirt(&self) -> Result<()> {
        if let Some(c) = self.target_dirt_loss {
            if !(c.is_finite() && c > 0.0) {
                return Err(AgentError::config(
                    "target_dirt_loss",
                    format!("must be a positive weight, got {c}"),
                ));
            }
            if !self.env.target_waypoints {
                return Err(AgentError::config(
                    "target_dirt_loss",
                    "needs env.target_waypoints (it predicts the targets' dirt)",
                ));
            }
        } else if self.network.target_dirt_head != 0 {
            return Err(AgentError::config(
                "network.target_dirt_head",
                "is set by target_dirt_loss, which is not set",
            ));
        }
        Ok(())
    }

    /// With `target_dirt_loss`, the head's outputs: one per target action
    /// of the env (a config that names another count is refused).
    fn resolve_target_dirt_head(&mut self, target_actions: usize) -> Result<()> {
        if self.target_dirt_loss.is_none() {
            return Ok(());
        }
        match self.network.target_dirt_head {
            0 => self.network.target_dirt_head = target_actions,
            k if k == target_actions => {}
            k => {
                return Err(AgentError::config(
                    "network.target_dirt_head",
                    format!("is {k}, the env has {target_actions} target actions"),
                ))
            }
        }
        Ok(())
    }

    /// Policies trained: one, or one per robot.
    pub fn policies(&self) -> usize {
        if self.separate_policies {
            self.robots
        } else {
            1
        }
    }

    /// Robots acting per step: `num_envs * robots`.
    pub fn slots(&self) -> usize {
        self.num_envs * self.robots
    }

    /// Transitions per rollout.
    pub fn batch_size(&self) -> usize {
        self.slots() * self.num_steps
    }

    /// Updates needed for `total_steps` (the last may overshoot).
    pub fn num_updates(&self) -> u64 {
        self.total_steps.div_ceil(self.batch_size() as u64).max(1)
    }
}

/// Where a run stands; saved in checkpoints.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Updates done.
    pub update: u64,
    /// Env steps done.
    pub env_steps: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Wall-clock seconds spent before this process (resumed runs).
    pub wall_seconds: f64,
    /// The rewards of the last [`REWARD_WINDOW`] episodes finished (oldest
    /// first), which the reported episode reward is the mean of.
    #[serde(default)]
    pub recent_rewards: Vec<f32>,
}

/// Episodes the reported episode reward is averaged over (SB3's
/// `stats_window_size`): an update in which no episode ended (every update
/// of a run whose episodes outlast a rollout) reports the last finished
/// ones, so the learning curve stays continuous instead of reading NaN.
pub const REWARD_WINDOW: usize = 100;

/// One row of `metrics.csv`.
#[derive(Debug, Clone)]
pub struct UpdateRecord {
    pub update: u64,
    pub env_steps: u64,
    pub wall_seconds: f64,
    /// Env steps per second of this update (rollout and learning).
    pub steps_per_second: f64,
    pub learning_rate: f64,
    /// Episodes that ended in this rollout.
    pub episodes: usize,
    /// Mean, min and max reward of the last [`REWARD_WINDOW`] episodes
    /// finished, in this rollout or before; NaN until the first one ends.
    pub reward_mean: f64,
    pub reward_min: f64,
    pub reward_max: f64,
    pub stats: UpdateStats,
}

pub struct Trainer {
    pub config: TrainConfig,
    pub state: TrainState,
    venv: VecEnv,
    /// One learner (shared policy), or one per robot (`separate_policies`).
    learners: Vec<Learner>,
    algos: Vec<Box<dyn OnPolicyAlgorithm>>,
    /// Each learner's rollout buffer, over its slots.
    buffers: Vec<RolloutBuffer>,
    /// The slots (env indices) each learner acts for, in order.
    groups: Vec<Vec<usize>>,
    started: Instant,
    // Rollout scratch.
    actions: Vec<usize>,
    rewards: Vec<f32>,
    dones: Vec<bool>,
    final_rows: Vec<f32>,
    /// The envs whose episode was truncated by the last step.
    truncated: Vec<usize>,
    /// A group's observations, gathered (separate policies only).
    group_obs: Vec<f32>,
    /// The map each slot acted on at each step of the rollout (`t * slots
    /// + e`), for level replay's scores.
    step_maps: Vec<usize>,
}

/// The learners' update statistics averaged, name by name (one learner:
/// its own).
fn mean_stats(mut all: Vec<UpdateStats>) -> UpdateStats {
    if all.len() == 1 {
        return all.pop().unwrap_or_default();
    }
    let k = all.len() as f64;
    let mut out = all.first().cloned().unwrap_or_default();
    for (i, (_, v)) in out.iter_mut().enumerate() {
        *v = all
            .iter()
            .filter_map(|s| s.get(i))
            .map(|x| x.1)
            .sum::<f64>()
            / k;
    }
    out
}

/// Loads the maps of a config.
pub fn load_maps(specs: &[String]) -> Result<Vec<Arc<GridMap>>> {
    let env_err = |e: auditrl_env::MapError| AgentError::Env(e.into());
    let mut maps = Vec::new();
    for spec in specs {
        for one in expand_spec(spec).map_err(env_err)? {
            maps.push(Arc::new(load_map(&one).map_err(env_err)?));
        }
    }
    Ok(maps)
}

/// The envs of a run: `num_envs` fleets of `robots` on its maps, passing
/// through each other with `pass_through`, each robot kept to its
/// territory with `territories`.
pub(crate) fn training_envs(config: &TrainConfig) -> Result<VecEnv> {
    let maps = load_maps(&config.maps)?;
    let mut venv = VecEnv::new_fleet(&maps, config.num_envs, config.robots, config.env)?;
    venv.set_pass_through(config.pass_through);
    if config.territories {
        let splits: Vec<_> = maps.iter().map(|m| territories(m, config.robots)).collect();
        venv.set_territories(&splits)?;
    }
    if let Some(levels) = config.level_replay {
        venv.set_level_replay(levels, config.seed)?;
    }
    Ok(venv)
}

impl Trainer {
    /// A fresh run.
    pub fn new(mut config: TrainConfig) -> Result<Self> {
        config.validate()?;
        let mut venv = training_envs(&config)?;
        config.resolve_target_dirt_head(venv.target_actions())?;
        venv.reset(config.seed);
        let mut init_rng = ChaCha8Rng::seed_from_u64(config.seed);
        let bias = &config.initial_logit_bias;
        if !(bias.is_empty()
            || bias.len() == venv.num_actions() && bias.iter().all(|b| b.is_finite()))
        {
            return Err(AgentError::config(
                "initial_logit_bias",
                format!(
                    "needs one finite bias per action ({}), got {bias:?}",
                    venv.num_actions()
                ),
            ));
        }
        let mut learners = Vec::new();
        for _ in 0..config.policies() {
            let net = ActorCritic::new(
                &config.network,
                venv.obs_dim(),
                venv.num_actions(),
                &mut init_rng,
            )?;
            if !bias.is_empty() {
                net.set_logit_bias(bias)?;
            }
            learners.push(Learner::new(net, config.adam, config.max_grad_norm));
        }
        Ok(Self::assemble(
            config,
            venv,
            learners,
            TrainState::default(),
        ))
    }

    /// Puts a run together from its parts (a fresh run or a checkpoint).
    pub(crate) fn assemble(
        config: TrainConfig,
        venv: VecEnv,
        mut learners: Vec<Learner>,
        state: TrainState,
    ) -> Self {
        let truth_width = config.network.target_dirt_head;
        for l in &mut learners {
            l.target_dirt_loss = config.target_dirt_loss.unwrap_or(0.0);
        }
        let n = config.slots();
        let k = learners.len();
        // Slot e is robot e % robots of fleet e / robots.
        let groups: Vec<Vec<usize>> = (0..k)
            .map(|g| {
                (0..n)
                    .filter(|e| k == 1 || e % config.robots == g)
                    .collect()
            })
            .collect();
        Self {
            buffers: groups
                .iter()
                .map(|g| {
                    RolloutBuffer::new(
                        config.num_steps,
                        g.len(),
                        venv.obs_dim(),
                        venv.num_actions(),
                    )
                    .with_target_truth(truth_width)
                })
                .collect(),
            algos: (0..k).map(|_| config.algorithm.build()).collect(),
            groups,
            group_obs: Vec::new(),
            actions: vec![0; n],
            rewards: vec![0.0; n],
            dones: vec![false; n],
            final_rows: Vec::new(),
            truncated: Vec::with_capacity(n),
            step_maps: Vec::new(),
            started: Instant::now(),
            config,
            state,
            venv,
            learners,
        }
    }

    /// The algorithm's own state of learner `g` (for checkpoints).
    pub fn algorithm_state(&self, g: usize) -> serde_json::Value {
        self.algos[g].state()
    }

    pub(crate) fn load_algorithm_state(&mut self, g: usize, s: &serde_json::Value) -> Result<()> {
        self.algos[g].load_state(s)
    }

    /// The (first) learner: the shared policy's.
    pub fn learner(&self) -> &Learner {
        &self.learners[0]
    }

    /// Every learner: one, or one per robot.
    pub fn learners(&self) -> &[Learner] {
        &self.learners
    }
    /// Learner `g`'s rollout buffer as the last update left it.
    pub fn rollout(&self, g: usize) -> &RolloutBuffer {
        &self.buffers[g]
    }

    pub fn venv(&self) -> &VecEnv {
        &self.venv
    }

    pub fn is_done(&self) -> bool {
        self.state.update >= self.config.num_updates()
    }

    /// Seconds of training so far, this process and before.
    pub fn wall_seconds(&self) -> f64 {
        self.state.wall_seconds + self.started.elapsed().as_secs_f64()
    }

    /// Sets the run's length to `total_steps` (a resume's `--steps`). The
    /// same length changes nothing, so the run ends as an unbroken one
    /// would. Another length changes an annealed learning rate's schedule
    /// from this update on: it is the schedule of a run planned to the new
    /// length from the start (Stable-Baselines3's `reset_num_timesteps =
    /// False`), so extending a run raises the rate where it resumes (a
    /// finished run, annealed to 0, learns again) and shortening lowers
    /// it. Below the steps already done is refused.
    pub fn set_total_steps(&mut self, total_steps: u64) -> Result<()> {
        if total_steps < self.state.env_steps {
            return Err(AgentError::config(
                "total_steps",
                format!(
                    "{total_steps} is below the {} env steps this run has done",
                    self.state.env_steps
                ),
            ));
        }
        self.config.total_steps = total_steps;
        Ok(())
    }

    /// This update's learning rate (linear annealing to 0 if enabled).
    pub fn learning_rate(&self) -> f64 {
        let lr = self.config.learning_rate;
        if self.config.anneal_lr {
            lr * (1.0 - self.state.update as f64 / self.config.num_updates() as f64)
        } else {
            lr
        }
    }

    /// One rollout and one update (of every learner): Stable-Baselines3's
    /// `collect_rollouts`, then each algorithm's own `train`.
    pub fn run_update(&mut self) -> Result<UpdateRecord> {
        let t0 = Instant::now();
        let lr = self.learning_rate();
        let mut rng = ChaCha8Rng::seed_from_u64(env_seed(
            self.config.seed ^ 0x05EE_D0FA_0D17,
            self.state.update as usize,
        ));
        let finished = self.collect_rollouts(&mut rng)?;
        let stats = self.train_learners(lr, &mut rng)?;
        Ok(self.record(finished, stats, lr, t0))
    }

    fn gae(&self) -> GaeConfig {
        GaeConfig {
            gamma: self.config.gamma,
            lambda: self.config.gae_lambda,
            discount_seconds: self.config.discount_seconds,
        }
    }

    /// `num_steps` steps of every env into the learners' buffers; returns
    /// the rewards of the episodes that ended.
    fn collect_rollouts(&mut self, rng: &mut ChaCha8Rng) -> Result<Vec<f32>> {
        let na = self.venv.num_actions();
        let mut step = StepRows::new(&self.groups, na);
        let mut finished = Vec::new();
        for b in &mut self.buffers {
            b.clear();
        }
        // The buffer's masks stay all true (its initial value) unless the
        // env masks actions.
        let masking = self.config.env.mask_actions;
        let mut masks = vec![true; if masking { self.config.slots() * na } else { 0 }];
        let k = self.config.network.target_dirt_head;
        let mut truth = vec![0.0; self.config.slots() * k];
        self.step_maps.clear();
        for t in 0..self.config.num_steps {
            if masking {
                self.venv.action_masks(&mut masks);
            }
            if k > 0 {
                self.store_target_truth(t, &mut truth);
            }
            if self.venv.level_replay().is_some() {
                self.step_maps.extend_from_slice(self.venv.map_indices());
            }
            self.act(t, &masks, &mut step, rng)?;
            self.venv.step(&self.actions)?;
            self.rewards.copy_from_slice(self.venv.rewards());
            self.bootstrap_truncated()?;
            self.store(t, &mut step, &mut finished);
        }
        Ok(finished)
    }

    /// The targets' truth now (before acting on them) into each learner's
    /// buffer row `t`, for the target-dirt loss.
    fn store_target_truth(&mut self, t: usize, truth: &mut [f32]) {
        let k = self.config.network.target_dirt_head;
        self.venv.target_truths(truth);
        for (g, slots) in self.groups.iter().enumerate() {
            let rows = rows_of(truth, slots, k, &mut self.group_obs);
            self.buffers[g]
                .target_truth_row_mut(t)
                .copy_from_slice(rows);
        }
    }

    /// Every learner acts for its slots: pi(a|s) (masked where the env
    /// masks), a sampled action, its log-probability and the value, into
    /// the buffer's rows of step `t` and `step`.
    fn act(
        &mut self,
        t: usize,
        masks: &[bool],
        step: &mut StepRows,
        rng: &mut ChaCha8Rng,
    ) -> Result<()> {
        let d = self.venv.obs_dim();
        let na = self.venv.num_actions();
        let width = na + 1;
        let (logp, logits) = (&mut step.logp_row, &mut step.logits_row);
        for (g, slots) in self.groups.iter().enumerate() {
            let obs = rows_of(self.venv.observations(), slots, d, &mut self.group_obs);
            self.buffers[g].obs_row_mut(t).copy_from_slice(obs);
            let out = self.learners[g].outputs(obs, slots.len())?;
            for (i, &e) in slots.iter().enumerate() {
                let row = &out[i * width..(i + 1) * width];
                if masks.is_empty() {
                    log_softmax(&row[1..], logp);
                } else {
                    let mask = &masks[e * na..(e + 1) * na];
                    self.buffers[g].mask_row_mut(t)[i * na..(i + 1) * na].copy_from_slice(mask);
                    logits.copy_from_slice(&row[1..]);
                    mask_logits(logits, mask);
                    log_softmax(logits, logp);
                }
                self.buffers[g].policy_row_mut(t)[i * na..(i + 1) * na].copy_from_slice(logp);
                let a = sample(logp, rng);
                self.actions[e] = a;
                step.actions[g][i] = a as u32;
                step.logp[g][i] = logp[a];
                step.values[g][i] = row[0];
            }
        }
        Ok(())
    }

    /// Truncated episodes bootstrap from the value of the observation they
    /// ended on (by the slot's own learner), added to the step's reward.
    fn bootstrap_truncated(&mut self) -> Result<()> {
        let d = self.venv.obs_dim();
        let width = self.venv.num_actions() + 1;
        let gae = self.gae();
        self.truncated.clear();
        let n = self.config.slots();
        self.truncated
            .extend((0..n).filter(|&e| self.venv.truncated()[e]));
        for (learner, slots) in self.learners.iter().zip(&self.groups) {
            let ended: Vec<usize> = (self.truncated.iter().copied())
                .filter(|e| slots.contains(e))
                .collect();
            if ended.is_empty() {
                continue;
            }
            let finals = self.venv.final_observations();
            let rows = rows_of(finals, &ended, d, &mut self.final_rows);
            let v = learner.outputs(rows, ended.len())?;
            for (k, &e) in ended.iter().enumerate() {
                let gamma = gae.discount(seconds_of(&self.venv.infos()[e]));
                self.rewards[e] += gamma * v[k * width];
            }
        }
        Ok(())
    }

    /// The step's rewards, ends and seconds, with what `act` chose, into
    /// each learner's buffer; an ended episode's reward into `finished`.
    fn store(&mut self, t: usize, step: &mut StepRows, finished: &mut Vec<f32>) {
        for e in 0..self.config.slots() {
            self.dones[e] = self.venv.terminated()[e] || self.venv.truncated()[e];
            if self.dones[e] {
                if let Some(info) = self.venv.infos()[e] {
                    finished.push(info.episode_reward);
                }
            }
        }
        for (g, slots) in self.groups.iter().enumerate() {
            for (i, &e) in slots.iter().enumerate() {
                step.rewards[g][i] = self.rewards[e];
                step.dones[g][i] = self.dones[e];
                self.buffers[g].seconds_row_mut(t)[i] = seconds_of(&self.venv.infos()[e]);
            }
            let b = &mut self.buffers[g];
            b.push(
                &step.actions[g],
                &step.logp[g],
                &step.values[g],
                &step.rewards[g],
                &step.dones[g],
            );
        }
    }

    /// GAE from the values of the last observations, then each learner's
    /// update by its algorithm.
    fn train_learners(&mut self, lr: f64, rng: &mut ChaCha8Rng) -> Result<UpdateStats> {
        let d = self.venv.obs_dim();
        let width = self.venv.num_actions() + 1;
        let gae = self.gae();
        let mut stats = Vec::new();
        for (g, slots) in self.groups.iter().enumerate() {
            let obs = rows_of(self.venv.observations(), slots, d, &mut self.group_obs);
            let out = self.learners[g].outputs(obs, slots.len())?;
            let last: Vec<f32> = (0..slots.len()).map(|i| out[i * width]).collect();
            self.buffers[g].compute_gae(&last, gae);
            let (learner, buffer) = (&mut self.learners[g], &self.buffers[g]);
            stats.push(self.algos[g].update(learner, buffer, lr, rng)?);
        }
        for g in 0..self.groups.len() {
            self.score_levels(g);
        }
        Ok(mean_stats(stats))
    }

    /// Level replay's scores from learner `g`'s rollout: each step's
    /// absolute advantage, on the map its slot acted on (before the
    /// update, as the advantages the update learns from).
    fn score_levels(&mut self, g: usize) {
        let Some(levels) = self.venv.level_replay_mut() else {
            return;
        };
        let (buffer, slots, n) = (&self.buffers[g], &self.groups[g], self.config.slots());
        for t in 0..buffer.steps_stored() {
            for (i, &e) in slots.iter().enumerate() {
                let k = t * slots.len() + i;
                let map = self.step_maps[t * n + e];
                levels.observe(e, map, buffer.advantages[k].abs(), buffer.dones[k]);
            }
        }
    }

    /// The update's row of `metrics.csv`, and the run's counts advanced.
    fn record(
        &mut self,
        finished: Vec<f32>,
        stats: UpdateStats,
        lr: f64,
        t0: Instant,
    ) -> UpdateRecord {
        let steps = self.buffers.iter().map(|b| b.len() as u64).sum::<u64>();
        self.state.update += 1;
        self.state.env_steps += steps;
        self.state.episodes += finished.len() as u64;
        let recent = &mut self.state.recent_rewards;
        recent.extend_from_slice(&finished);
        let excess = recent.len().saturating_sub(REWARD_WINDOW);
        recent.drain(..excess);
        let (mean, min, max) = if recent.is_empty() {
            (f64::NAN, f64::NAN, f64::NAN)
        } else {
            let sum: f64 = recent.iter().map(|&r| r as f64).sum();
            (
                sum / recent.len() as f64,
                recent.iter().copied().fold(f32::INFINITY, f32::min) as f64,
                recent.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64,
            )
        };
        UpdateRecord {
            update: self.state.update,
            env_steps: self.state.env_steps,
            wall_seconds: self.wall_seconds(),
            steps_per_second: steps as f64 / t0.elapsed().as_secs_f64(),
            learning_rate: lr,
            episodes: finished.len(),
            reward_mean: mean,
            reward_min: min,
            reward_max: max,
            stats,
        }
    }
}

/// One rollout step of every learner's slots, in group order: what `act`
/// chose and what the step gave, to push into the buffers.
struct StepRows {
    actions: Vec<Vec<u32>>,
    logp: Vec<Vec<f32>>,
    values: Vec<Vec<f32>>,
    rewards: Vec<Vec<f32>>,
    dones: Vec<Vec<bool>>,
    /// One slot's log-probabilities, and its logits masked.
    logp_row: Vec<f32>,
    logits_row: Vec<f32>,
}

impl StepRows {
    fn new(groups: &[Vec<usize>], actions: usize) -> Self {
        let zeros = || {
            groups
                .iter()
                .map(|g| vec![0.0; g.len()])
                .collect::<Vec<_>>()
        };
        Self {
            actions: groups.iter().map(|g| vec![0; g.len()]).collect(),
            logp: zeros(),
            values: zeros(),
            rewards: zeros(),
            dones: groups.iter().map(|g| vec![false; g.len()]).collect(),
            logp_row: vec![0.0; actions],
            logits_row: vec![0.0; actions],
        }
    }
}

/// The rows `slots` (ascending) of `rows`, `d` floats each: `rows`
/// itself when they are all of it, else gathered into `scratch`.
fn rows_of<'a>(rows: &'a [f32], slots: &[usize], d: usize, scratch: &'a mut Vec<f32>) -> &'a [f32] {
    if slots.len() * d == rows.len() {
        return rows;
    }
    scratch.clear();
    for &e in slots {
        scratch.extend_from_slice(&rows[e * d..(e + 1) * d]);
    }
    scratch
}

/// A step's mission seconds (0 where the env reported no info).
fn seconds_of(info: &Option<auditrl_env::StepInfo>) -> f32 {
    info.map_or(0.0, |i| i.seconds)
}
