//! The reward function (eq. 3-6) and the episode limits.

use serde::{Deserialize, Serialize};

use crate::error::EnvError;

/// Weights of the reward terms. The total reward of a step is eq. (3):
/// `R = R_dirt + R_unique + R_collision (+ R_clean)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// R_dirt (eq. 4): paid when a sample's audit score is dirty. Default +1.
    pub dirt: f32,
    /// R_unique (eq. 5), first sample of a cell. Default +1.
    pub unique: f32,
    /// R_unique (eq. 5), a cell sampled before. Default -1.
    pub repeat: f32,
    /// R_collision (eq. 6): a move into an obstacle, off the map or (in a
    /// fleet) into another robot's cell; the robot stays. Default -10.
    pub collision: f32,
    /// Not in the paper: added when a sample is clean. Default 0 (the
    /// paper's reward, which pays R_unique for any unique sample, clean or
    /// not). A negative value makes Type-I errors cost.
    pub clean_sample: f32,
    /// Not in the paper: with `Some(k)`, a dirty sample pays `k` over the
    /// number of truly dirty cells of the map instead of `dirt` (k times
    /// the recall it adds), so a map with 10 dirty cells weighs in the
    /// return as much as one with 80, as every map does in the study's
    /// recall at the budget. Default none (`dirt` per dirty sample).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recall: Option<f32>,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            dirt: 1.0,
            unique: 1.0,
            repeat: -1.0,
            collision: -10.0,
            clean_sample: 0.0,
            recall: None,
        }
    }
}

/// When an episode ends (section 5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeConfig {
    /// Terminated once the cumulative reward reaches this. Default 10.
    pub max_reward: f32,
    /// Truncated after this many steps. Default 35.
    pub max_steps: u32,
    /// Not in the paper: truncated once the episode's mission seconds
    /// (`StepInfo::seconds`, the paper's motion model) reach this, so that
    /// a training episode is a time-budget mission. Default none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_seconds: Option<f32>,
    /// Not in the paper: terminated once every free cell of the map is
    /// sampled (in a fleet, by any of its robots), as nothing is left to
    /// find and the rest would be steps without reward. Default false.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub end_when_all_sampled: bool,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        Self {
            max_reward: 10.0,
            max_steps: 35,
            max_seconds: None,
            end_when_all_sampled: false,
        }
    }
}

impl RewardConfig {
    pub fn validate(&self) -> Result<(), EnvError> {
        for (field, v) in [
            ("reward.dirt", self.dirt),
            ("reward.unique", self.unique),
            ("reward.repeat", self.repeat),
            ("reward.collision", self.collision),
            ("reward.clean_sample", self.clean_sample),
        ] {
            if !v.is_finite() {
                return Err(EnvError::config(field, format!("must be finite, got {v}")));
            }
        }
        if let Some(k) = self.recall {
            if !(k.is_finite() && k > 0.0) {
                return Err(EnvError::config(
                    "reward.recall",
                    format!(
                        "must be a positive number (the pay for finding all the dirt), got {k}"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The weights on a map with `dirty_cells` truly dirty cells: with
    /// `recall`, `dirt` becomes its share of them.
    pub fn on_map(&self, dirty_cells: usize) -> Self {
        match self.recall {
            Some(k) => Self {
                dirt: k / dirty_cells.max(1) as f32,
                ..*self
            },
            None => *self,
        }
    }

    /// The reward terms of one step.
    #[inline]
    pub fn terms(&self, collided: bool, sample: Option<SampleOutcome>) -> RewardTerms {
        let mut t = RewardTerms {
            collision: if collided { self.collision } else { 0.0 },
            ..RewardTerms::default()
        };
        if let Some(s) = sample {
            t.dirt = if s.dirty { self.dirt } else { 0.0 };
            t.unique = if s.unique { self.unique } else { self.repeat };
            t.clean_sample = if s.dirty { 0.0 } else { self.clean_sample };
        }
        t
    }
}

impl EpisodeConfig {
    /// No limit at all: a mission or a deployment decides when to stop.
    pub fn unlimited() -> Self {
        Self {
            max_reward: f32::MAX,
            max_steps: u32::MAX,
            max_seconds: None,
            end_when_all_sampled: false,
        }
    }

    /// Whether an episode at `steps` steps and `seconds` mission seconds
    /// is over by its limits (not the reward cap).
    pub fn out_of_time(&self, steps: u32, seconds: f32) -> bool {
        steps >= self.max_steps || self.max_seconds.is_some_and(|t| seconds >= t)
    }

    pub fn validate(&self) -> Result<(), EnvError> {
        if self.max_steps == 0 {
            return Err(EnvError::config("episode.max_steps", "must be at least 1"));
        }
        if self.max_reward.is_nan() {
            return Err(EnvError::config("episode.max_reward", "must be a number"));
        }
        if let Some(t) = self.max_seconds {
            if !(t.is_finite() && t > 0.0) {
                return Err(EnvError::config(
                    "episode.max_seconds",
                    format!("must be a positive number of seconds, got {t}"),
                ));
            }
        }
        Ok(())
    }
}

/// What a sample found, as the reward sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleOutcome {
    /// The audit score was above the dirty threshold.
    pub dirty: bool,
    /// No one had sampled the cell before.
    pub unique: bool,
}

/// The value of each reward term in one step; 0 where a term did not fire.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RewardTerms {
    pub dirt: f32,
    pub unique: f32,
    pub collision: f32,
    pub clean_sample: f32,
}

impl RewardTerms {
    #[inline]
    pub fn total(&self) -> f32 {
        self.dirt + self.unique + self.collision + self.clean_sample
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(dirty: bool, unique: bool) -> Option<SampleOutcome> {
        Some(SampleOutcome { dirty, unique })
    }

    #[test]
    fn every_reward_case() {
        let r = RewardConfig::default();
        // No sample, no collision: nothing.
        assert_eq!(r.terms(false, None).total(), 0.0);
        // Collision alone: -10.
        let t = r.terms(true, None);
        assert_eq!((t.collision, t.total()), (-10.0, -10.0));
        // Dirty unique: +1 +1.
        let t = r.terms(false, s(true, true));
        assert_eq!((t.dirt, t.unique, t.total()), (1.0, 1.0, 2.0));
        // Clean unique: 0 +1 (the paper pays any unique sample).
        let t = r.terms(false, s(false, true));
        assert_eq!((t.dirt, t.unique, t.total()), (0.0, 1.0, 1.0));
        // Dirty repeat: +1 -1.
        assert_eq!(r.terms(false, s(true, false)).total(), 0.0);
        // Clean repeat: -1.
        assert_eq!(r.terms(false, s(false, false)).total(), -1.0);
        // Collision then a dirty unique sample where the robot stayed.
        assert_eq!(r.terms(true, s(true, true)).total(), -8.0);
    }

    #[test]
    fn clean_sample_option_makes_type_one_errors_cost() {
        let r = RewardConfig {
            clean_sample: -2.0,
            ..RewardConfig::default()
        };
        assert_eq!(r.terms(false, s(false, true)).total(), -1.0);
        assert_eq!(r.terms(false, s(true, true)).total(), 2.0);
    }

    #[test]
    fn recall_pays_each_find_its_share_of_the_map() {
        let r = RewardConfig {
            unique: 0.0,
            recall: Some(20.0),
            ..RewardConfig::default()
        };
        assert_eq!(r.on_map(40).terms(false, s(true, true)).total(), 0.5);
        assert_eq!(r.on_map(10).terms(false, s(true, true)).total(), 2.0);
        // A map without dirt pays nothing for it, and does not divide by 0.
        assert_eq!(r.on_map(0).dirt, 20.0);
        // Without it the map changes nothing.
        assert_eq!(RewardConfig::default().on_map(40), RewardConfig::default());
        for bad in [0.0, -1.0, f32::NAN, f32::INFINITY] {
            let r = RewardConfig {
                recall: Some(bad),
                ..RewardConfig::default()
            };
            let e = r.validate().unwrap_err().to_string();
            assert!(e.contains("reward.recall"), "{e}");
        }
    }
}
