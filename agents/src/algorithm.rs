//! The on-policy algorithm layer. The rollout loop, the rollout buffer and
//! GAE are written once (`trainer`, `buffer`); an algorithm supplies only its
//! update, through [`OnPolicyAlgorithm`], and its config.
//!
//! To add an algorithm: write `algorithms/NAME.rs` with a config struct and an
//! `impl OnPolicyAlgorithm`, then add one variant to [`AlgorithmConfig`] and
//! one arm to [`AlgorithmConfig::build`].

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::algorithms::ppo::{Ppo, PpoConfig};
use crate::buffer::RolloutBuffer;
use crate::error::Result;
use crate::learner::Learner;

/// What an update reports: named figures (losses, entropy, KL, ...), each a
/// mean over the update's gradient steps unless the name says otherwise.
pub type UpdateStats = Vec<(&'static str, f64)>;

pub trait OnPolicyAlgorithm: Send {
    /// The registry name (`--algo NAME`).
    fn name(&self) -> &'static str;
    /// Improves the policy from one rollout whose advantages and returns are
    /// computed. `lr` is this update's learning rate (after any annealing);
    /// `rng` is this update's own stream (minibatch shuffling).
    fn update(
        &mut self,
        learner: &mut Learner,
        rollout: &RolloutBuffer,
        lr: f64,
        rng: &mut ChaCha8Rng,
    ) -> Result<UpdateStats>;
}

/// The algorithm and its settings, as written in a run's config
/// (`[algorithm] name = "ppo"` ...).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "name", rename_all = "kebab-case")]
pub enum AlgorithmConfig {
    Ppo(PpoConfig),
}

impl Default for AlgorithmConfig {
    fn default() -> Self {
        Self::Ppo(PpoConfig::default())
    }
}

/// The names `--algo` accepts.
pub const ALGORITHMS: &[&str] = &["ppo"];

impl AlgorithmConfig {
    pub fn name(&self) -> &'static str {
        match self {
            Self::Ppo(_) => "ppo",
        }
    }

    /// The default config of an algorithm by name.
    pub fn by_name(name: &str) -> Result<Self> {
        match name {
            "ppo" => Ok(Self::Ppo(PpoConfig::default())),
            other => Err(crate::AgentError::config(
                "algorithm.name",
                format!(
                    "unknown algorithm {other:?}; known: {}",
                    ALGORITHMS.join(", ")
                ),
            )),
        }
    }

    pub fn validate(&self) -> Result<()> {
        match self {
            Self::Ppo(c) => c.validate(),
        }
    }

    pub fn build(&self) -> Box<dyn OnPolicyAlgorithm> {
        match self {
            Self::Ppo(c) => Box::new(Ppo::new(c.clone())),
        }
    }
}

/// Explained variance `1 - Var[R - V] / Var[R]` of the values as predictors
/// of the returns (1 is perfect, 0 no better than a constant); `NaN` when
/// the returns do not vary.
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let n = values.len() as f64;
    if n == 0.0 {
        return f64::NAN;
    }
    let mean = |it: &mut dyn Iterator<Item = f64>| it.sum::<f64>() / n;
    let mr = mean(&mut returns.iter().map(|&r| r as f64));
    let var_r = mean(&mut returns.iter().map(|&r| (r as f64 - mr).powi(2)));
    let diff: Vec<f64> = returns
        .iter()
        .zip(values)
        .map(|(&r, &v)| (r - v) as f64)
        .collect();
    let md = mean(&mut diff.iter().copied());
    let var_d = mean(&mut diff.iter().map(|d| (d - md).powi(2)));
    if var_r == 0.0 {
        f64::NAN
    } else {
        1.0 - var_d / var_r
    }
}
