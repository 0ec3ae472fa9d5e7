//! The fused forward/backward against candle's own autograd, and Adam
//! against a scalar reference.

use auditrl_agents::optim::{clip_scale, global_norm};
use auditrl_agents::{ActorCritic, Adam, AdamConfig, NetworkConfig};
use candle_core::{Module, Tensor};
use rand::SeedableRng;

fn net(hidden: Vec<usize>, obs: usize, actions: usize, seed: u64) -> ActorCritic {
    net_with(hidden, false, obs, actions, seed)
}

/// A network, the critic with its own layers or not.
fn net_with(
    hidden: Vec<usize>,
    separate_critic: bool,
    obs: usize,
    actions: usize,
    seed: u64,
) -> ActorCritic {
    net_with_head(hidden, separate_critic, 0, obs, actions, seed)
}

/// A network with a target-dirt head of `target_dirt_head` outputs.
fn net_with_head(
    hidden: Vec<usize>,
    separate_critic: bool,
    target_dirt_head: usize,
    obs: usize,
    actions: usize,
    seed: u64,
) -> ActorCritic {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let config = NetworkConfig {
        hidden,
        separate_critic,
        target_dirt_head,
    };
    ActorCritic::new(&config, obs, actions, &mut rng).unwrap()
}

fn close(a: &[f32], b: &[f32], tol: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * (1.0 + y.abs()),
            "{what}[{i}]: {x} vs {y}"
        );
    }
}

#[test]
fn fused_forward_equals_candle_forward() {
    for separate_critic in [false, true] {
        fused_forward_equals_candle_forward_with(separate_critic);
    }
}

fn fused_forward_equals_candle_forward_with(separate_critic: bool) {
    let n = net_with(vec![32, 16], separate_critic, 10, 4, 1);
    let x: Vec<f32> = (0..70)
        .map(|i| ((i * 37 % 23) as f32 - 11.0) / 7.0)
        .collect();
    let xt = n.batch(&x, 7).unwrap();
    let reference = n
        .forward(&xt)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let (fused, _) = n.forward_train(&xt).unwrap();
    close(
        &fused.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        &reference,
        1e-5,
        "out",
    );
    assert_eq!(fused.dims(), &[7, 5]);
}

#[test]
fn fused_backward_equals_candle_autograd() {
    for separate_critic in [false, true] {
        for head in [0, 2] {
            fused_backward_equals_candle_autograd_with(separate_critic, head);
        }
    }
}

/// Every parameter's gradient (the critic's own layers' and the
/// target-dirt head's too), named.
fn fused_backward_equals_candle_autograd_with(separate_critic: bool, head: usize) {
    let n = net_with_head(vec![24, 24, 12], separate_critic, head, 9, 3, 2);
    // Orthogonal init makes biases zero; give them values so their
    // gradients are tested on a general point.
    for p in n.parameters() {
        if p.dims().len() == 1 {
            let v: Vec<f32> = (0..p.elem_count())
                .map(|i| 0.1 * ((i % 5) as f32 - 2.0))
                .collect();
            p.set(&Tensor::from_vec(v, p.dims(), n.device()).unwrap())
                .unwrap();
        }
    }
    let b = 6;
    let x: Vec<f32> = (0..b * 9)
        .map(|i| ((i * 13 % 17) as f32 - 8.0) / 5.0)
        .collect();
    let xt = n.batch(&x, b).unwrap();
    // A loss that is a fixed linear function of the outputs plus a square.
    let c: Vec<f32> = (0..b * 4)
        .map(|i| ((i * 7 % 11) as f32 - 5.0) / 3.0)
        .collect();
    let ct = Tensor::from_vec(c.clone(), (b, 4), n.device()).unwrap();
    let out = n.forward(&xt).unwrap();
    let mut loss = ((&out * &ct).unwrap().sum_all().unwrap()
        + out.sqr().unwrap().sum_all().unwrap() * 0.5)
        .unwrap();
    // The head's part: another linear function plus a square.
    let ca: Vec<f32> = (0..b * head).map(|i| (i % 3) as f32 - 1.0).collect();
    let cat = Tensor::from_vec(ca, (b, head), n.device()).unwrap();
    if let Some(z) = n.forward_target_dirt(&xt).unwrap() {
        let part =
            (&z * &cat).unwrap().sum_all().unwrap() + z.sqr().unwrap().sum_all().unwrap() * 0.5;
        loss = (loss + part.unwrap()).unwrap();
    }
    let grads = loss.backward().unwrap();
    // d loss / d out = c + out, and likewise at the head.
    let (fo, acts) = n.forward_train(&xt).unwrap();
    let d_out = (&fo + &ct).unwrap();
    let d_aux = acts.target_dirt_logits().map(|z| (z + &cat).unwrap());
    assert_eq!(d_aux.is_some(), head > 0);
    let fused = n.backward(&acts, d_out, d_aux).unwrap();
    assert_eq!(fused.len(), n.parameters().len());
    for ((p, name), g) in n.parameters().iter().zip(n.parameter_names()).zip(&fused) {
        let want = grads
            .get(p.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let got = g.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(g.dims(), p.dims(), "{name}");
        close(&got, &want, 1e-4, &name);
    }
}

#[test]
fn adam_matches_a_scalar_reference_and_clipping_scales() {
    let n = net(vec![4], 3, 2, 3);
    let params = n.parameters();
    let before = n.flat_parameters().unwrap();
    let grads: Vec<Tensor> = params
        .iter()
        .map(|p| {
            let v: Vec<f32> = (0..p.elem_count())
                .map(|i| (i as f32 - 3.0) * 0.5)
                .collect();
            Tensor::from_vec(v, p.dims(), n.device()).unwrap()
        })
        .collect();
    let flat_g: Vec<f32> = grads
        .iter()
        .flat_map(|g| g.flatten_all().unwrap().to_vec1::<f32>().unwrap())
        .collect();
    let norm = global_norm(&grads).unwrap();
    let want_norm = flat_g
        .iter()
        .map(|&g| (g as f64).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!((norm - want_norm).abs() < 1e-9);
    let scale = clip_scale(norm, Some(0.5));
    assert!((scale * norm - 0.5).abs() < 1e-5);
    assert_eq!(clip_scale(norm, Some(norm * 2.0)), 1.0);
    assert_eq!(clip_scale(norm, None), 1.0);
    let cfg = AdamConfig::default();
    let mut adam = Adam::new(&params, cfg);
    let lr = 0.01;
    adam.step(&params, &grads, lr, scale).unwrap();
    adam.step(&params, &grads, lr, scale).unwrap();
    let after = n.flat_parameters().unwrap();
    // Scalar Adam, two steps, in f64.
    for i in 0..before.len() {
        let g = flat_g[i] as f64 * scale;
        let (mut m, mut v, mut w) = (0.0f64, 0.0f64, before[i] as f64);
        for t in 1..=2 {
            m = cfg.beta1 * m + (1.0 - cfg.beta1) * g;
            v = cfg.beta2 * v + (1.0 - cfg.beta2) * g * g;
            let mh = m / (1.0 - cfg.beta1.powi(t));
            let vh = v / (1.0 - cfg.beta2.powi(t));
            w -= lr * mh / (vh.sqrt() + cfg.eps);
        }
        assert!(
            (after[i] as f64 - w).abs() < 1e-5,
            "param {i}: {} vs {w}",
            after[i]
        );
    }
    assert_eq!(adam.t, 2);
}

#[test]
fn weights_save_and_load_exactly_and_refuse_other_shapes() {
    let dir = std::env::temp_dir().join(format!("auditrl-net-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.safetensors");
    let a = net(vec![8, 8], 5, 4, 7);
    a.save(&path).unwrap();
    let mut b = net(vec![8, 8], 5, 4, 8);
    assert_ne!(a.flat_parameters().unwrap(), b.flat_parameters().unwrap());
    b.load(&path).unwrap();
    assert_eq!(a.flat_parameters().unwrap(), b.flat_parameters().unwrap());
    let mut c = net(vec![8, 8], 6, 4, 8);
    let e = c.load(&path).unwrap_err().to_string();
    assert!(e.contains("hidden.0.weight") && e.contains("shape"), "{e}");
    // A critic of its own is its own tensors: saved and loaded exactly, and
    // missing from a one-trunk checkpoint by name.
    let mut d = net_with(vec![8, 8], true, 5, 4, 9);
    let e = d.load(&path).unwrap_err().to_string();
    assert!(e.contains("head.weight") && e.contains("shape"), "{e}");
    let own = dir.join("critic.safetensors");
    net_with(vec![8, 8], true, 5, 4, 10).save(&own).unwrap();
    d.load(&own).unwrap();
    let e = b.load(&own).unwrap_err().to_string();
    assert!(e.contains("head.weight") && e.contains("shape"), "{e}");
    std::fs::write(&path, b"not a safetensors file").unwrap();
    let e = b.load(&path).unwrap_err().to_string();
    assert!(e.contains("model.safetensors"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn paper_network_has_582k_parameters() {
    let c = NetworkConfig::default();
    assert_eq!(
        c.parameter_count(100, 8),
        100 * 512 + 512 + 2 * (512 * 512 + 512) + 512 * 9 + 9
    );
    assert_eq!(c.parameter_count(100, 8), 581_641); // about 582k: the paper's Fig. 3 network on 100 floats and 8 actions
    let separate = NetworkConfig {
        hidden: vec![16, 8],
        separate_critic: true,
        target_dirt_head: 0,
    };
    let trunk = 10 * 16 + 16 + 16 * 8 + 8;
    assert_eq!(
        separate.parameter_count(10, 4),
        trunk + 8 * 4 + 4 + trunk + 8 + 1
    );
    let n = net_with(vec![16, 8], true, 10, 4, 3);
    assert_eq!(
        n.flat_parameters().unwrap().len(),
        separate.parameter_count(10, 4)
    );
    assert_eq!(n.policy_parameter_count(), 6);
    assert_eq!(n.parameter_names()[6], "critic.hidden.0.weight");
}

#[test]
fn a_target_dirt_head_adds_its_own_weights_and_changes_no_other() {
    for separate_critic in [false, true] {
        let plain = net_with(vec![16, 8], separate_critic, 10, 4, 3);
        let with = net_with_head(vec![16, 8], separate_critic, 5, 10, 4, 3);
        let names = with.parameter_names();
        assert_eq!(names[names.len() - 2..], ["aux.weight", "aux.bias"]);
        assert_eq!(with.parameters().last().unwrap().dims(), &[5]);
        let (a, b) = (
            plain.flat_parameters().unwrap(),
            with.flat_parameters().unwrap(),
        );
        assert_eq!(b.len(), a.len() + 8 * 5 + 5);
        assert_eq!(b.len(), with.config().parameter_count(10, 4));
        assert_eq!(a, b[..a.len()], "drawn after every other weight");
        let x = plain.batch(&[0.3; 20], 2).unwrap();
        let out = |n: &ActorCritic| {
            n.forward(&x)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        };
        assert_eq!(out(&plain), out(&with), "the head is never acted on");
        let onnx = |n: &ActorCritic| auditrl_agents::onnx::export(n, &[]).unwrap();
        assert_eq!(onnx(&plain), onnx(&with), "nor exported");
    }
}
