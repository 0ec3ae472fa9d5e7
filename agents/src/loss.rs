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

/// The target-dirt loss (`TrainConfig::target_dirt_loss`): the binary
/// cross-entropy of the auxiliary head's logits `z` against `truth` (1
/// dirty, 0 clean, below 0 no target: left out), over the entries that
/// have a target, times `coef`:
///
/// ```text
/// L = coef mean_{y >= 0} (softplus(z) - y z),   dL/dz = coef (sigmoid(z) - y) / n
/// ```
///
/// Writes dL/dz into `d` (0 where there is no target); returns the mean
/// cross-entropy (without `coef`; 0 when nothing has a target).
pub fn target_dirt_loss(z: &[f32], truth: &[f32], coef: f32, d: &mut [f32]) -> f64 {
    let n = truth.iter().filter(|&&y| y >= 0.0).count();
    if n == 0 {
        d.fill(0.0);
        return 0.0;
    }
    let scale = coef / n as f32;
    let mut sum = 0.0f64;
    for ((&z, &y), d) in z.iter().zip(truth).zip(d.iter_mut()) {
        if y < 0.0 {
            *d = 0.0;
            continue;
        }
        // softplus(z) without overflow: max(z, 0) + ln(1 + e^-|z|).
        let softplus = z.max(0.0) + (-z.abs()).exp().ln_1p();
        sum += (softplus - y * z) as f64;
        *d = scale * (1.0 / (1.0 + (-z).exp()) - y);
    }
    sum / n as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_dirt_loss_gradient_matches_finite_differences_and_skips_no_target() {
        let z = vec![0.3, -2.0, 1.5, 0.0, 4.0, -0.7];
        let truth = [1.0, 0.0, -1.0, 1.0, 0.0, -1.0];
        let mut d = vec![9.0; z.len()];
        let bce = target_dirt_loss(&z, &truth, 0.5, &mut d);
        assert_eq!((d[2], d[5]), (0.0, 0.0), "no target, no gradient");
        // By hand, entry 3: z = 0, y = 1: ln 2, and (0.5 - 1) * 0.5 / 4.
        assert!((d[3] + 0.0625).abs() < 1e-6, "{}", d[3]);
        let mean = |z: &[f32]| {
            let mut s = vec![0.0; z.len()];
            target_dirt_loss(z, &truth, 0.5, &mut s)
        };
        check_gradient(&z, &d, 1e-3, |z| 0.5 * mean(z));
        assert!((bce - mean(&z)).abs() < 1e-12 && bce > 0.0);
        let mut d = vec![1.0; 2];
        assert_eq!(
            target_dirt_loss(&[1.0, 2.0], &[-1.0, -1.0], 1.0, &mut d),
            0.0
        );
        assert_eq!(d, vec![0.0, 0.0]);
    }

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
