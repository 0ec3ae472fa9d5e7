//! Adam with global gradient-norm clipping, fused into one pass per
//! parameter, with its state (moments, step count) exposed so that a
//! checkpoint can save it and a resumed run continue exactly.
//!
//! candle-nn's `AdamW` keeps its moments private (so they cannot be saved),
//! makes about ten tensor passes per parameter, and has no gradient clipping.

use std::cell::RefCell;

use candle_core::{Tensor, Var};
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::kernels::{simd_fn, sum_of_squares, with_slice, zip_mut};
use crate::parallel::{chunked_sum, zip4_chunks};

/// Adam's settings (Kingma & Ba 2015).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdamConfig {
    pub beta1: f64,
    pub beta2: f64,
    /// 1e-5, as CleanRL's and SB3's PPO (PyTorch's default is 1e-8).
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-5,
        }
    }
}

/// Adam's state for a list of parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    pub config: AdamConfig,
    /// Steps taken.
    pub t: u64,
    /// First and second moments, one vector per parameter.
    pub m: Vec<Vec<f32>>,
    pub v: Vec<Vec<f32>>,
}

/// The global L2 norm of a list of gradients.
pub fn global_norm(grads: &[Tensor]) -> Result<f64> {
    let mut sum = 0.0f64;
    for g in grads {
        // In fixed chunks summed in order: the same sum on any thread count.
        sum += with_slice(g, |x| chunked_sum(x, sum_of_squares))?;
    }
    Ok(sum.sqrt())
}

/// The factor that scales gradients of norm `norm` down to `max_norm`
/// (PyTorch's `clip_grad_norm_`: `max_norm / (norm + 1e-6)`, at most 1).
pub fn clip_scale(norm: f64, max_norm: Option<f64>) -> f64 {
    match max_norm {
        Some(max) if norm > max => max / (norm + 1e-6),
        _ => 1.0,
    }
}

impl Adam {
    pub fn new(params: &[Var], config: AdamConfig) -> Self {
        let sizes: Vec<usize> = params.iter().map(|p| p.elem_count()).collect();
        Self {
            config,
            t: 0,
            m: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            v: sizes.iter().map(|&n| vec![0.0; n]).collect(),
        }
    }

    /// One Adam step at learning rate `lr` on gradients scaled by
    /// `grad_scale` (the clipping factor), in place on the parameters.
    pub fn step(
        &mut self,
        params: &[Var],
        grads: &[Tensor],
        lr: f64,
        grad_scale: f64,
    ) -> Result<()> {
        if params.len() != grads.len() || params.len() != self.m.len() {
            return Err(AgentError::config(
                "optimizer",
                format!(
                    "{} parameters, {} gradients, state for {}",
                    params.len(),
                    grads.len(),
                    self.m.len()
                ),
            ));
        }
        self.t += 1;
        let (b1, b2) = (self.config.beta1, self.config.beta2);
        let bc1 = 1.0 - b1.powi(self.t as i32);
        let bc2 = 1.0 - b2.powi(self.t as i32);
        // PyTorch's form: p -= lr / bc1 * m / (sqrt(v) / sqrt(bc2) + eps).
        let step_size = (lr / bc1) as f32;
        let inv_sqrt_bc2 = (1.0 / bc2.sqrt()) as f32;
        let (b1, b2, eps, gs) = (
            b1 as f32,
            b2 as f32,
            self.config.eps as f32,
            grad_scale as f32,
        );
        for ((p, g), (m, v)) in params
            .iter()
            .zip(grads)
            .zip(self.m.iter_mut().zip(self.v.iter_mut()))
        {
            let state = RefCell::new((m, v));
            let k = AdamStep {
                b1,
                b2,
                eps,
                grad_scale: gs,
                step_size,
                inv_sqrt_bc2,
            };
            zip_mut("adam", p.as_tensor(), g, |w, g| {
                let mut st = state.borrow_mut();
                let (m, v) = &mut *st;
                zip4_chunks(w, g, m, v, |w, g, m, v| adam_kernel(&k, w, g, m, v));
            })?;
        }
        Ok(())
    }
}

/// The constants of one Adam step.
struct AdamStep {
    b1: f32,
    b2: f32,
    eps: f32,
    grad_scale: f32,
    step_size: f32,
    inv_sqrt_bc2: f32,
}

simd_fn! {
    fn adam_kernel(k: &AdamStep, w: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        let n = w.len().min(g.len()).min(m.len()).min(v.len());
        let (w, g, m, v) = (&mut w[..n], &g[..n], &mut m[..n], &mut v[..n]);
        for (((w, &g), m), v) in w.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            let gi = g * k.grad_scale;
            let mi = k.b1 * *m + (1.0 - k.b1) * gi;
            let vi = k.b2 * *v + (1.0 - k.b2) * gi * gi;
            *m = mi;
            *v = vi;
            *w -= k.step_size * mi / (vi.sqrt() * k.inv_sqrt_bc2 + k.eps);
        }
    }
}
