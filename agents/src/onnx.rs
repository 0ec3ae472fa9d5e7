//! The actor-critic as an ONNX model, for ONNX Runtime inside a robot's
//! own node (C++, Python): observation in, logits and value out.
//!
//! The graph: `obs [N, obs_dim]` -> per hidden layer `Gemm(transB=1)` and
//! `Tanh` -> the head's `Gemm` -> `Slice` into `value [N, 1]` (output 0 of
//! the head) and `logits [N, |A|]` (the rest), opset 13; with a critic of
//! its own (`NetworkConfig::separate_critic`) two such chains from `obs`,
//! the policy's head giving `logits` and the critic's `value`. The model's
//! metadata records what a caller needs to build the observation and read
//! the action (observation layout, action set, map size, masking).
//!
//! Written with [`crate::protobuf`] over `onnx.proto`'s field numbers
//! (ModelProto, GraphProto, NodeProto, TensorProto, ValueInfoProto).

use crate::error::Result;
use crate::kernels::with_slice;
use crate::network::ActorCritic;
use crate::protobuf::Msg;

/// The ONNX IR version written (ONNX 1.8+ readers).
const IR_VERSION: u64 = 7;
/// The operator set: Gemm, Tanh and Slice as of opset 13.
const OPSET: u64 = 13;
/// TensorProto.DataType.
const FLOAT: u64 = 1;
const INT64: u64 = 7;

/// A float tensor initializer (TensorProto: dims 1, data_type 2, name 8,
/// raw_data 9, little-endian).
fn float_tensor(name: &str, dims: &[usize], data: &[f32]) -> Msg {
    let mut t = Msg::default();
    for &d in dims {
        t = t.int(1, d as u64);
    }
    let raw: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    t.int(2, FLOAT).str(8, name).bytes(9, &raw)
}

/// A 1-d int64 tensor initializer.
fn int_tensor(name: &str, data: &[i64]) -> Msg {
    let raw: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    Msg::default()
        .int(1, data.len() as u64)
        .int(2, INT64)
        .str(8, name)
        .bytes(9, &raw)
}

/// NodeProto: inputs 1, outputs 2, name 3, op_type 4, attributes 5.
fn node(op: &str, name: &str, inputs: &[&str], outputs: &[&str], attrs: Vec<Msg>) -> Msg {
    let mut n = Msg::default();
    for i in inputs {
        n = n.str(1, i);
    }
    for o in outputs {
        n = n.str(2, o);
    }
    n = n.str(3, name).str(4, op);
    for a in attrs {
        n = n.msg(5, a);
    }
    n
}

/// An INT attribute (AttributeProto: name 1, i 3, type 20 = INT 2).
fn int_attr(name: &str, v: u64) -> Msg {
    Msg::default().str(1, name).int(3, v).int(20, 2)
}

/// ValueInfoProto of a float tensor `[N, width]`, N symbolic.
fn value_info(name: &str, width: usize) -> Msg {
    let batch = Msg::default().str(2, "N");
    let feat = Msg::default().int(1, width as u64);
    let shape = Msg::default().msg(1, batch).msg(1, feat);
    let tensor = Msg::default().int(1, FLOAT).msg(2, shape);
    let ty = Msg::default().msg(1, tensor);
    Msg::default().str(1, name).msg(2, ty)
}

/// The ONNX model of `net`, with `metadata` as its metadata properties.
pub fn export(net: &ActorCritic, metadata: &[(String, String)]) -> Result<Vec<u8>> {
    let params = net.parameters();
    // The target-dirt head, if any, is a training signal: not exported.
    let (policy, rest) = params.split_at(net.policy_parameter_count());
    let critic = &rest[..net.critic_parameter_count()];
    let mut graph = Msg::default();
    if critic.is_empty() {
        // One trunk: its head's output 0 is the value, the rest the logits.
        graph = chain(graph, policy, "layer", "head")?;
        let na = net.num_actions() as i64;
        for (name, v) in [("zero", 0), ("one", 1), ("end", 1 + na), ("axis", 1)] {
            graph = graph.msg(5, int_tensor(name, &[v]));
        }
        for (out, from, to) in [("value", "zero", "one"), ("logits", "one", "end")] {
            let slice = node("Slice", out, &["head", from, to, "axis"], &[out], vec![]);
            graph = graph.msg(1, slice);
        }
    } else {
        graph = chain(graph, policy, "layer", "logits")?;
        graph = chain(graph, critic, "critic", "value")?;
    }
    let graph = graph
        .str(2, "auditrl_actor_critic")
        .msg(11, value_info("obs", net.obs_dim()))
        .msg(12, value_info("logits", net.num_actions()))
        .msg(12, value_info("value", 1));
    let mut model = Msg::default()
        .int(1, IR_VERSION)
        .str(2, "auditrl")
        .str(3, env!("CARGO_PKG_VERSION"))
        .msg(7, graph)
        .msg(8, Msg::default().str(1, "").int(2, OPSET));
    for (k, v) in metadata {
        model = model.msg(14, Msg::default().str(1, k).str(2, v));
    }
    Ok(model.0)
}

/// The layers of `params` (weight, bias, ...) from `obs` as `Gemm` nodes
/// named `{name}{l}`, `Tanh` after all but the last, whose output is
/// called `output`.
fn chain(mut graph: Msg, params: &[candle_core::Var], name: &str, output: &str) -> Result<Msg> {
    let layers = params.len() / 2;
    let mut input = "obs".to_string();
    for l in 0..layers {
        let (w, b) = (&params[2 * l], &params[2 * l + 1]);
        let (out, inp) = w.dims2()?;
        let (wn, bn) = (format!("{name}{l}.weight"), format!("{name}{l}.bias"));
        let wt = with_slice(w.as_tensor(), |d| float_tensor(&wn, &[out, inp], d))?;
        let bt = with_slice(b.as_tensor(), |d| float_tensor(&bn, &[out], d))?;
        graph = graph.msg(5, wt).msg(5, bt);
        let last = l + 1 == layers;
        let z = if last {
            output.to_string()
        } else {
            format!("{name}{l}.z")
        };
        let inputs = [input.as_str(), &wn, &bn];
        let transb = vec![int_attr("transB", 1)];
        graph = graph.msg(
            1,
            node("Gemm", &format!("gemm.{name}{l}"), &inputs, &[&z], transb),
        );
        if !last {
            let h = format!("{name}{l}.h");
            graph = graph.msg(
                1,
                node("Tanh", &format!("tanh.{name}{l}"), &[&z], &[&h], vec![]),
            );
            input = h;
        }
    }
    Ok(graph)
}

/// Observations of real episodes with what candle computes of them: the
/// check an ONNX runtime is held to (`auditrl export --reference`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Reference {
    /// `obs[i]`: an observation the policy met.
    pub obs: Vec<Vec<f32>>,
    /// The network's logits and value (before any mask).
    pub logits: Vec<Vec<f32>>,
    pub value: Vec<f32>,
    /// The env's action mask there (all true without masking).
    pub mask: Vec<Vec<bool>>,
    /// The greedy action: argmax of the logits among allowed actions.
    pub greedy: Vec<usize>,
}

/// `n` observations from episodes of `policy` on `maps` (in turn), actions
/// sampled from pi (seeded), so that the states vary as in training.
pub fn reference(
    policy: &crate::policy::Policy,
    maps: &[std::sync::Arc<auditrl_env::GridMap>],
    n: usize,
    seed: u64,
) -> Result<Reference> {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut r = Reference {
        obs: Vec::new(),
        logits: Vec::new(),
        value: Vec::new(),
        mask: Vec::new(),
        greedy: Vec::new(),
    };
    let na = policy.net.num_actions();
    for (episode, map) in maps.iter().cycle().enumerate() {
        if r.obs.len() >= n || maps.is_empty() {
            break;
        }
        let mut env = auditrl_env::AuditEnv::new(map.clone(), *policy.env_config())?;
        let mut obs = env.reset(Some(seed + episode as u64)).to_vec();
        while r.obs.len() < n {
            let out = {
                let x = policy.net.batch(&obs, 1)?;
                let (out, _) = policy.net.forward_train(&x)?;
                with_slice(&out, |o| o.to_vec())?
            };
            let mut mask = policy.mask_in(env.core());
            let decision = policy.act(&obs, &mask, crate::policy::ActMode::Sample, &mut rng)?;
            let greedy = policy.act(&obs, &mask, crate::policy::ActMode::Greedy, &mut rng)?;
            if mask.is_empty() {
                mask = vec![true; na];
            }
            r.obs.push(obs.clone());
            r.value.push(out[0]);
            r.logits.push(out[1..].to_vec());
            r.mask.push(mask);
            r.greedy.push(greedy.action);
            let t = env.step(decision.action)?;
            if t.terminated || t.truncated {
                break;
            }
            obs = t.obs.to_vec();
        }
    }
    Ok(r)
}
