//! The actor-critic network of Fig. 3: observation -> 512 -> 512 -> 512,
//! tanh, then one head of `1 + |A|` outputs: output 0 is the value V(s), the
//! rest are the logits of pi(a|s) (softmax gives the probabilities).
//!
//! Weights live in a candle `VarMap` (`hidden.{i}.weight`, `hidden.{i}.bias`,
//! `head.weight`, `head.bias`; weights are `out x in`, as in `candle_nn::Linear`)
//! and are saved as safetensors. `Module::forward` is the plain candle
//! forward pass (and the reference that the tests differentiate with candle's
//! autograd); training uses `forward_train` / `backward`, the same maths with
//! fused in-place kernels and no autograd graph.

use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::VarMap;
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::init::orthogonal;
use crate::kernels::{bias_act_block, column_sums, tanh_backward_block, with_slice};
use crate::parallel::{matmul, Operand};

/// The network's shape.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    /// Widths of the tanh hidden layers. Default `[512, 512, 512]` (Fig. 3).
    pub hidden: Vec<usize>,
    /// The value gets a network of its own, of the same widths (CleanRL's
    /// and SB3's PPO), instead of a row of the policy's head (Fig. 3: one
    /// trunk for both). Default false.
    pub separate_critic: bool,
    /// Outputs of an auxiliary head beside the policy's (`aux.weight`,
    /// `aux.bias`, on the policy's last hidden layer): one logit per target
    /// action, of the chance that its target is dirty. Trained by
    /// `TrainConfig::target_dirt_loss`, which sets it; never acted on.
    /// Default 0: no such head (and the field is not written).
    #[serde(skip_serializing_if = "is_zero")]
    pub target_dirt_head: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            hidden: vec![512, 512, 512],
            separate_critic: false,
            target_dirt_head: 0,
        }
    }
}

impl NetworkConfig {
    pub fn validate(&self) -> Result<()> {
        if self.hidden.is_empty() || self.hidden.iter().any(|&w| w == 0 || w > 1 << 16) {
            return Err(AgentError::config(
                "network.hidden",
                format!(
                    "needs one or more widths of 1 to 65536, got {:?}",
                    self.hidden
                ),
            ));
        }
        if self.target_dirt_head > MAX_TARGET_DIRT_HEAD {
            return Err(AgentError::config(
                "network.target_dirt_head",
                format!(
                    "needs 0 to {MAX_TARGET_DIRT_HEAD} outputs, got {}",
                    self.target_dirt_head
                ),
            ));
        }
        Ok(())
    }

    /// Number of parameters for this observation and action count.
    pub fn parameter_count(&self, obs_dim: usize, num_actions: usize) -> usize {
        self.checked_parameter_count(obs_dim, num_actions)
            .expect("a network that fits in memory has a countable size")
    }

    /// `parameter_count`, or None where the count overflows (sizes read
    /// from a file that nothing has checked yet).
    pub fn checked_parameter_count(&self, obs_dim: usize, num_actions: usize) -> Option<usize> {
        let mlp = |outputs: usize| {
            let mut n = 0usize;
            let mut prev = obs_dim;
            for &w in self.hidden.iter().chain(std::iter::once(&outputs)) {
                n = n.checked_add(prev.checked_mul(w)?.checked_add(w)?)?;
                prev = w;
            }
            Some(n)
        };
        let last = self.hidden.last().copied().unwrap_or(obs_dim);
        let aux = last.checked_add(1)?.checked_mul(self.target_dirt_head)?;
        let nets = if self.separate_critic {
            mlp(num_actions)?.checked_add(mlp(1)?)
        } else {
            mlp(num_actions.checked_add(1)?)
        };
        nets?.checked_add(aux)
    }
}

/// The most outputs `NetworkConfig::target_dirt_head` takes (one per
/// target rule, and there are far fewer).
pub const MAX_TARGET_DIRT_HEAD: usize = 64;

/// One dense layer: `y = x W^T + b`.
#[derive(Debug, Clone)]
struct Dense {
    w: Var,
    b: Var,
}

/// Activations kept by `forward_train` for `backward`: the input and the
/// output of every hidden layer (of the critic's too, when it has its own),
/// and the auxiliary head's logits (`NetworkConfig::target_dirt_head`).
pub struct Activations {
    hs: Vec<Tensor>,
    critic: Vec<Tensor>,
    aux: Option<Tensor>,
}

impl Activations {
    /// The target-dirt head's logits, `B x target_dirt_head` (none
    /// without that head).
    pub fn target_dirt_logits(&self) -> Option<&Tensor> {
        self.aux.as_ref()
    }
}

/// The actor-critic network.
pub struct ActorCritic {
    config: NetworkConfig,
    obs_dim: usize,
    num_actions: usize,
    varmap: VarMap,
    /// The policy's layers; without a critic of its own, the head's row 0
    /// is the value.
    layers: Vec<Dense>,
    /// The critic's own layers (`separate_critic`), else none.
    critic: Vec<Dense>,
    /// The target-dirt head (`NetworkConfig::target_dirt_head`), else none.
    aux: Option<Dense>,
    device: Device,
}

impl std::fmt::Debug for ActorCritic {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ActorCritic")
            .field("config", &self.config)
            .field("obs_dim", &self.obs_dim)
            .field("num_actions", &self.num_actions)
            .finish()
    }
}

impl ActorCritic {
    /// A new network with orthogonal weights (gain sqrt(2) on hidden layers,
    /// 0.01 on the logits rows of the head, 1 on its value row) and zero
    /// biases: CleanRL's and SB3's PPO initialisation.
    pub fn new<R: Rng + ?Sized>(
        config: &NetworkConfig,
        obs_dim: usize,
        num_actions: usize,
        rng: &mut R,
    ) -> Result<Self> {
        Self::build(config, obs_dim, num_actions, &mut |rows, cols, gain| {
            orthogonal(rows, cols, gain, rng)
        })
    }

    /// A network of zeros, for weights to be loaded into: a checkpoint's
    /// load skips the orthogonal init (its QR of every layer was a seventh
    /// of a study's time, thrown away at once).
    pub fn zeroed(config: &NetworkConfig, obs_dim: usize, num_actions: usize) -> Result<Self> {
        Self::build(config, obs_dim, num_actions, &mut |rows, cols, _| {
            vec![0.0; rows * cols]
        })
    }

    /// The network with each weight matrix from `weights(rows, cols, gain)`.
    fn build(
        config: &NetworkConfig,
        obs_dim: usize,
        num_actions: usize,
        weights: &mut dyn FnMut(usize, usize, f32) -> Vec<f32>,
    ) -> Result<Self> {
        config.validate()?;
        let device = Device::Cpu;
        let varmap = VarMap::new();
        let mut data = varmap.data().lock().expect("fresh VarMap");
        let (mut layers, prev) = Self::hidden(config, obs_dim, "", &mut data, &device, weights)?;
        // Head: row 0 is the value (gain 1) unless the critic has its own
        // network, then the logits (gain 0.01).
        let value_row = !config.separate_critic as usize;
        let mut w = weights(value_row, prev, 1.0);
        w.extend(weights(num_actions, prev, 0.01));
        let head_rows = num_actions + value_row;
        layers.push(Self::dense(&mut data, "head", w, head_rows, prev, &device)?);
        let mut critic = Vec::new();
        if config.separate_critic {
            let prev;
            (critic, prev) = Self::hidden(config, obs_dim, "critic.", &mut data, &device, weights)?;
            let w = weights(1, prev, 1.0);
            critic.push(Self::dense(&mut data, "critic.head", w, 1, prev, &device)?);
        }
        // Drawn last, so a network without it has the same weights.
        let aux = match config.target_dirt_head {
            0 => None,
            k => {
                let last = *config.hidden.last().expect("validated");
                let w = weights(k, last, 0.01);
                Some(Self::dense(&mut data, "aux", w, k, last, &device)?)
            }
        };
        drop(data);
        Ok(Self {
            config: config.clone(),
            obs_dim,
            num_actions,
            varmap,
            layers,
            critic,
            aux,
            device,
        })
    }

    /// The hidden layers `{prefix}hidden.{i}` (gain sqrt(2)) and the
    /// width of the last.
    fn hidden(
        config: &NetworkConfig,
        obs_dim: usize,
        prefix: &str,
        data: &mut std::collections::HashMap<String, Var>,
        device: &Device,
        weights: &mut dyn FnMut(usize, usize, f32) -> Vec<f32>,
    ) -> Result<(Vec<Dense>, usize)> {
        let mut layers = Vec::new();
        let mut prev = obs_dim;
        for (i, &width) in config.hidden.iter().enumerate() {
            let w = weights(width, prev, 2f32.sqrt());
            let name = format!("{prefix}hidden.{i}");
            layers.push(Self::dense(data, &name, w, width, prev, device)?);
            prev = width;
        }
        Ok((layers, prev))
    }

    fn dense(
        data: &mut std::collections::HashMap<String, Var>,
        name: &str,
        w: Vec<f32>,
        out: usize,
        inp: usize,
        device: &Device,
    ) -> Result<Dense> {
        let w = Var::from_vec(w, (out, inp), device)?;
        let b = Var::zeros(out, DType::F32, device)?;
        data.insert(format!("{name}.weight"), w.clone());
        data.insert(format!("{name}.bias"), b.clone());
        Ok(Dense { w, b })
    }

    /// Sets the head's logit biases (one per action; the value's stays).
    pub fn set_logit_bias(&self, bias: &[f32]) -> Result<()> {
        let head = self.layers.last().expect("a head");
        let mut b = vec![0.0f32; !self.config.separate_critic as usize];
        b.extend_from_slice(bias);
        let rows = b.len();
        head.b.set(&Tensor::from_vec(b, rows, &self.device)?)?;
        Ok(())
    }

    pub fn config(&self) -> &NetworkConfig {
        &self.config
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn num_actions(&self) -> usize {
        self.num_actions
    }
    pub fn device(&self) -> &Device {
        &self.device
    }
    pub fn varmap(&self) -> &VarMap {
        &self.varmap
    }

    /// The parameters in a fixed order: each layer's weight, then its bias,
    /// the policy's layers first, then the critic's own, then the
    /// target-dirt head's.
    pub fn parameters(&self) -> Vec<Var> {
        self.layers
            .iter()
            .chain(&self.critic)
            .chain(&self.aux)
            .flat_map(|l| [l.w.clone(), l.b.clone()])
            .collect()
    }

    /// Parameter names, in the order of `parameters`.
    pub fn parameter_names(&self) -> Vec<String> {
        let names = |prefix: &str, n: usize| {
            (0..n)
                .flat_map(|i| {
                    let base = if i + 1 == n {
                        format!("{prefix}head")
                    } else {
                        format!("{prefix}hidden.{i}")
                    };
                    [format!("{base}.weight"), format!("{base}.bias")]
                })
                .collect::<Vec<_>>()
        };
        let mut out = names("", self.layers.len());
        out.extend(names("critic.", self.critic.len()));
        if self.aux.is_some() {
            out.extend(["aux.weight".to_string(), "aux.bias".to_string()]);
        }
        out
    }

    /// How many of `parameters` are the policy's layers' (then the
    /// critic's own, if any).
    pub fn policy_parameter_count(&self) -> usize {
        2 * self.layers.len()
    }

    /// How many of `parameters` are the critic's own layers' (0 with one
    /// trunk); the target-dirt head's, if any, follow them.
    pub fn critic_parameter_count(&self) -> usize {
        2 * self.critic.len()
    }

    /// A tensor of `rows` observations of `obs_dim` floats.
    pub fn batch(&self, obs: &[f32], rows: usize) -> Result<Tensor> {
        Ok(Tensor::from_slice(obs, (rows, self.obs_dim), &self.device)?)
    }

    /// The forward pass with fused kernels, keeping activations for
    /// `backward`. Returns `B x (1 + |A|)`: `[:, 0]` the value, `[:, 1..]`
    /// the logits. Each product runs on [`crate::parallel`]'s threads, its
    /// bias and tanh applied block by block as it is made.
    pub fn forward_train(&self, x: &Tensor) -> Result<(Tensor, Activations)> {
        let (out, hs) = mlp_forward(&self.layers, x, &self.device)?;
        let aux = match &self.aux {
            Some(a) => Some(dense_forward(
                a,
                hs.last().expect("a head"),
                false,
                &self.device,
            )?),
            None => None,
        };
        if self.critic.is_empty() {
            let critic = vec![];
            return Ok((out, Activations { hs, critic, aux }));
        }
        let (value, critic) = mlp_forward(&self.critic, x, &self.device)?;
        let out = Tensor::cat(&[&value, &out], 1)?;
        Ok((out, Activations { hs, critic, aux }))
    }

    /// Gradients of the loss with respect to every parameter (in the order
    /// of `parameters`), given its gradient `d_out` (`B x (1 + |A|)`) with
    /// respect to the network's output and `d_aux` (`B x
    /// target_dirt_head`) with respect to the target-dirt head's (none:
    /// zero; ignored without that head).
    pub fn backward(
        &self,
        acts: &Activations,
        d_out: Tensor,
        d_aux: Option<Tensor>,
    ) -> Result<Vec<Tensor>> {
        if self.critic.is_empty() {
            return self.policy_backward(acts, d_out, d_aux);
        }
        let d_value = d_out.narrow(1, 0, 1)?.contiguous()?;
        let d_logits = d_out.narrow(1, 1, self.num_actions)?.contiguous()?;
        let mut grads = self.policy_backward(acts, d_logits, d_aux)?;
        let aux = grads.split_off(self.policy_parameter_count());
        grads.extend(mlp_backward(
            &self.critic,
            &acts.critic,
            d_value,
            &self.device,
        )?);
        grads.extend(aux);
        Ok(grads)
    }

    /// The policy trunk's gradients, then the target-dirt head's (if any),
    /// given `d_head` at the policy's head. The two heads read the same
    /// last hidden layer, so they go back as one head of both heads' rows.
    fn policy_backward(
        &self,
        acts: &Activations,
        d_head: Tensor,
        d_aux: Option<Tensor>,
    ) -> Result<Vec<Tensor>> {
        let Some(aux) = &self.aux else {
            return mlp_backward(&self.layers, &acts.hs, d_head, &self.device);
        };
        let (rows, k) = (d_head.dim(0)?, aux.b.dim(0)?);
        let d_aux = match d_aux {
            Some(d) => d,
            None => Tensor::zeros((rows, k), DType::F32, &self.device)?,
        };
        let (head, trunk) = self.layers.split_last().expect("a head");
        let mut layers = trunk.to_vec();
        layers.push(Dense {
            w: Var::from_tensor(&Tensor::cat(&[head.w.as_tensor(), aux.w.as_tensor()], 0)?)?,
            b: Var::from_tensor(&Tensor::cat(&[head.b.as_tensor(), aux.b.as_tensor()], 0)?)?,
        });
        let d = Tensor::cat(&[&d_head, &d_aux], 1)?;
        let mut grads = mlp_backward(&layers, &acts.hs, d, &self.device)?;
        let db = grads.pop().expect("a bias");
        let dw = grads.pop().expect("a weight");
        let own = head.b.dim(0)?;
        grads.push(dw.narrow(0, 0, own)?.contiguous()?);
        grads.push(db.narrow(0, 0, own)?.contiguous()?);
        grads.push(dw.narrow(0, own, k)?.contiguous()?);
        grads.push(db.narrow(0, own, k)?.contiguous()?);
        Ok(grads)
    }

    /// Saves the weights as safetensors.
    pub fn save(&self, path: &std::path::Path) -> Result<()> {
        self.varmap
            .save(path)
            .map_err(|e| AgentError::checkpoint(path, e.to_string()))
    }

    /// Loads weights saved by `save` into this network (same shape).
    pub fn load(&mut self, path: &std::path::Path) -> Result<()> {
        let tensors = candle_core::safetensors::load(path, &self.device)
            .map_err(|e| AgentError::checkpoint(path, format!("cannot read weights: {e}")))?;
        let params = self.parameters();
        for (name, var) in self.parameter_names().iter().zip(&params) {
            let t = tensors
                .get(name)
                .ok_or_else(|| AgentError::checkpoint(path, format!("no tensor `{name}`")))?;
            if t.dims() != var.dims() {
                return Err(AgentError::checkpoint(
                    path,
                    format!(
                        "`{name}` has shape {:?}, the network needs {:?}",
                        t.dims(),
                        var.dims()
                    ),
                ));
            }
            if t.dtype() != DType::F32 {
                return Err(AgentError::checkpoint(path, format!("`{name}` is not f32")));
            }
            var.set(t)?;
        }
        if tensors.len() != params.len() {
            return Err(AgentError::checkpoint(
                path,
                format!(
                    "{} tensors, the network has {}",
                    tensors.len(),
                    params.len()
                ),
            ));
        }
        Ok(())
    }

    /// All weights as one flat vector (for tests and checks).
    pub fn flat_parameters(&self) -> Result<Vec<f32>> {
        let mut out = Vec::new();
        for p in self.parameters() {
            out.extend(p.as_tensor().flatten_all()?.to_vec1::<f32>()?);
        }
        Ok(out)
    }
}

/// `layers` (tanh after all but the last) on `x` with the fused kernels;
/// returns the output and every layer's input.
fn mlp_forward(layers: &[Dense], x: &Tensor, device: &Device) -> Result<(Tensor, Vec<Tensor>)> {
    let mut hs = Vec::with_capacity(layers.len());
    let mut h = x.detach();
    let last = layers.len() - 1;
    for (i, l) in layers.iter().enumerate() {
        let z = dense_forward(l, &h, i < last, device)?;
        hs.push(h);
        h = z;
    }
    Ok((h, hs))
}

/// One layer on `h` with the fused kernels: `h W^T + b`, then tanh if `act`.
fn dense_forward(l: &Dense, h: &Tensor, act: bool, device: &Device) -> Result<Tensor> {
    let rows = h.dim(0)?;
    let (out, inp) = l.w.dims2()?;
    let z = with_slice(h, |hv| {
        with_slice(l.w.as_tensor(), |w| {
            with_slice(l.b.as_tensor(), |b| {
                let lhs = Operand::rows(hv, inp);
                matmul(
                    rows,
                    inp,
                    out,
                    lhs,
                    Operand::transposed(w, inp),
                    |z, r, c| bias_act_block(z, out, r.len(), &b[c], act),
                )
            })
        })
    })???;
    Ok(Tensor::from_vec(z, (rows, out), device)?)
}

/// The gradients of `layers`' weights and biases (weight, bias, layer by
/// layer) given `d_out`, the loss's gradient at their output, and the
/// inputs `hs` that [`mlp_forward`] kept.
fn mlp_backward(
    layers: &[Dense],
    hs: &[Tensor],
    d_out: Tensor,
    device: &Device,
) -> Result<Vec<Tensor>> {
    let n = layers.len();
    let rows = d_out.dim(0)?;
    let mut grads = vec![None; 2 * n];
    let mut d = d_out;
    for i in (0..n).rev() {
        let h_prev = &hs[i];
        let (out, inp) = layers[i].w.dims2()?;
        let (dw, db, dh) = with_slice(&d, |dv| {
            with_slice(h_prev, |hv| {
                // dW = d^T h_prev; db = column sums of d.
                let lhs = Operand::transposed(dv, out);
                let dw = matmul(out, rows, inp, lhs, Operand::rows(hv, inp), |_, _, _| {});
                let mut db = vec![0.0f32; out];
                column_sums(dv, &mut db);
                // dh = (d W) * (1 - h_prev^2), not needed below layer 0.
                let dh = (i > 0).then(|| {
                    with_slice(layers[i].w.as_tensor(), |w| {
                        let lhs = Operand::rows(dv, out);
                        matmul(rows, out, inp, lhs, Operand::rows(w, inp), |g, r, c| {
                            let at = r.start * inp + c.start;
                            tanh_backward_block(g, &hv[at..], inp, r.len(), c.len())
                        })
                    })
                });
                (dw, db, dh)
            })
        })??;
        grads[2 * i] = Some(Tensor::from_vec(dw, (out, inp), device)?);
        grads[2 * i + 1] = Some(Tensor::from_vec(db, out, device)?);
        if let Some(dh) = dh {
            d = Tensor::from_vec(dh?, (rows, inp), device)?;
        }
    }
    Ok(grads.into_iter().map(|g| g.expect("every layer")).collect())
}

/// The plain candle forward pass of `layers` (tanh after all but the last).
fn candle_forward(layers: &[Dense], x: &Tensor) -> candle_core::Result<Tensor> {
    let mut h = x.clone();
    let last = layers.len() - 1;
    for (i, l) in layers.iter().enumerate() {
        h = h
            .matmul(&l.w.as_tensor().t()?)?
            .broadcast_add(l.b.as_tensor())?;
        if i < last {
            h = h.tanh()?;
        }
    }
    Ok(h)
}

impl ActorCritic {
    /// The target-dirt head's logits by the plain candle ops, `B x
    /// target_dirt_head` (none without that head): the reference the
    /// tests differentiate, and a way to read what the head learned.
    pub fn forward_target_dirt(&self, x: &Tensor) -> candle_core::Result<Option<Tensor>> {
        let Some(aux) = &self.aux else {
            return Ok(None);
        };
        let (_, trunk) = self.layers.split_last().expect("a head");
        let mut h = x.clone();
        for l in trunk {
            h = h
                .matmul(&l.w.as_tensor().t()?)?
                .broadcast_add(l.b.as_tensor())?
                .tanh()?;
        }
        let z = h.matmul(&aux.w.as_tensor().t()?)?;
        Ok(Some(z.broadcast_add(aux.b.as_tensor())?))
    }
}

impl Module for ActorCritic {
    /// The plain candle forward pass, `B x (1 + |A|)`: `[:, 0]` the value,
    /// `[:, 1..]` the logits.
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let out = candle_forward(&self.layers, x)?;
        if self.critic.is_empty() {
            return Ok(out);
        }
        Tensor::cat(&[&candle_forward(&self.critic, x)?, &out], 1)
    }
}
