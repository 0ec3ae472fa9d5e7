//! The categorical policy pi(a|s) = softmax(logits), row by row.

use rand::Rng;

/// The logit a masked action gets: far enough below any real logit that
/// its probability is exactly 0 in f32, finite so that `p * log p` is 0 and
/// not NaN in entropies and KLs.
pub const MASKED_LOGIT: f32 = -1.0e9;

/// Sets the logits of the actions `mask` forbids (false) to
/// [`MASKED_LOGIT`]. An empty mask forbids nothing. Because the value is
/// replaced, not shifted, a loss's gradient never reaches a masked logit.
#[inline]
pub fn mask_logits(logits: &mut [f32], mask: &[bool]) {
    for (l, &ok) in logits.iter_mut().zip(mask) {
        if !ok {
            *l = MASKED_LOGIT;
        }
    }
}

/// Log-probabilities of one row of logits, written into `out`.
#[inline]
pub fn log_softmax(logits: &[f32], out: &mut [f32]) {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0f32;
    for &l in logits {
        sum += (l - max).exp();
    }
    let lse = max + sum.ln();
    for (o, &l) in out.iter_mut().zip(logits) {
        *o = l - lse;
    }
}

/// Entropy of a distribution given its log-probabilities.
#[inline]
pub fn entropy(logp: &[f32]) -> f32 {
    -logp.iter().map(|&lp| lp.exp() * lp).sum::<f32>()
}

/// Draws an action from log-probabilities (inverse CDF on one uniform).
#[inline]
pub fn sample<R: Rng + ?Sized>(logp: &[f32], rng: &mut R) -> usize {
    let u: f32 = rng.random();
    let mut acc = 0.0;
    for (a, &lp) in logp.iter().enumerate() {
        acc += lp.exp();
        if u < acc {
            return a;
        }
    }
    // Rounding left the sum just under 1: the last action with mass.
    logp.iter().rposition(|&lp| lp.exp() > 0.0).unwrap_or(0)
}

/// The most probable action (the paper's Algorithm 2: `a <- max(action_array)`);
/// ties go to the lowest index.
#[inline]
pub fn argmax(values: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate() {
        if v > values[best] {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn log_softmax_entropy_and_sampling() {
        let mut lp = [0.0; 3];
        log_softmax(&[1.0, 2.0, 3.0], &mut lp);
        let p: Vec<f32> = lp.iter().map(|v| v.exp()).collect();
        let z = 1f32.exp() + 2f32.exp() + 3f32.exp();
        assert!((p[2] - 3f32.exp() / z).abs() < 1e-6);
        assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        let h = entropy(&lp);
        let want: f32 = -p.iter().map(|&q| q * q.ln()).sum::<f32>();
        assert!((h - want).abs() < 1e-6);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let mut counts = [0usize; 3];
        for _ in 0..30_000 {
            counts[sample(&lp, &mut rng)] += 1;
        }
        for a in 0..3 {
            let f = counts[a] as f32 / 30_000.0;
            assert!((f - p[a]).abs() < 0.01, "{a}: {f} vs {}", p[a]);
        }
        assert_eq!(argmax(&[0.1, 0.5, 0.5, 0.2]), 1);
        // Large logits do not overflow.
        log_softmax(&[1000.0, 0.0], &mut lp[..2]);
        assert!(lp[0].abs() < 1e-6 && lp[1] < -999.0);
    }

    #[test]
    fn masked_actions_have_zero_probability_and_are_never_drawn() {
        let mut logits = [0.5, 3.0, -1.0, 2.0];
        mask_logits(&mut logits, &[true, false, true, false]);
        let mut lp = [0.0; 4];
        log_softmax(&logits, &mut lp);
        assert_eq!(lp[1].exp(), 0.0);
        assert_eq!(lp[3].exp(), 0.0);
        let p: f32 = lp.iter().map(|v| v.exp()).sum();
        assert!((p - 1.0).abs() < 1e-6);
        // The entropy is the two allowed actions' and finite.
        let h = entropy(&lp);
        assert!(h.is_finite() && h < 2f32.ln() + 1e-6, "{h}");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..10_000 {
            let a = sample(&lp, &mut rng);
            assert!(a == 0 || a == 2, "drew masked action {a}");
        }
        assert_eq!(argmax(&lp), 0);
    }
}
