//! Robust aggregate statistics of RL results as rliable computes them
//! (Agarwal et al., "Deep RL at the Edge of the Statistical Precipice",
//! NeurIPS 2021): interquartile mean, mean, median and optimality gap over
//! all runs and tasks, each with a 95 % stratified bootstrap confidence
//! interval; the probability of improvement between two algorithms; and
//! performance profiles.
//!
//! Scores are a `runs x tasks` matrix per algorithm (here: seeds x maps).
//! A stratified bootstrap resamples the runs of each task with replacement,
//! keeping the number of runs per task, and recomputes the statistic; the
//! interval is the 2.5th and 97.5th percentile of the resampled statistic.

use rand::Rng;

/// Interquartile mean: the mean of the middle 50 % of the values (scipy's
/// `trim_mean(x, 0.25)`, as rliable uses).
pub fn iqm(values: &[f64]) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let cut = v.len() / 4; // scipy trims int(0.25 * n) from each end
    let mid = &v[cut..v.len() - cut];
    mid.iter().sum::<f64>() / mid.len() as f64
}

pub fn mean(values: &[f64]) -> f64 {
    let v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.iter().sum::<f64>() / v.len() as f64
}

/// (median, min, max, count) of ratios taken map by map, the spread a
/// scaling ratio is reported with; `None` without any.
pub fn ratio_spread(mut ratios: Vec<f64>) -> Option<(f64, f64, f64, usize)> {
    if ratios.is_empty() {
        return None;
    }
    ratios.sort_by(f64::total_cmp);
    let k = ratios.len();
    Some((median(&ratios), ratios[0], ratios[k - 1], k))
}

pub fn median(values: &[f64]) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Mean shortfall below `gamma` (rliable's optimality gap; lower is better).
pub fn optimality_gap(values: &[f64], gamma: f64) -> f64 {
    mean(
        &values
            .iter()
            .map(|&x| (gamma - x).max(0.0))
            .collect::<Vec<_>>(),
    )
}

/// The four aggregates of rliable, by name.
pub fn aggregate(name: &str, values: &[f64], gamma: f64) -> f64 {
    match name {
        "iqm" => iqm(values),
        "mean" => mean(values),
        "median" => median(values),
        "optimality_gap" => optimality_gap(values, gamma),
        _ => f64::NAN,
    }
}

/// One stratified bootstrap resample of a `runs x tasks` matrix, flattened.
#[allow(clippy::needless_range_loop)] // `t` indexes the column of each drawn row
fn resample<R: Rng + ?Sized>(scores: &[Vec<f64>], rng: &mut R, out: &mut Vec<f64>) {
    out.clear();
    let runs = scores.len();
    let tasks = scores.first().map_or(0, Vec::len);
    for t in 0..tasks {
        for _ in 0..runs {
            out.push(scores[rng.random_range(0..runs)][t]);
        }
    }
}

/// One stratified bootstrap resample of a `runs x tasks` matrix, flattened
/// (the runs of each task drawn with replacement).
pub fn resample_rows<R: Rng + ?Sized>(scores: &[Vec<f64>], rng: &mut R) -> Vec<f64> {
    let mut out = Vec::new();
    resample(scores, rng, &mut out);
    out
}

/// A point estimate and its 95 % stratified bootstrap interval.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Estimate {
    pub value: f64,
    pub lo: f64,
    pub hi: f64,
}

/// `stat` of all scores with a 95 % stratified bootstrap interval from
/// `reps` resamples.
pub fn bootstrap<R: Rng + ?Sized>(
    scores: &[Vec<f64>],
    stat: impl Fn(&[f64]) -> f64,
    reps: usize,
    rng: &mut R,
) -> Estimate {
    let all: Vec<f64> = scores.iter().flatten().copied().collect();
    let value = stat(&all);
    let mut buf = Vec::with_capacity(all.len());
    let mut stats: Vec<f64> = (0..reps)
        .map(|_| {
            resample(scores, rng, &mut buf);
            stat(&buf)
        })
        .filter(|v| !v.is_nan())
        .collect();
    let (lo, hi) = percentile_interval(&mut stats);
    Estimate { value, lo, hi }
}

/// The 2.5th and 97.5th percentiles of `v` (sorted in place).
pub fn percentile_interval(v: &mut [f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let at = |q: f64| {
        let pos = q * (v.len() - 1) as f64;
        let (i, f) = (pos.floor() as usize, pos - pos.floor());
        if i + 1 < v.len() {
            v[i] * (1.0 - f) + v[i + 1] * f
        } else {
            v[i]
        }
    };
    (at(0.025), at(0.975))
}

/// How runs of X fare against runs of Y: the shares of (run of X, run of
/// Y) pairs on a task that X wins, ties and loses, averaged over tasks,
/// so that P(X > Y) is `wins + ties / 2`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcomes {
    pub wins: f64,
    pub ties: f64,
    pub losses: f64,
}

pub fn outcomes(x: &[Vec<f64>], y: &[Vec<f64>]) -> Outcomes {
    let tasks = x.first().map_or(0, Vec::len);
    let pairs = (x.len() * y.len()) as f64;
    let (mut wins, mut ties, mut losses) = (0.0, 0.0, 0.0);
    for t in 0..tasks {
        let (w, d, l) = pair_counts(x, y, t);
        wins += w / pairs;
        ties += d / pairs;
        losses += l / pairs;
    }
    let n = tasks.max(1) as f64;
    Outcomes {
        wins: wins / n,
        ties: ties / n,
        losses: losses / n,
    }
}

/// Task `t`'s pairs that X wins, ties and loses (counts, as floats).
fn pair_counts(x: &[Vec<f64>], y: &[Vec<f64>], t: usize) -> (f64, f64, f64) {
    let (mut w, mut d, mut l) = (0.0, 0.0, 0.0);
    for xr in x {
        for yr in y {
            let (a, b) = (xr[t], yr[t]);
            if a > b {
                w += 1.0;
            } else if a == b {
                d += 1.0;
            } else {
                l += 1.0;
            }
        }
    }
    (w, d, l)
}

/// P(X > Y): the chance that a run of X beats a run of Y on a task, ties
/// counting half (the Mann-Whitney statistic), averaged over tasks.
pub fn probability_of_improvement(x: &[Vec<f64>], y: &[Vec<f64>]) -> f64 {
    let tasks = x.first().map_or(0, Vec::len);
    let mut total = 0.0;
    for t in 0..tasks {
        let (w, d, _) = pair_counts(x, y, t);
        total += (w + 0.5 * d) / (x.len() * y.len()) as f64;
    }
    total / tasks.max(1) as f64
}

/// P(X > Y) with a 95 % interval from resampling both sides' runs per task.
pub fn probability_of_improvement_ci<R: Rng + ?Sized>(
    x: &[Vec<f64>],
    y: &[Vec<f64>],
    reps: usize,
    rng: &mut R,
) -> Estimate {
    let value = probability_of_improvement(x, y);
    let tasks = x.first().map_or(0, Vec::len);
    let pick = |m: &[Vec<f64>], rng: &mut R| -> Vec<Vec<f64>> {
        let mut out = vec![vec![0.0; tasks]; m.len()];
        for t in 0..tasks {
            for row in out.iter_mut() {
                row[t] = m[rng.random_range(0..m.len())][t];
            }
        }
        out
    };
    let mut stats: Vec<f64> = (0..reps)
        .map(|_| {
            let (a, b) = (pick(x, rng), pick(y, rng));
            probability_of_improvement(&a, &b)
        })
        .collect();
    let (lo, hi) = percentile_interval(&mut stats);
    Estimate { value, lo, hi }
}

/// Performance profile: for each threshold tau, the share of all scores
/// above tau, with a 95 % stratified bootstrap band.
pub fn performance_profile<R: Rng + ?Sized>(
    scores: &[Vec<f64>],
    taus: &[f64],
    reps: usize,
    rng: &mut R,
) -> Vec<(f64, Estimate)> {
    taus.iter()
        .map(|&tau| {
            let stat =
                |v: &[f64]| v.iter().filter(|&&x| x > tau).count() as f64 / v.len().max(1) as f64;
            (tau, bootstrap(scores, stat, reps, rng))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn aggregates_by_hand() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 100.0];
        // trim 2 from each end: mean of 3, 4, 5, 6.
        assert_eq!(iqm(&v), 4.5);
        assert_eq!(median(&v), 4.5);
        assert_eq!(mean(&[1.0, 2.0, 6.0]), 3.0);
        assert_eq!(
            optimality_gap(&[0.5, 1.2, 0.9], 1.0),
            (0.5 + 0.0 + 0.1) / 3.0
        );
        let x = vec![vec![3.0], vec![1.0]];
        let y = vec![vec![2.0], vec![1.0]];
        // pairs: 3>2, 3>1, 1<2, 1=1 -> (1 + 1 + 0 + 0.5) / 4.
        assert_eq!(probability_of_improvement(&x, &y), 0.625);
        let o = outcomes(&x, &y);
        assert_eq!((o.wins, o.ties, o.losses), (0.5, 0.25, 0.25));
    }

    /// The 95 % interval of the IQM of a known distribution covers the
    /// true IQM at about the nominal rate.
    #[test]
    fn bootstrap_interval_covers_the_true_iqm_at_about_the_nominal_rate() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        // Uniform(0, 1): the true IQM is 0.5.
        let trials = 300;
        let mut covered = 0;
        for _ in 0..trials {
            let scores: Vec<Vec<f64>> = (0..10)
                .map(|_| (0..5).map(|_| rng.random::<f64>()).collect())
                .collect();
            let e = bootstrap(&scores, iqm, 1000, &mut rng);
            if e.lo <= 0.5 && 0.5 <= e.hi {
                covered += 1;
            }
        }
        let rate = covered as f64 / trials as f64;
        assert!((0.89..=0.99).contains(&rate), "coverage {rate}");
    }
}
