//! VPG: REINFORCE with a learned value baseline (Williams 1992; OpenAI
//! Spinning Up's `vpg`). Advantages are Monte-Carlo returns less the value
//! (GAE with lambda = 1: `R_t = sum_k gamma^k r_{t+k}` to the episode's end,
//! bootstrapped only where a rollout or a truncation cuts an episode), one
//! gradient step per rollout on the whole batch.
//!
//! ```text
//! L = -mean((R - V) log pi(a|s)) - ent_coef mean(H[pi]) + vf_coef 0.5 mean((V - R)^2)
//! ```
//!
//! Spinning Up trains separate policy and value networks (pi_lr 3e-4, vf_lr
//! 1e-3, 80 value iterations); auditrl's network shares its trunk, so VPG
//! takes one joint step with the value loss weighted by vf_coef. Advantages
//! are normalised (Spinning Up does). The shared defaults (lr 1e-3,
//! gae_lambda 1.0, constant lr) come from `TrainConfig::with_algorithm("vpg")`.

use serde::{Deserialize, Serialize};

use crate::algorithm::validate_coefficients;
use crate::algorithms::a2c::{FullBatchPg, FullBatchSettings};
use crate::error::Result;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VpgConfig {
    /// Entropy bonus (Spinning Up: none; 0.01 here, as PPO, to keep
    /// exploring).
    pub ent_coef: f32,
    /// Value loss coefficient.
    pub vf_coef: f32,
    /// Normalise advantages (Spinning Up: true).
    pub norm_adv: bool,
}

impl Default for VpgConfig {
    fn default() -> Self {
        Self {
            ent_coef: 0.01,
            vf_coef: 0.5,
            norm_adv: true,
        }
    }
}

impl VpgConfig {
    pub fn validate(&self) -> Result<()> {
        validate_coefficients(&[
            ("algorithm.ent_coef", self.ent_coef),
            ("algorithm.vf_coef", self.vf_coef),
        ])?;
        Ok(())
    }
}

impl FullBatchSettings for VpgConfig {
    const NAME: &'static str = "vpg";
    fn settings(&self) -> (f32, f32, bool) {
        (self.ent_coef, self.vf_coef, self.norm_adv)
    }
}

pub type Vpg = FullBatchPg<VpgConfig>;
