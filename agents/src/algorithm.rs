//! The on-policy algorithm layer. The rollout loop, the rollout buffer and
//! GAE are written once (`trainer`, `buffer`); an algorithm supplies only its
//! update, through [`OnPolicyAlgorithm`], and its config.
//!
//! To add an algorithm: write `algorithms/NAME.rs` with a config struct
//! (`Default`, `validate`) and a type with `new(config)` and an
//! `impl OnPolicyAlgorithm`, declare it in `algorithms/mod.rs`, and add its
//! line to `registry!` below.

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::buffer::RolloutBuffer;
use crate::error::Result;
use crate::learner::{Learner, Rows};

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

    /// State the algorithm carries between updates (e.g. an adaptive
    /// coefficient), saved in checkpoints. None by default.
    fn state(&self) -> serde_json::Value {
        serde_json::Value::Null
    }

    /// Restores what `state` returned.
    fn load_state(&mut self, _state: &serde_json::Value) -> Result<()> {
        Ok(())
    }
}

/// The registry: one line per algorithm, `Variant => "name", Config, Algorithm;`.
/// It makes [`AlgorithmConfig`] (the algorithm and its settings, as written
/// in a run's config: `[algorithm] name = "ppo"` ...), [`ALGORITHMS`] and
/// the name lookup, validation and construction.
macro_rules! registry {
    ($($variant:ident => $name:literal, $config:ty, $algo:ty;)*) => {
        /// The algorithm and its settings, as written in a run's config.
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
        #[serde(tag = "name")]
        pub enum AlgorithmConfig {
            $(#[serde(rename = $name)] $variant($config),)*
        }

        /// The names `--algo` accepts.
        pub const ALGORITHMS: &[&str] = &[$($name),*];

        impl AlgorithmConfig {
            pub fn name(&self) -> &'static str {
                match self {
                    $(Self::$variant(_) => $name,)*
                }
            }

            /// The default config of an algorithm by name.
            pub fn by_name(name: &str) -> Result<Self> {
                match name {
                    $($name => Ok(Self::$variant(<$config>::default())),)*
                    other => Err(crate::AgentError::config(
                        "algorithm.name",
                        format!("unknown algorithm {other:?}; known: {}", ALGORITHMS.join(", ")),
                    )),
                }
            }

            pub fn validate(&self) -> Result<()> {
                match self {
                    $(Self::$variant(c) => c.validate(),)*
                }
            }

            pub fn build(&self) -> Box<dyn OnPolicyAlgorithm> {
                match self {
                    $(Self::$variant(c) => Box::new(<$algo>::new(c.clone())),)*
                }
            }
        }
    };
}

registry! {
    Ppo => "ppo", crate::algorithms::ppo::PpoConfig, crate::algorithms::ppo::Ppo;
    PpoKl => "ppo-kl", crate::algorithms::ppo_kl::PpoKlConfig, crate::algorithms::ppo_kl::PpoKl;
    A2c => "a2c", crate::algorithms::a2c::A2cConfig, crate::algorithms::a2c::A2c;
    Vpg => "vpg", crate::algorithms::vpg::VpgConfig, crate::algorithms::vpg::Vpg;
}

impl Default for AlgorithmConfig {
    fn default() -> Self {
        Self::Ppo(Default::default())
    }
}

/// Checks loss coefficients (`algorithm.ent_coef`, `algorithm.vf_coef`, ...):
/// finite and not negative.
pub fn validate_coefficients(coefficients: &[(&str, f32)]) -> Result<()> {
    for &(field, v) in coefficients {
        if !(v >= 0.0 && v.is_finite()) {
            return Err(crate::AgentError::config(
                field,
                format!("must be a finite number >= 0, got {v}"),
            ));
        }
    }
    Ok(())
}

/// Refuses zero epochs or a minibatch of zero samples (PPO and PPO-KL).
pub fn validate_minibatches(update_epochs: usize, minibatch_size: usize) -> Result<()> {
    for (field, n) in [
        ("algorithm.update_epochs", update_epochs),
        ("algorithm.minibatch_size", minibatch_size),
    ] {
        if n == 0 {
            return Err(crate::AgentError::config(field, "must be at least 1"));
        }
    }
    Ok(())
}

/// Refuses a clipping epsilon that is not a positive number.
pub fn validate_clip(clip_coef: f32) -> Result<()> {
    if clip_coef > 0.0 && clip_coef.is_finite() {
        return Ok(());
    }
    Err(crate::AgentError::config(
        "algorithm.clip_coef",
        format!("must be positive, got {clip_coef}"),
    ))
}

/// A minibatch gathered from a rollout, reused across gradient steps.
#[derive(Debug, Default)]
pub struct Minibatch {
    pub len: usize,
    pub obs: Vec<f32>,
    pub actions: Vec<u32>,
    pub old_log_probs: Vec<f32>,
    /// log pi_old(.|s) of every action, `num_actions` per sample.
    pub old_policy: Vec<f32>,
    /// The allowed actions, `num_actions` per sample.
    pub masks: Vec<bool>,
    pub old_values: Vec<f32>,
    pub advantages: Vec<f32>,
    pub returns: Vec<f32>,
    /// The target truth, `target_actions` per sample (empty without it).
    pub target_truth: Vec<f32>,
}

impl Minibatch {
    /// The minibatch as the rows of a gradient step.
    pub fn rows(&self) -> Rows<'_> {
        Rows {
            obs: &self.obs,
            masks: &self.masks,
            target_truth: &self.target_truth,
            len: self.len,
        }
    }

    /// Gathers the transitions `indices` of `rollout`.
    pub fn gather(&mut self, rollout: &RolloutBuffer, indices: &[usize]) {
        let (d, na) = (rollout.obs_dim, rollout.num_actions);
        self.len = indices.len();
        for v in [
            &mut self.obs,
            &mut self.old_log_probs,
            &mut self.old_policy,
            &mut self.old_values,
            &mut self.advantages,
            &mut self.returns,
            &mut self.target_truth,
        ] {
            v.clear();
        }
        self.actions.clear();
        self.masks.clear();
        for &i in indices {
            self.masks
                .extend_from_slice(&rollout.masks[i * na..(i + 1) * na]);
            self.obs.extend_from_slice(&rollout.obs[i * d..(i + 1) * d]);
            self.old_policy
                .extend_from_slice(&rollout.policy_log_probs[i * na..(i + 1) * na]);
            let k = rollout.target_actions;
            self.target_truth
                .extend_from_slice(&rollout.target_truth[i * k..(i + 1) * k]);
            self.actions.push(rollout.actions[i]);
            self.old_log_probs.push(rollout.log_probs[i]);
            self.old_values.push(rollout.values[i]);
            self.advantages.push(rollout.advantages[i]);
            self.returns.push(rollout.returns[i]);
        }
    }
}

/// The epoch and minibatch loop of PPO-style algorithms: each epoch
/// shuffles the rollout and takes one gradient step per minibatch
/// (`step` returns the loss report and gradient norm). Stops early once an
/// epoch's mean approximate KL exceeds `target_kl`. Returns the mean of
/// every reported figure, the mean gradient norm, the epochs run and the
/// gradient steps taken.
pub fn minibatch_epochs(
    rollout: &RolloutBuffer,
    epochs: usize,
    minibatch_size: usize,
    target_kl: Option<f32>,
    rng: &mut ChaCha8Rng,
    mut step: impl FnMut(&[usize]) -> Result<(crate::learner::LossReport, f64)>,
) -> Result<UpdateStats> {
    use rand::seq::SliceRandom;
    let n = rollout.len();
    let mut order: Vec<usize> = (0..n).collect();
    let mut sums: Vec<(&'static str, f64)> = Vec::new();
    let (mut steps, mut grad_norm, mut epochs_done) = (0usize, 0.0, 0);
    for _ in 0..epochs {
        order.shuffle(rng);
        let (mut epoch_kl, mut epoch_steps) = (0.0, 0);
        for mb in order.chunks(minibatch_size) {
            let (report, norm) = step(mb)?;
            if sums.is_empty() {
                sums = report.iter().map(|&(k, _)| (k, 0.0)).collect();
            }
            for (s, (_, v)) in sums.iter_mut().zip(&report) {
                s.1 += v;
            }
            epoch_kl += report
                .iter()
                .find(|(k, _)| *k == "approx_kl")
                .map_or(0.0, |r| r.1);
            epoch_steps += 1;
            grad_norm += norm;
            steps += 1;
        }
        epochs_done += 1;
        if let Some(target) = target_kl {
            if epoch_kl / epoch_steps.max(1) as f64 > target as f64 {
                break;
            }
        }
    }
    let k = steps.max(1) as f64;
    let mut stats: UpdateStats = sums.into_iter().map(|(name, v)| (name, v / k)).collect();
    stats.push(("grad_norm", grad_norm / k));
    stats.push((
        "explained_variance",
        explained_variance(&rollout.values[..n], &rollout.returns[..n]),
    ));
    stats.push(("epochs", epochs_done as f64));
    stats.push(("gradient_steps", steps as f64));
    Ok(stats)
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
