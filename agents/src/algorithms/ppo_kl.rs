//! PPO with an adaptive KL penalty (Schulman et al. 2017, section 4; RLlib's
//! `kl_coeff` and `kl_target`). In place of (or, with `clip_coef`, as well
//! as) the clipped surrogate, the loss charges the KL divergence from the
//! policy that collected the rollout:
//!
//! ```text
//! L = mean(-A r) + beta mean(KL[pi_old || pi]) - ent_coef mean(H[pi]) + vf_coef 0.5 mean((V - R)^2)
//! ```
//!
//! After each update, as RLlib does: beta *= 1.5 if the mean KL exceeded
//! 2 kl_target, beta *= 0.5 if it fell below kl_target / 2. beta is the
//! algorithm's state and is saved in checkpoints. Defaults: RLlib's
//! kl_coeff 0.2 and kl_target 0.01; no clipping (RLlib clips at 0.3 as
//! well: set `clip_coef = 0.3` for RLlib's exact loss); epochs and
//! minibatches as `ppo`.

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::algorithm::{
    minibatch_epochs, validate_clip, validate_coefficients, validate_minibatches, Minibatch,
    OnPolicyAlgorithm, UpdateStats,
};
use crate::algorithms::ppo::{clipped_surrogate, normalise};
use crate::buffer::RolloutBuffer;
use crate::distribution::{entropy, log_softmax};
use crate::error::{AgentError, Result};
use crate::learner::{Learner, LossReport};
use crate::loss::policy_entropy_grad;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoKlConfig {
    /// Initial KL penalty coefficient beta (RLlib: 0.2).
    pub kl_coeff: f32,
    /// The KL divergence per update that beta is adapted towards (RLlib: 0.01).
    pub kl_target: f32,
    /// Also clip the surrogate at this epsilon (RLlib: 0.3); none by default.
    pub clip_coef: Option<f32>,
    pub update_epochs: usize,
    pub minibatch_size: usize,
    pub ent_coef: f32,
    pub vf_coef: f32,
    pub norm_adv: bool,
}

impl Default for PpoKlConfig {
    fn default() -> Self {
        Self {
            kl_coeff: 0.2,
            kl_target: 0.01,
            clip_coef: None,
            update_epochs: 4,
            minibatch_size: 128,
            ent_coef: 0.01,
            vf_coef: 0.5,
            norm_adv: true,
        }
    }
}

impl PpoKlConfig {
    pub fn validate(&self) -> Result<()> {
        if !(self.kl_target > 0.0 && self.kl_target.is_finite()) {
            return Err(AgentError::config(
                "algorithm.kl_target",
                "must be positive",
            ));
        }
        validate_minibatches(self.update_epochs, self.minibatch_size)?;
        if let Some(c) = self.clip_coef {
            validate_clip(c)?;
        }
        validate_coefficients(&[
            ("algorithm.kl_coeff", self.kl_coeff),
            ("algorithm.ent_coef", self.ent_coef),
            ("algorithm.vf_coef", self.vf_coef),
        ])
    }
}

/// The PPO-KL loss on one minibatch; writes d(loss)/d(outputs).
pub fn ppo_kl_loss(
    cfg: &PpoKlConfig,
    beta: f32,
    out: &[f32],
    mb: &Minibatch,
    d_out: &mut [f32],
) -> LossReport {
    let b = mb.len;
    let width = out.len() / b;
    let na = width - 1;
    let inv_b = 1.0 / b as f32;
    let mut logp = vec![0.0f32; na];
    let (mut pg, mut kl, mut ent, mut vl, mut approx) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for i in 0..b {
        let row = &out[i * width..(i + 1) * width];
        let d = &mut d_out[i * width..(i + 1) * width];
        let old = &mb.old_policy[i * na..(i + 1) * na];
        log_softmax(&row[1..], &mut logp);
        let a = mb.actions[i] as usize;
        let adv = mb.advantages[i];
        let log_ratio = logp[a] - mb.old_log_probs[i];
        let ratio = log_ratio.exp();
        let (term, d_ratio) = match cfg.clip_coef {
            Some(eps) => clipped_surrogate(adv, ratio, eps),
            None => (-adv * ratio, -adv),
        };
        pg += term as f64;
        let d_logp_a = d_ratio * ratio * inv_b;
        let h = entropy(&logp);
        ent += h as f64;
        let mut kl_i = 0.0f32;
        for j in 0..na {
            let p_old = old[j].exp();
            kl_i += p_old * (old[j] - logp[j]);
        }
        kl += kl_i as f64;
        policy_entropy_grad(&mut d[1..], &logp, a, d_logp_a, cfg.ent_coef * inv_b, h);
        for j in 0..na {
            // d KL[old || new] / d logit_j = p_new_j - p_old_j.
            d[1 + j] += beta * inv_b * (logp[j].exp() - old[j].exp());
        }
        let err = row[0] - mb.returns[i];
        vl += 0.5 * (err * err) as f64;
        d[0] = cfg.vf_coef * inv_b * err;
        approx += ((ratio - 1.0) - log_ratio) as f64;
    }
    let n = b as f64;
    let (pg, kl, ent, vl) = (pg / n, kl / n, ent / n, vl / n);
    vec![
        (
            "loss",
            pg + beta as f64 * kl - cfg.ent_coef as f64 * ent + cfg.vf_coef as f64 * vl,
        ),
        ("policy_loss", pg),
        ("value_loss", vl),
        ("entropy", ent),
        ("approx_kl", approx / n),
        ("kl", kl),
    ]
}

pub struct PpoKl {
    cfg: PpoKlConfig,
    /// The current penalty coefficient.
    beta: f32,
    mb: Minibatch,
}

impl PpoKl {
    pub fn new(cfg: PpoKlConfig) -> Self {
        Self {
            beta: cfg.kl_coeff,
            cfg,
            mb: Minibatch::default(),
        }
    }
}

impl OnPolicyAlgorithm for PpoKl {
    fn name(&self) -> &'static str {
        "ppo-kl"
    }

    fn update(
        &mut self,
        learner: &mut Learner,
        rollout: &RolloutBuffer,
        lr: f64,
        rng: &mut ChaCha8Rng,
    ) -> Result<UpdateStats> {
        let (cfg, mb, beta) = (&self.cfg, &mut self.mb, self.beta);
        let mut stats = minibatch_epochs(
            rollout,
            cfg.update_epochs,
            cfg.minibatch_size,
            None,
            rng,
            |idx| {
                mb.gather(rollout, idx);
                if cfg.norm_adv {
                    normalise(&mut mb.advantages);
                }
                let mbr: &Minibatch = mb;
                learner.gradient_step(mbr.rows(), lr, |out, d| ppo_kl_loss(cfg, beta, out, mbr, d))
            },
        )?;
        let kl = stats.iter().find(|(k, _)| *k == "kl").map_or(0.0, |s| s.1) as f32;
        if kl > 2.0 * cfg.kl_target {
            self.beta *= 1.5;
        } else if kl < 0.5 * cfg.kl_target {
            self.beta *= 0.5;
        }
        stats.push(("kl_coeff", self.beta as f64));
        Ok(stats)
    }

    fn state(&self) -> serde_json::Value {
        serde_json::json!({ "beta": self.beta })
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<()> {
        self.beta = state
            .get("beta")
            .and_then(|v| v.as_f64())
            .ok_or_else(|| AgentError::config("algorithm state", "ppo-kl needs `beta`"))?
            as f32;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ppo_kl_gradient_matches_finite_differences() {
        let cfg = PpoKlConfig {
            ent_coef: 0.03,
            ..PpoKlConfig::default()
        };
        let na = 3;
        let out = vec![0.3, 0.2, -0.1, 0.4, -0.7, 0.05, 0.3, -0.2];
        let mut old = vec![0.0; 2 * na];
        log_softmax(&[0.1, 0.0, 0.3], &mut old[..na]);
        log_softmax(&[-0.2, 0.5, 0.0], &mut old[na..]);
        let mb = Minibatch {
            len: 2,
            actions: vec![2, 0],
            old_log_probs: vec![old[2], old[na]],
            old_policy: old.clone(),
            advantages: vec![0.7, -1.1],
            returns: vec![1.0, -0.2],
            old_values: vec![0.0, 0.0],
            obs: vec![],
            masks: vec![],
            target_truth: vec![],
        };
        let mut d = vec![0.0; out.len()];
        ppo_kl_loss(&cfg, 0.7, &out, &mb, &mut d);
        let loss_at = |o: &[f32]| {
            let mut s = vec![0.0; o.len()];
            ppo_kl_loss(&cfg, 0.7, o, &mb, &mut s)[0].1
        };
        crate::loss::check_gradient(&out, &d, 1e-3, loss_at);
    }
}
