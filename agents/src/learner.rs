//! The shared part of every gradient step: forward, the algorithm's loss
//! gradient with respect to the network's outputs, backward, global
//! gradient-norm clipping and Adam. An algorithm supplies only the loss.

use candle_core::{Tensor, Var};

use crate::distribution::mask_logits;
use crate::error::{AgentError, Result};
use crate::kernels::with_slice;
use crate::network::ActorCritic;
use crate::optim::{clip_scale, global_norm, Adam, AdamConfig};

/// The network and its optimiser.
pub struct Learner {
    pub net: ActorCritic,
    pub adam: Adam,
    params: Vec<Var>,
    /// Global gradient-norm clip; `None` for no clipping.
    pub max_grad_norm: Option<f64>,
}

/// What a loss reports of itself; the algorithm decides what the fields mean
/// (PPO: clipped surrogate, value loss, entropy, KL, clip fraction).
pub type LossReport = Vec<(&'static str, f64)>;

impl Learner {
    pub fn new(net: ActorCritic, adam: AdamConfig, max_grad_norm: Option<f64>) -> Self {
        let params = net.parameters();
        Self {
            adam: Adam::new(&params, adam),
            params,
            net,
            max_grad_norm,
        }
    }

    pub fn params(&self) -> &[Var] {
        &self.params
    }

    /// One gradient step on `rows` observations. `loss` gets the network's
    /// outputs (`rows x (1 + |A|)`, row-major: value, then logits, the
    /// logits of actions `mask` forbids set to `MASKED_LOGIT`) and
    /// writes the gradient of the loss with respect to them into its second
    /// argument (zeroed); it returns the loss's report. Returns the report
    /// and the gradient norm before clipping. A non-finite loss or gradient
    /// is an error, and the weights are left as they were.
    ///
    /// `mask` is `rows x |A|` (empty: nothing masked). A masked action has
    /// probability 0 in every algorithm's loss and its logit's gradient is
    /// 0, whatever the loss writes there: masking lives here, once, not in
    /// each algorithm.
    pub fn gradient_step<F>(
        &mut self,
        obs: &[f32],
        mask: &[bool],
        rows: usize,
        lr: f64,
        loss: F,
    ) -> Result<(LossReport, f64)>
    where
        F: FnOnce(&[f32], &mut [f32]) -> LossReport,
    {
        let x = self.net.batch(obs, rows)?;
        let (out, acts) = self.net.forward_train(&x)?;
        let width = self.net.num_actions() + 1;
        let mut d_out = vec![0.0f32; rows * width];
        let na = width - 1;
        // A mask that allows everything (every rollout of an env without
        // `mask_actions`) is no mask: the outputs go to the loss uncopied.
        let report = if !mask.contains(&false) {
            with_slice(&out, |o| loss(o, &mut d_out))?
        } else {
            let mut o = with_slice(&out, |o| o.to_vec())?;
            for r in 0..rows {
                mask_logits(
                    &mut o[r * width + 1..(r + 1) * width],
                    &mask[r * na..(r + 1) * na],
                );
            }
            let report = loss(&o, &mut d_out);
            for (i, _) in mask.iter().enumerate().filter(|(_, &ok)| !ok) {
                d_out[(i / na) * width + 1 + i % na] = 0.0;
            }
            report
        };
        if let Some((name, v)) = report.iter().find(|(_, v)| !v.is_finite()) {
            return Err(AgentError::NonFinite(format!("{name} is {v}")));
        }
        let d_out = Tensor::from_vec(d_out, (rows, width), self.net.device())?;
        let grads = self.net.backward(&acts, d_out)?;
        let norm = global_norm(&grads)?;
        if !norm.is_finite() {
            return Err(AgentError::NonFinite(format!("gradient norm is {norm}")));
        }
        let scale = clip_scale(norm, self.max_grad_norm);
        self.adam.step(&self.params, &grads, lr, scale)?;
        Ok((report, norm))
    }

    /// The network's outputs for `rows` observations (no gradient).
    pub fn outputs(&self, obs: &[f32], rows: usize) -> Result<Vec<f32>> {
        let x = self.net.batch(obs, rows)?;
        let (out, _) = self.net.forward_train(&x)?;
        Ok(with_slice(&out, |o| o.to_vec())?)
    }
}
