//! PPO with the clipped surrogate objective (Schulman et al. 2017; the
//! paper's eq. 7-8), in the style of CleanRL's `ppo.py`.
//!
//! For each sample of a minibatch, with `r = pi(a|s) / pi_old(a|s)` and the
//! (normalised) advantage `A`:
//!
//! ```text
//! L_clip  = max(-A r, -A clip(r, 1 - eps, 1 + eps))           policy loss
//! L_value = 0.5 max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2)
//! L       = mean(L_clip) - ent_coef mean(H[pi]) + vf_coef mean(L_value)
//! ```
//!
//! The loss's gradient with respect to the network's outputs (value and
//! logits) is written in closed form; the network backpropagates it.

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::algorithm::{
    minibatch_epochs, validate_clip, validate_coefficients, validate_minibatches, Minibatch,
    OnPolicyAlgorithm, UpdateStats,
};
use crate::buffer::RolloutBuffer;
use crate::distribution::{entropy, log_softmax};
use crate::error::Result;
use crate::learner::{Learner, LossReport};
use crate::loss::policy_entropy_grad;

/// PPO's own settings. The shared ones (learning rate, gamma, GAE lambda,
/// rollout length, gradient clip) are in the trainer's config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// SGD passes over each rollout (Table 2's `num_sgd_iter` is 16; CleanRL 4).
    pub update_epochs: usize,
    /// Samples per gradient step (Table 2: 128).
    pub minibatch_size: usize,
    /// Surrogate clip epsilon (Table 2's `clip_param`: 0.2).
    pub clip_coef: f32,
    /// Clip the value loss around the old values too (CleanRL: true).
    pub clip_vloss: bool,
    /// Entropy bonus coefficient (CleanRL: 0.01).
    pub ent_coef: f32,
    /// Value loss coefficient (CleanRL: 0.5).
    pub vf_coef: f32,
    /// Normalise advantages per minibatch (CleanRL: true).
    pub norm_adv: bool,
    /// Stop the epochs early once the approximate KL of the last epoch
    /// exceeds this (CleanRL: off).
    pub target_kl: Option<f32>,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            update_epochs: 4,
            minibatch_size: 128,
            clip_coef: 0.2,
            clip_vloss: true,
            ent_coef: 0.01,
            vf_coef: 0.5,
            norm_adv: true,
            target_kl: None,
        }
    }
}

impl PpoConfig {
    /// Table 2 where it applies to PPO: 16 SGD epochs, minibatch 128, clip 0.2.
    pub fn paper() -> Self {
        Self {
            update_epochs: 16,
            ..Self::default()
        }
    }

    pub fn validate(&self) -> Result<()> {
        validate_minibatches(self.update_epochs, self.minibatch_size)?;
        validate_clip(self.clip_coef)?;
        validate_coefficients(&[
            ("algorithm.ent_coef", self.ent_coef),
            ("algorithm.vf_coef", self.vf_coef),
        ])?;
        Ok(())
    }
}

/// One minibatch as the loss sees it.
pub struct PpoBatch<'a> {
    pub actions: &'a [u32],
    pub old_log_probs: &'a [f32],
    pub old_values: &'a [f32],
    /// Already normalised if the config says so.
    pub advantages: &'a [f32],
    pub returns: &'a [f32],
}

/// The PPO loss on one minibatch: writes d(loss)/d(outputs) into `d_out`
/// and reports the loss terms. `out` is `B x (1 + |A|)`: value, logits.
pub fn ppo_loss(
    cfg: &PpoConfig,
    out: &[f32],
    batch: &PpoBatch<'_>,
    d_out: &mut [f32],
) -> LossReport {
    let b = batch.actions.len();
    let width = out.len() / b;
    let na = width - 1;
    let inv_b = 1.0 / b as f32;
    let eps = cfg.clip_coef;
    let mut logp = vec![0.0f32; na];
    let (mut pg_sum, mut v_sum, mut ent_sum, mut kl_sum, mut clipped) =
        (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0usize);
    for i in 0..b {
        let row = &out[i * width..(i + 1) * width];
        let d = &mut d_out[i * width..(i + 1) * width];
        let (v, logits) = (row[0], &row[1..]);
        log_softmax(logits, &mut logp);
        let a = batch.actions[i] as usize;
        let adv = batch.advantages[i];
        let log_ratio = logp[a] - batch.old_log_probs[i];
        let ratio = log_ratio.exp();
        // Policy: the clipped surrogate.
        let (pg, d_ratio) = clipped_surrogate(adv, ratio, eps);
        pg_sum += pg as f64;
        let d_logp_a = d_ratio * ratio * inv_b;
        // Entropy bonus.
        let h = entropy(&logp);
        ent_sum += h as f64;
        policy_entropy_grad(&mut d[1..], &logp, a, d_logp_a, cfg.ent_coef * inv_b, h);
        // Value.
        let ret = batch.returns[i];
        let (v_loss, d_v) = if cfg.clip_vloss {
            clipped_value_loss(v, batch.old_values[i], ret, eps)
        } else {
            (0.5 * (v - ret) * (v - ret), v - ret)
        };
        v_sum += v_loss as f64;
        d[0] = cfg.vf_coef * inv_b * d_v;
        // Diagnostics (CleanRL's): approx KL = E[(r - 1) - log r].
        kl_sum += ((ratio - 1.0) - log_ratio) as f64;
        if (ratio - 1.0).abs() > eps {
            clipped += 1;
        }
    }
    let n = b as f64;
    let (pg, vl, ent) = (pg_sum / n, v_sum / n, ent_sum / n);
    vec![
        (
            "loss",
            pg - cfg.ent_coef as f64 * ent + cfg.vf_coef as f64 * vl,
        ),
        ("policy_loss", pg),
        ("value_loss", vl),
        ("entropy", ent),
        ("approx_kl", kl_sum / n),
        ("clip_fraction", clipped as f64 / n),
    ]
}

/// The clipped surrogate `max(-A r, -A clip(r, 1 - eps, 1 + eps))` and its
/// derivative in the ratio `r` (zero where the clipped term is the max).
pub(crate) fn clipped_surrogate(adv: f32, ratio: f32, eps: f32) -> (f32, f32) {
    let l1 = -adv * ratio;
    let l2 = -adv * ratio.clamp(1.0 - eps, 1.0 + eps);
    (l1.max(l2), if l1 >= l2 { -adv } else { 0.0 })
}

/// CleanRL's clipped value loss `0.5 max((v - R)^2, (v_clip - R)^2)`, with
/// `v_clip` the old value moved by at most `eps`, and its derivative in `v`.
fn clipped_value_loss(v: f32, old: f32, ret: f32, eps: f32) -> (f32, f32) {
    let unclipped = (v - ret) * (v - ret);
    let delta = v - old;
    let vc = old + delta.clamp(-eps, eps);
    let c = (vc - ret) * (vc - ret);
    if unclipped >= c {
        (0.5 * unclipped, v - ret)
    } else {
        let inside = if delta.abs() <= eps { 1.0 } else { 0.0 };
        (0.5 * c, (vc - ret) * inside)
    }
}

/// Mean and standard deviation normalisation, as CleanRL (`std + 1e-8`,
/// with the sample standard deviation of PyTorch's `std()`).
pub fn normalise(x: &mut [f32]) {
    let n = x.len();
    if n < 2 {
        return;
    }
    let mean = x.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
    let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let std = var.sqrt() + 1e-8;
    for v in x.iter_mut() {
        *v = ((*v as f64 - mean) / std) as f32;
    }
}

pub struct Ppo {
    cfg: PpoConfig,
    mb: Minibatch,
}

impl Ppo {
    pub fn new(cfg: PpoConfig) -> Self {
        Self {
            cfg,
            mb: Minibatch::default(),
        }
    }
}

impl OnPolicyAlgorithm for Ppo {
    fn name(&self) -> &'static str {
        "ppo"
    }

    fn update(
        &mut self,
        learner: &mut Learner,
        rollout: &RolloutBuffer,
        lr: f64,
        rng: &mut ChaCha8Rng,
    ) -> Result<UpdateStats> {
        let (cfg, mb) = (&self.cfg, &mut self.mb);
        minibatch_epochs(
            rollout,
            cfg.update_epochs,
            cfg.minibatch_size,
            cfg.target_kl,
            rng,
            |idx| {
                mb.gather(rollout, idx);
                if cfg.norm_adv {
                    normalise(&mut mb.advantages);
                }
                let batch = PpoBatch {
                    actions: &mb.actions,
                    old_log_probs: &mb.old_log_probs,
                    old_values: &mb.old_values,
                    advantages: &mb.advantages,
                    returns: &mb.returns,
                };
                learner.gradient_step(mb.rows(), lr, |out, d_out| {
                    ppo_loss(cfg, out, &batch, d_out)
                })
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The loss and its gradients on a tiny batch, by hand.
    #[test]
    fn ppo_loss_by_hand() {
        let cfg = PpoConfig {
            ent_coef: 0.0,
            vf_coef: 0.5,
            clip_vloss: false,
            ..PpoConfig::default()
        };
        // Two actions, logits 0 and 0: pi = (0.5, 0.5).
        // Sample 0: a = 0, old pi(a) = 0.25 -> ratio 2 (clipped at 1.2), A = +1:
        //   l1 = -2, l2 = -1.2, max = -1.2 (clipped branch, gradient 0).
        // Sample 1: a = 1, old pi(a) = 0.5 -> ratio 1, A = -2:
        //   l1 = l2 = 2; d/dr = 2; dlogp = 2 * 1 / 2 = 1;
        //   dlogit_1 = 1 * (1 - 0.5) = 0.5, dlogit_0 = 1 * (0 - 0.5) = -0.5.
        // Values: v = (1, 0), returns (3, -1): 0.5 * mean(4, 1) = 1.25;
        //   d v0 = 0.5 * 0.5 * (1 - 3) = -0.5, d v1 = 0.25 * (0 + 1) = 0.25.
        let out = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let batch = PpoBatch {
            actions: &[0, 1],
            old_log_probs: &[0.25f32.ln(), 0.5f32.ln()],
            old_values: &[0.0, 0.0],
            advantages: &[1.0, -2.0],
            returns: &[3.0, -1.0],
        };
        let mut d = [0.0; 6];
        let r = ppo_loss(&cfg, &out, &batch, &mut d);
        let get = |k: &str| r.iter().find(|(n, _)| *n == k).unwrap().1;
        assert!((get("policy_loss") - (-1.2 + 2.0) / 2.0).abs() < 1e-6);
        assert!((get("value_loss") - 1.25).abs() < 1e-6);
        assert!((get("entropy") - 2f64.ln()).abs() < 1e-6);
        assert!((get("clip_fraction") - 0.5).abs() < 1e-9);
        // approx KL: sample 0: (2 - 1) - ln 2; sample 1: 0.
        assert!((get("approx_kl") - (1.0 - 2f64.ln()) / 2.0).abs() < 1e-6);
        assert!((get("loss") - (0.4 + 0.5 * 1.25)).abs() < 1e-6);
        let want = [-0.5, 0.0, 0.0, 0.25, -0.5, 0.5];
        for i in 0..6 {
            assert!(
                (d[i] - want[i]).abs() < 1e-6,
                "d[{i}] = {} want {}",
                d[i],
                want[i]
            );
        }
    }

    /// Every gradient the closed form gives matches central finite
    /// differences of the reported loss, with all terms on.
    #[test]
    fn ppo_gradient_matches_finite_differences() {
        let cfg = PpoConfig {
            ent_coef: 0.05,
            vf_coef: 0.7,
            clip_vloss: true,
            ..PpoConfig::default()
        };
        // Three rows of (value, 3 logits).
        let out: Vec<f32> = vec![
            0.3, 0.2, -0.1, 0.4, -0.7, 0.05, 0.3, -0.2, 1.1, -0.3, 0.0, 0.2,
        ];
        let batch = PpoBatch {
            actions: &[2, 0, 1],
            old_log_probs: &[-1.0, -1.2, -0.9],
            old_values: &[0.25, -0.5, 1.35], // row 2 on the clipped side, off the kink
            advantages: &[0.7, -1.1, 0.4],
            returns: &[1.0, -0.2, 0.5],
        };
        let mut d = vec![0.0; out.len()];
        ppo_loss(&cfg, &out, &batch, &mut d);
        let loss_at = |o: &[f32]| {
            let mut scratch = vec![0.0; o.len()];
            ppo_loss(&cfg, o, &batch, &mut scratch)[0].1
        };
        crate::loss::check_gradient(&out, &d, 2e-3, loss_at);
    }

    #[test]
    fn normalise_gives_zero_mean_unit_std() {
        let mut x = vec![1.0, 2.0, 3.0, 4.0];
        normalise(&mut x);
        let mean: f32 = x.iter().sum::<f32>() / 4.0;
        let std = (x.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / 3.0).sqrt();
        assert!(mean.abs() < 1e-6 && (std - 1.0).abs() < 1e-5);
    }
}
