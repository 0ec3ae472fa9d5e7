//! Loss pieces shared by the policy-gradient algorithms, each written with
//! its gradient with respect to the network's outputs (value, logits).

use crate::distribution::{entropy, log_softmax};
use crate::learner::LossReport;

/// Writes the gradient, with respect to one row of logits, of
/// `g * log pi(a|s) - ent_scale * H[pi]` into `d_logits`:
/// `g (1[j = a] - p_j) + ent_scale p_j (log p_j + H)`. Every policy-gradient
/// loss here is of that form per sample (`g` = d loss / d log pi(a|s),
/// `ent_scale` = ent_coef / B), PPO-KL adds its KL term on top.
#[inline]
pub fn policy_entropy_grad(
    d_logits: &mut [f32],
    logp: &[f32],
    action: usize,
    g: f32,
    ent_scale: f32,
    entropy: f32,
) {
    for (j, (d, &lp)) in d_logits.iter_mut().zip(logp).enumerate() {
        let p = lp.exp();
        let onehot = if j == action { 1.0 } else { 0.0 };
        *d = g * (onehot - p) + ent_scale * p * (lp + entropy);
    }
}

/// For tests: checks a loss's closed-form gradient `d` at `out` against
/// central finite differences of `loss_at` (step 1e-3), within `tol`.
#[cfg(test)]
pub(crate) fn check_gradient(out: &[f32], d: &[f32], tol: f64, loss_at: impl Fn(&[f32]) -> f64) {
    for i in 0..out.len() {
        let (mut p, mut m) = (out.to_vec(), out.to_vec());
        p[i] += 1e-3;
        m[i] -= 1e-3;
        let fd = (loss_at(&p) - loss_at(&m)) / 2e-3;
        assert!(
            (fd - d[i] as f64).abs() < tol,
            "output {i}: finite difference {fd} vs closed form {}",
            d[i]
        );
    }
}

/// The vanilla policy-gradient loss with a value baseline (A2C, VPG):
///
/// ```text
/// L = -mean(A * log pi(a|s)) - ent_coef mean(H[pi]) + vf_coef 0.5 mean((V - R)^2)
/// ```
///
/// `out` is `B x (1 + |A|)`; writes dL/d(out) into `d_out`.
pub fn policy_gradient_loss(
    out: &[f32],
    actions: &[u32],
    advantages: &[f32],
    returns: &[f32],
    ent_coef: f32,
    vf_coef: f32,
    d_out: &mut [f32],
) -> LossReport {
    let b = actions.len();
    let width = out.len() / b;
    let na = width - 1;
    let inv_b = 1.0 / b as f32;
    let mut logp = vec![0.0f32; na];
    let (mut pg, mut vl, mut ent) = (0.0f64, 0.0f64, 0.0f64);
    for i in 0..b {
        let row = &out[i * width..(i + 1) * width];
        let d = &mut d_out[i * width..(i + 1) * width];
        log_softmax(&row[1..], &mut logp);
        let a = actions[i] as usize;
        let adv = advantages[i];
        pg += -(adv * logp[a]) as f64;
        let h = entropy(&logp);
        ent += h as f64;
        policy_entropy_grad(&mut d[1..], &logp, a, -adv * inv_b, ent_coef * inv_b, h);
        let err = row[0] - returns[i];
        vl += 0.5 * (err * err) as f64;
        d[0] = vf_coef * inv_b * err;
    }
    let n = b as f64;
    let (pg, vl, ent) = (pg / n, vl / n, ent / n);
    vec![
        ("loss", pg - ent_coef as f64 * ent + vf_coef as f64 * vl),
        ("policy_loss", pg),
        ("value_loss", vl),
        ("entropy", ent),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The closed-form gradient against central finite differences.
    #[test]
    fn policy_gradient_loss_gradient_matches_finite_differences() {
        let out = vec![0.3, 0.2, -0.1, 0.4, -0.7, 0.05, 0.3, -0.2];
        let (actions, adv, ret) = ([2u32, 0], [0.7f32, -1.1], [1.0f32, -0.2]);
        let mut d = vec![0.0; out.len()];
        policy_gradient_loss(&out, &actions, &adv, &ret, 0.05, 0.5, &mut d);
        let loss_at = |o: &[f32]| {
            let mut s = vec![0.0; o.len()];
            policy_gradient_loss(o, &actions, &adv, &ret, 0.05, 0.5, &mut s)[0].1
        };
        check_gradient(&out, &d, 1e-3, loss_at);
    }
}
