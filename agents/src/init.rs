//! Orthogonal initialisation (Saxe et al. 2014), as CleanRL and SB3 use for
//! PPO: candle has none, so the QR decomposition comes from nalgebra.

use nalgebra::DMatrix;
use rand::Rng;

/// A `rows x cols` matrix, row-major, with orthonormal rows (if rows <= cols)
/// or columns (otherwise), scaled by `gain`. Q of the QR of a Gaussian
/// matrix, with signs fixed by R's diagonal so that the draw is uniform
/// (Haar) over orthogonal matrices, as in `torch.nn.init.orthogonal_`.
pub fn orthogonal<R: Rng + ?Sized>(rows: usize, cols: usize, gain: f32, rng: &mut R) -> Vec<f32> {
    let (tall, short) = (rows.max(cols), rows.min(cols));
    let g = DMatrix::<f64>::from_fn(tall, short, |_, _| {
        auditrl_env::sensor::standard_normal(rng) as f64
    });
    let qr = g.qr();
    let mut q = qr.q(); // tall x short, orthonormal columns
    let r = qr.r();
    for j in 0..short {
        if r[(j, j)] < 0.0 {
            q.column_mut(j).neg_mut();
        }
    }
    let mut out = vec![0.0f32; rows * cols];
    for i in 0..rows {
        for j in 0..cols {
            // rows >= cols: W = Q; rows < cols: W = Q^T.
            let v = if rows >= cols { q[(i, j)] } else { q[(j, i)] };
            out[i * cols + j] = gain * v as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn gram(w: &[f32], rows: usize, cols: usize, by_rows: bool) -> Vec<f64> {
        let n = if by_rows { rows } else { cols };
        let mut g = vec![0.0; n * n];
        for a in 0..n {
            for b in 0..n {
                let mut s = 0.0f64;
                for k in 0..if by_rows { cols } else { rows } {
                    let (x, y) = if by_rows {
                        (w[a * cols + k], w[b * cols + k])
                    } else {
                        (w[k * cols + a], w[k * cols + b])
                    };
                    s += x as f64 * y as f64;
                }
                g[a * n + b] = s;
            }
        }
        g
    }

    #[test]
    fn orthogonal_rows_or_columns_with_gain() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        for (rows, cols, gain) in [
            (64, 100, 2f32.sqrt()),
            (100, 64, 1.0),
            (9, 512, 0.01),
            (32, 32, 1.0),
        ] {
            let w = orthogonal(rows, cols, gain, &mut rng);
            let by_rows = rows <= cols;
            let g = gram(&w, rows, cols, by_rows);
            let n = rows.min(cols);
            let g2 = (gain as f64) * (gain as f64);
            for a in 0..n {
                for b in 0..n {
                    let want = if a == b { g2 } else { 0.0 };
                    assert!(
                        (g[a * n + b] - want).abs() < 1e-5 * g2.max(1.0),
                        "{rows}x{cols} ({a},{b}) {}",
                        g[a * n + b]
                    );
                }
            }
        }
    }

    #[test]
    fn same_seed_same_matrix() {
        let a = orthogonal(8, 5, 1.0, &mut rand_chacha::ChaCha8Rng::seed_from_u64(3));
        let b = orthogonal(8, 5, 1.0, &mut rand_chacha::ChaCha8Rng::seed_from_u64(3));
        assert_eq!(a, b);
    }
}
