//! The shared part of every gradient step: forward, the algorithm's loss
//! gradient with respect to the network's outputs, backward, global
//! gradient-norm clipping and Adam. An algorithm supplies only the loss.

use candle_core::{Tensor, Var};

use crate::distribution::mask_logits;
use crate::error::{AgentError, Result};
use crate::kernels::with_slice;
use crate::loss::target_dirt_loss;
use crate::network::{Activations, ActorCritic};
use crate::optim::{clip_scale, global_norm, Adam, AdamConfig};

/// The network and its optimiser.
pub struct Learner {
    pub net: ActorCritic,
    pub adam: Adam,
    params: Vec<Var>,
    /// Global gradient-norm clip; `None` for no clipping.
    pub max_grad_norm: Option<f64>,
    /// The weight of the target-dirt loss (`TrainConfig::target_dirt_loss`;
    /// 0: none).
    pub target_dirt_loss: f32,
}

/// The rows of one gradient step: `len` observations, their action masks
/// (`len x |A|`; empty: nothing masked) and their target truth (`len x
/// target_dirt_head`, `EnvCore::target_truth`; empty: no target-dirt
/// loss).
#[derive(Debug, Clone, Copy)]
pub struct Rows<'a> {
    pub obs: &'a [f32],
    pub masks: &'a [bool],
    pub target_truth: &'a [f32],
    pub len: usize,
}

impl<'a> Rows<'a> {
    /// Rows without target truth.
    pub fn new(obs: &'a [f32], masks: &'a [bool], len: usize) -> Self {
        Self {
            obs,
            masks,
            target_truth: &[],
            len,
        }
    }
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
            target_dirt_loss: 0.0,
        }
    }

    pub fn params(&self) -> &[Var] {
        &self.params
    }

    /// One gradient step on `rows`. `loss` gets the network's
    /// outputs (`rows x (1 + |A|)`, row-major: value, then logits, the
    /// logits of actions `mask` forbids set to `MASKED_LOGIT`) and
    /// writes the gradient of the loss with respect to them into its second
    /// argument (zeroed); it returns the loss's report. Returns the report
    /// and the gradient norm before clipping. A non-finite loss or gradient
    /// is an error, and the weights are left as they were.
    ///
    /// A masked action (`rows.masks`) has probability 0 in every
    /// algorithm's loss and its logit's gradient is 0, whatever the loss
    /// writes there; the target-dirt loss, where the network has that head
    /// and `rows` their truth, is added to the algorithm's (reported as
    /// `target_dirt_loss`, its mean cross-entropy). Both live here, once,
    /// not in each algorithm.
    pub fn gradient_step<F>(
        &mut self,
        rows: Rows<'_>,
        lr: f64,
        loss: F,
    ) -> Result<(LossReport, f64)>
    where
        F: FnOnce(&[f32], &mut [f32]) -> LossReport,
    {
        let x = self.net.batch(rows.obs, rows.len)?;
        let (out, acts) = self.net.forward_train(&x)?;
        let width = self.net.num_actions() + 1;
        let mut d_out = vec![0.0f32; rows.len * width];
        let mut report = masked_loss(&out, rows.masks, width, &mut d_out, loss)?;
        let d_aux = self.target_dirt_gradient(&acts, rows, &mut report)?;
        if let Some((name, v)) = report.iter().find(|(_, v)| !v.is_finite()) {
            return Err(AgentError::NonFinite(format!("{name} is {v}")));
        }
        let d_out = Tensor::from_vec(d_out, (rows.len, width), self.net.device())?;
        let grads = self.net.backward(&acts, d_out, d_aux)?;
        let norm = global_norm(&grads)?;
        if !norm.is_finite() {
            return Err(AgentError::NonFinite(format!("gradient norm is {norm}")));
        }
        let scale = clip_scale(norm, self.max_grad_norm);
        self.adam.step(&self.params, &grads, lr, scale)?;
        Ok((report, norm))
    }

    /// The target-dirt loss's gradient at the auxiliary head, its mean
    /// cross-entropy pushed onto `report`; none without that head, its
    /// weight or `rows`' truth.
    fn target_dirt_gradient(
        &self,
        acts: &Activations,
        rows: Rows<'_>,
        report: &mut LossReport,
    ) -> Result<Option<Tensor>> {
        let Some(z) = acts.target_dirt_logits() else {
            return Ok(None);
        };
        if self.target_dirt_loss == 0.0 || rows.target_truth.is_empty() {
            return Ok(None);
        }
        let k = self.net.config().target_dirt_head;
        let mut d = vec![0.0f32; rows.len * k];
        let truth = &rows.target_truth[..rows.len * k];
        let bce = with_slice(z, |z| {
            target_dirt_loss(z, truth, self.target_dirt_loss, &mut d)
        })?;
        report.push(("target_dirt_loss", bce));
        Ok(Some(Tensor::from_vec(d, (rows.len, k), self.net.device())?))
    }

    /// The network's outputs for `rows` observations (no gradient).
    pub fn outputs(&self, obs: &[f32], rows: usize) -> Result<Vec<f32>> {
        let x = self.net.batch(obs, rows)?;
        let (out, _) = self.net.forward_train(&x)?;
        Ok(with_slice(&out, |o| o.to_vec())?)
    }
}

/// The algorithm's `loss` on the network's outputs `out` (`width` =
/// 1 + |A| a row), with the logits of the actions `masks` forbids set to
/// `MASKED_LOGIT` and their gradient zeroed.
fn masked_loss<F>(
    out: &Tensor,
    masks: &[bool],
    width: usize,
    d_out: &mut [f32],
    loss: F,
) -> Result<LossReport>
where
    F: FnOnce(&[f32], &mut [f32]) -> LossReport,
{
    // A mask that allows everything (every rollout of an env without
    // `mask_actions`) is no mask: the outputs go to the loss uncopied.
    if !masks.contains(&false) {
        return Ok(with_slice(out, |o| loss(o, d_out))?);
    }
    let na = width - 1;
    let mut o = with_slice(out, |o| o.to_vec())?;
    for (r, row) in o.chunks_exact_mut(width).enumerate() {
        mask_logits(&mut row[1..], &masks[r * na..(r + 1) * na]);
    }
    let report = loss(&o, d_out);
    for (i, _) in masks.iter().enumerate().filter(|(_, &ok)| !ok) {
        d_out[(i / na) * width + 1 + i % na] = 0.0;
    }
    Ok(report)
}
