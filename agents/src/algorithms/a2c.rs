//! A2C: synchronous advantage actor-critic (Mnih et al. 2016), as
//! Stable-Baselines3 runs it: n-step returns (GAE with lambda = 1 over a
//! rollout of `n_steps`), one gradient step per rollout on the whole batch.
//! That step is `FullBatchPg`, which VPG shares: the two differ only in their
//! configs and defaults.
//!
//! ```text
//! A_t = sum_{k<n} gamma^k r_{t+k} + gamma^n V(s_{t+n}) - V(s_t)
//! L   = -mean(A log pi(a|s)) - ent_coef mean(H[pi]) + vf_coef 0.5 mean((V - R)^2)
//! ```
//!
//! SB3's defaults: lr 7e-4 (constant), n_steps 5, gamma 0.99, gae_lambda
//! 1.0, ent_coef 0.0, vf_coef 0.5, max_grad_norm 0.5, no advantage
//! normalisation, RMSprop. auditrl uses Adam (eps 1e-5) for every algorithm,
//! so that one optimiser state serves checkpoints; the other defaults are
//! SB3's (the shared ones are set by `TrainConfig::with_algorithm("a2c")`).

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::algorithm::{explained_variance, validate_coefficients, OnPolicyAlgorithm, UpdateStats};
use crate::algorithms::ppo::normalise;
use crate::buffer::RolloutBuffer;
use crate::error::Result;
use crate::learner::Learner;
use crate::loss::policy_gradient_loss;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct A2cConfig {
    /// Entropy bonus (SB3: 0.0).
    pub ent_coef: f32,
    /// Value loss coefficient (SB3: 0.5).
    pub vf_coef: f32,
    /// Normalise advantages (SB3: false).
    pub norm_adv: bool,
}

impl Default for A2cConfig {
    fn default() -> Self {
        Self {
            ent_coef: 0.0,
            vf_coef: 0.5,
            norm_adv: false,
        }
    }
}

impl A2cConfig {
    pub fn validate(&self) -> Result<()> {
        validate_coefficients(&[
            ("algorithm.ent_coef", self.ent_coef),
            ("algorithm.vf_coef", self.vf_coef),
        ])?;
        Ok(())
    }
}

/// What a one-step-per-rollout policy-gradient algorithm needs of its
/// config: its registry name and its loss settings. A2C and VPG differ only
/// here and in their shared defaults (`TrainConfig::with_algorithm`).
pub trait FullBatchSettings: Clone + Send + 'static {
    const NAME: &'static str;
    /// (ent_coef, vf_coef, normalise advantages).
    fn settings(&self) -> (f32, f32, bool);
}

impl FullBatchSettings for A2cConfig {
    const NAME: &'static str = "a2c";
    fn settings(&self) -> (f32, f32, bool) {
        (self.ent_coef, self.vf_coef, self.norm_adv)
    }
}

/// One gradient step of the policy-gradient loss on the whole rollout.
pub struct FullBatchPg<C> {
    cfg: C,
    advantages: Vec<f32>,
}

impl<C> FullBatchPg<C> {
    pub fn new(cfg: C) -> Self {
        Self {
            cfg,
            advantages: Vec::new(),
        }
    }
}

pub type A2c = FullBatchPg<A2cConfig>;

impl<C: FullBatchSettings> OnPolicyAlgorithm for FullBatchPg<C> {
    fn name(&self) -> &'static str {
        C::NAME
    }

    fn update(
        &mut self,
        learner: &mut Learner,
        rollout: &RolloutBuffer,
        lr: f64,
        _rng: &mut ChaCha8Rng,
    ) -> Result<UpdateStats> {
        let (ent_coef, vf_coef, norm_adv) = self.cfg.settings();
        let n = rollout.len();
        let advantages = &mut self.advantages;
        advantages.clear();
        advantages.extend_from_slice(&rollout.advantages[..n]);
        if norm_adv {
            normalise(advantages);
        }
        let (actions, returns) = (&rollout.actions[..n], &rollout.returns[..n]);
        let adv = &advantages[..];
        let (mut stats, norm) = learner.gradient_step(rollout.rows(n), lr, |out, d| {
            policy_gradient_loss(out, actions, adv, returns, ent_coef, vf_coef, d)
        })?;
        stats.push(("grad_norm", norm));
        stats.push((
            "explained_variance",
            explained_variance(&rollout.values[..n], returns),
        ));
        stats.push(("gradient_steps", 1.0));
        Ok(stats)
    }
}
