//! Dirt hot spots from sampled scores (the paper's Fig. 12): a
//! score-weighted Gaussian kernel-density estimate over the map,
//!
//!   f(x) = sum_i s_i K_h(x - x_i) / sum_i s_i,
//!   K_h(d) = exp(-|d|^2 / (2 h^2)) / (2 pi h^2),
//!
//! where x_i are the sampled locations (metres, map frame) and s_i their
//! audit scores: a density of dirt (it integrates to 1), high where dirty
//! samples gather. Samples that scored 0 carry no weight; with no dirt
//! found the estimate is zero everywhere.

use std::f64::consts::PI;

/// One sample: location (x, y) in metres and its audit score.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredPoint {
    pub x: f64,
    pub y: f64,
    pub score: f64,
}

/// Every scored waypoint of `trials`, at its location.
pub fn scored_points<'a>(
    trials: impl IntoIterator<Item = &'a auditrl_env::Trial>,
) -> Vec<ScoredPoint> {
    trials
        .into_iter()
        .flat_map(|t| t.waypoints.iter())
        .filter_map(|w| {
            w.score.map(|s| ScoredPoint {
                x: w.location.0 as f64,
                y: w.location.1 as f64,
                score: s as f64,
            })
        })
        .collect()
}

/// The estimate at (x, y) with bandwidth `h` metres.
pub fn dirt_density(points: &[ScoredPoint], h: f64, x: f64, y: f64) -> f64 {
    let total: f64 = points.iter().map(|p| p.score.max(0.0)).sum();
    if total <= 0.0 || h <= 0.0 {
        return 0.0;
    }
    let norm = 1.0 / (2.0 * PI * h * h);
    points
        .iter()
        .map(|p| {
            let d2 = (x - p.x).powi(2) + (y - p.y).powi(2);
            p.score.max(0.0) * norm * (-d2 / (2.0 * h * h)).exp()
        })
        .sum::<f64>()
        / total
}

/// The estimate on a `nx x ny` grid of points covering [0, w] x [0, h_m]
/// at the centres of its squares, row 0 at the bottom.
pub fn density_grid(
    points: &[ScoredPoint],
    bandwidth: f64,
    (w, h_m): (f64, f64),
    (nx, ny): (usize, usize),
) -> Vec<f64> {
    let mut out = Vec::with_capacity(nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            let x = (i as f64 + 0.5) * w / nx as f64;
            let y = (j as f64 + 0.5) * h_m / ny as f64;
            out.push(dirt_density(points, bandwidth, x, y));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_point_is_a_normalised_gaussian() {
        let p = [ScoredPoint {
            x: 2.0,
            y: 3.0,
            score: 0.7,
        }];
        let h = 0.5;
        let peak = dirt_density(&p, h, 2.0, 3.0);
        assert!((peak - 1.0 / (2.0 * PI * h * h)).abs() < 1e-12);
        // One bandwidth away: exp(-1/2) of the peak, in every direction.
        for (dx, dy) in [(h, 0.0), (0.0, -h), (-h, 0.0)] {
            let v = dirt_density(&p, h, 2.0 + dx, 3.0 + dy);
            assert!((v / peak - (-0.5f64).exp()).abs() < 1e-12);
        }
        // It integrates to 1 (numerically, over a wide square).
        let n = 200;
        let g = density_grid(&p, h, (10.0, 10.0), (n, n));
        let cell = (10.0 / n as f64).powi(2);
        assert!((g.iter().sum::<f64>() * cell - 1.0).abs() < 1e-3);
    }

    #[test]
    fn weights_follow_the_scores_and_clean_samples_count_for_nothing() {
        let p = [
            ScoredPoint {
                x: 0.0,
                y: 0.0,
                score: 0.9,
            },
            ScoredPoint {
                x: 4.0,
                y: 0.0,
                score: 0.3,
            },
            ScoredPoint {
                x: 2.0,
                y: 5.0,
                score: 0.0,
            },
        ];
        let h = 0.5;
        let a = dirt_density(&p, h, 0.0, 0.0);
        let b = dirt_density(&p, h, 4.0, 0.0);
        assert!((a / b - 3.0).abs() < 1e-6, "{a} {b}");
        assert!(dirt_density(&p, h, 2.0, 5.0) < 1e-12);
        let clean = [ScoredPoint {
            x: 1.0,
            y: 1.0,
            score: 0.0,
        }];
        assert_eq!(dirt_density(&clean, h, 1.0, 1.0), 0.0);
    }
}
