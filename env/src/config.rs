//! The env's whole configuration, as it appears in a run's config file.

use serde::{Deserialize, Serialize};

use crate::action::ActionSet;
use crate::error::EnvError;
use crate::observation::ObservationLayout;
use crate::reward::{EpisodeConfig, RewardConfig};
use crate::sensor::SensorConfig;
use crate::targets::{BASE_RULES, CLUSTER_FEATURES, TARGET_FEATURES, YIELD_FEATURES};

/// Everything about the MDP except the map. Unknown fields are refused, so a
/// misspelt key in a config file is an error rather than a silent default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// `paper` (Table 1, 8 actions) or `compass` (10 actions).
    pub action_set: ActionSet,
    /// `global` (the paper's) or `egocentric:K`.
    pub observation: ObservationLayout,
    /// Not in the paper: one more observation channel marking the cells
    /// other robots of the fleet stand on (the whole map, or the window),
    /// between the sampled channel and the position. Default false.
    pub robots_channel: bool,
    /// Not in the paper: policies never take an action the robot knows to
    /// be wasted. A move into a known obstacle or off the map and a sample
    /// of a cell known to be sampled (by this robot or, shared, another)
    /// get zero probability in rollouts, the loss, evaluation, missions and
    /// deployment (see `EnvCore::action_mask`). Default false (the paper,
    /// whose policy learns to avoid them from R_collision and R_unique).
    pub mask_actions: bool,
    /// Not in the paper: the region summary of the whole map in the
    /// observation, R x R regions (see `observation`), 0 for none, at most
    /// 16. Default 0.
    pub summary_regions: usize,
    /// Not in the paper: target waypoints (see `targets`). Rules propose
    /// the next cell to sample (nearest, by a wall, in a corner, next to
    /// dirt found, a probe) and the policy may choose one: actions
    /// `2 * moves + k` go towards rule k's target by a shortest path and
    /// sample it on arrival; the observation carries each target's
    /// features. Default false.
    pub target_waypoints: bool,
    /// Not in the paper, with `target_waypoints` only: the observation also
    /// shows what each kind of cell has yielded so far (open floor, by a
    /// wall, in a corner: share sampled, share of those found dirty), so a
    /// policy can tell a map whose dirt lies by the walls from one whose
    /// dirt lies in blobs; and of equally near `next-to-dirt` targets the
    /// one with the most dirt found around it is taken. Default false
    /// (measured on validation maps only so far: see the README).
    pub target_yields: bool,
    /// Not in the paper, with `target_yields` only: the observation also
    /// shows whether a dirty find has told of dirt next to it so far
    /// ([`CLUSTER_FEATURES`] floats, see `targets::write_clustering`): the
    /// share found dirty of the sampled cells with a dirty find among
    /// their 8 neighbours, and of those whose sampled neighbours were all
    /// clean. Where dirt lies in blobs the first is far above the second;
    /// where it is strewn uniformly they are alike, and following dirt
    /// gains nothing over the sweep. Default false.
    pub target_clustering: bool,
    /// Not in the paper, with `target_waypoints` only: a sixth rule,
    /// `likely`, proposes the cell with the most expected dirt per second
    /// of the way there, by counts of what the samples so far found (see
    /// `estimate`; the `bayes` heuristic's choice). One more action and
    /// [`TARGET_FEATURES`] more floats. Default false.
    pub target_likely: bool,
    /// Not in the paper, with `target_waypoints` only: one more rule,
    /// `fresh`, proposes the nearest cell of a region where nothing is
    /// sampled yet (the map cut into 4 x 4), so a policy can leave a part
    /// of the map that yielded nothing for one it has not tried. One more
    /// action (after `likely`'s) and [`TARGET_FEATURES`] more floats.
    /// Default false.
    pub target_fresh: bool,
    /// Not in the paper, with `target_waypoints` only: one more float per
    /// rule, its target's estimated chance of dirt by the counts of what
    /// the samples so far found (see `estimate`; what the `bayes`
    /// heuristic weighs), so a policy need not learn the counting itself.
    /// Default false.
    pub target_chance: bool,
    /// Not in the paper, with `target_chance` only: one more float per
    /// rule, its target's expected dirt per second of the way there and
    /// its sample (chance over time, as `bayes` weighs a cell) over the
    /// best of the rules' targets, in [0, 1]. Default false.
    pub target_rate: bool,
    pub reward: RewardConfig,
    pub episode: EpisodeConfig,
    pub sensor: SensorConfig,
    /// Seconds the sensor takes per sample (press, wind, capture), for the
    /// trial's time taken. Default 5 s: trial 1 of the paper took 86 s for
    /// 10.455 m at 0.25 m/s (41.8 s of driving) and 9 samples, about 4.9 s
    /// each.
    pub seconds_per_sample: f32,
    /// The robot's top speed in m/s, for the trial's time taken (0.25, the
    /// paper's BELUGA).
    pub max_speed: f32,
}

impl EnvConfig {
    pub fn validate(&self) -> Result<(), EnvError> {
        self.reward.validate()?;
        self.episode.validate()?;
        self.sensor.validate()?;
        if !(self.seconds_per_sample.is_finite() && self.seconds_per_sample >= 0.0) {
            return Err(EnvError::config(
                "seconds_per_sample",
                "must be a finite number >= 0",
            ));
        }
        if self.target_yields && !self.target_waypoints {
            return Err(EnvError::config(
                "target_yields",
                "needs target_waypoints = true (the yields are shown beside the targets)",
            ));
        }
        if self.target_clustering && !self.target_yields {
            return Err(EnvError::config(
                "target_clustering",
                "needs target_yields = true (it is shown after the yields)",
            ));
        }
        if self.target_likely && !self.target_waypoints {
            return Err(EnvError::config(
                "target_likely",
                "needs target_waypoints = true (it is one more target rule)",
            ));
        }
        if self.target_fresh && !self.target_waypoints {
            return Err(EnvError::config(
                "target_fresh",
                "needs target_waypoints = true (it is one more target rule)",
            ));
        }
        if self.target_chance && !self.target_waypoints {
            return Err(EnvError::config(
                "target_chance",
                "needs target_waypoints = true (it is one more float per target)",
            ));
        }
        if self.target_rate && !self.target_chance {
            return Err(EnvError::config(
                "target_rate",
                "needs target_chance = true (the rate is the chance over the time to it)",
            ));
        }
        if self.summary_regions > 16 {
            return Err(EnvError::config(
                "summary_regions",
                format!("at most 16 regions a side, got {}", self.summary_regions),
            ));
        }
        if !(self.max_speed.is_finite() && self.max_speed > 0.0) {
            return Err(EnvError::config("max_speed", "must be a positive number"));
        }
        Ok(())
    }
}

/// Seconds a stay or a blocked move takes (a control period).
pub const SECONDS_PER_STAY: f32 = 1.0;

impl EnvConfig {
    /// How long a step takes by the paper's motion model: the move's
    /// length (`cells` of `cell_size` metres) over the top speed, plus the
    /// time per sample if it sampled; a stay or blocked move without a
    /// sample takes [`SECONDS_PER_STAY`].
    pub fn step_seconds(&self, cells: f32, cell_size: f32, sampled: bool) -> f32 {
        let mut t = cells * cell_size / self.max_speed;
        if sampled {
            t += self.seconds_per_sample;
        }
        if t == 0.0 {
            t = SECONDS_PER_STAY;
        }
        t
    }

    /// Number of actions: the action set's, then one per target rule.
    pub fn num_actions(&self) -> usize {
        self.action_set.num_actions()
            + if self.target_waypoints {
                self.target_rules()
            } else {
                0
            }
    }

    /// Target rules in use: [`BASE_RULES`], `likely` with `target_likely`
    /// and `fresh` with `target_fresh`.
    pub fn target_rules(&self) -> usize {
        BASE_RULES + self.target_likely as usize + self.target_fresh as usize
    }

    /// Floats per target after its [`TARGET_FEATURES`]: its chance with
    /// `target_chance`, its rate with `target_rate`.
    pub fn estimate_features(&self) -> usize {
        self.target_chance as usize + self.target_rate as usize
    }

    /// Floats of the target waypoints' features (0 without them).
    pub fn targets_len(&self) -> usize {
        if self.target_waypoints {
            self.target_rules() * (TARGET_FEATURES + self.estimate_features())
                + if self.target_yields {
                    YIELD_FEATURES
                } else {
                    0
                }
                + if self.target_clustering {
                    CLUSTER_FEATURES
                } else {
                    0
                }
        } else {
            0
        }
    }

    /// Floats in one observation on a `rows x cols` map.
    pub fn obs_dim(&self, rows: usize, cols: usize) -> usize {
        let base = self.observation.dim(rows, cols)
            + 2 * self.summary_regions * self.summary_regions
            + self.targets_len();
        if self.robots_channel {
            base + self.observation.view_cells(rows, cols)
        } else {
            base
        }
    }
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            action_set: ActionSet::default(),
            observation: ObservationLayout::default(),
            robots_channel: false,
            mask_actions: false,
            summary_regions: 0,
            target_waypoints: false,
            target_yields: false,
            target_clustering: false,
            target_likely: false,
            target_fresh: false,
            target_chance: false,
            target_rate: false,
            reward: RewardConfig::default(),
            episode: EpisodeConfig::default(),
            sensor: SensorConfig::default(),
            seconds_per_sample: 5.0,
            max_speed: 0.25,
        }
    }
}
