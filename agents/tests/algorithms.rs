//! Every algorithm of the registry improves on a tiny map within seconds;
//! A2C's n-step and VPG's Monte-Carlo returns match hand computation; a
//! resumed PPO-KL run (which carries an adaptive coefficient) matches an
//! unbroken one.

use auditrl_agents::algorithm::ALGORITHMS;
use auditrl_agents::buffer::{GaeConfig, RolloutBuffer};
use auditrl_agents::checkpoint;
use auditrl_agents::trainer::{TrainConfig, Trainer};

mod common;
use common::tiny_config;

#[test]
fn every_algorithm_improves_on_a_tiny_map() {
    for &algo in ALGORITHMS {
        let mut t = Trainer::new(tiny_config(algo, 1, 12_288)).unwrap();
        let mut curve = Vec::new();
        while !t.is_done() {
            let r = t.run_update().unwrap();
            if r.reward_mean.is_finite() {
                curve.push(r.reward_mean);
            }
        }
        let k = (curve.len() / 10).max(3);
        let first = curve[..k].iter().sum::<f64>() / k as f64;
        let last = curve[curve.len() - k..].iter().sum::<f64>() / k as f64;
        assert!(
            last > first + 20.0,
            "{algo}: mean episode reward {first:.2} -> {last:.2}"
        );
    }
}

#[test]
fn n_step_and_monte_carlo_returns_by_hand() {
    // lambda = 1 turns GAE into returns: A2C's n-step return over a rollout
    // of n steps (bootstrapped from V after the last step), and VPG's
    // Monte-Carlo return to the episode's end.
    let g = GaeConfig {
        gamma: 0.5,
        lambda: 1.0,
        discount_seconds: None,
    };
    // One env, 3 steps, no episode end, V(s_3) = 8.
    let mut b = RolloutBuffer::new(3, 1, 1, 2);
    let (r, v) = ([1.0, 2.0, 4.0], [0.5, 0.25, 1.0]);
    for t in 0..3 {
        b.push(&[0], &[0.0], &[v[t]], &[r[t]], &[false]);
    }
    b.compute_gae(&[8.0], g);
    // R_2 = 4 + 0.5 * 8 = 8; R_1 = 2 + 0.5 * 8 = 6; R_0 = 1 + 0.5 * 6 = 4.
    assert_eq!(b.returns[..3], [4.0, 6.0, 8.0]);
    for (t, &vt) in v.iter().enumerate() {
        assert_eq!(b.advantages[t], b.returns[t] - vt);
    }
    // An episode ending at step 1: the Monte-Carlo return stops there.
    let mut b = RolloutBuffer::new(3, 1, 1, 2);
    let d = [false, true, false];
    for t in 0..3 {
        b.push(&[0], &[0.0], &[v[t]], &[r[t]], &[d[t]]);
    }
    b.compute_gae(&[8.0], g);
    // R_1 = 2; R_0 = 1 + 0.5 * 2 = 2; R_2 = 4 + 0.5 * 8 = 8.
    assert_eq!(b.returns[..3], [2.0, 2.0, 8.0]);
}

#[test]
fn a_resumed_ppo_kl_run_matches_an_unbroken_one() {
    let cfg = tiny_config("ppo-kl", 9, 2048);
    let mut unbroken = Trainer::new(cfg.clone()).unwrap();
    while !unbroken.is_done() {
        unbroken.run_update().unwrap();
    }
    let run = std::env::temp_dir().join(format!("auditrl-ppokl-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&run);
    let mut first = Trainer::new(cfg).unwrap();
    for _ in 0..3 {
        first.run_update().unwrap();
    }
    assert_ne!(
        first.algorithm_state(0)["beta"],
        serde_json::json!(0.2),
        "beta should have adapted"
    );
    checkpoint::save(&first, &run).unwrap();
    let mut resumed = checkpoint::resume(&run).unwrap();
    assert_eq!(resumed.algorithm_state(0), first.algorithm_state(0));
    while !resumed.is_done() {
        resumed.run_update().unwrap();
    }
    assert_eq!(
        resumed.learner().net.flat_parameters().unwrap(),
        unbroken.learner().net.flat_parameters().unwrap()
    );
    std::fs::remove_dir_all(&run).unwrap();
}

#[test]
fn unknown_algorithm_is_named() {
    let e = TrainConfig::with_algorithm("dqn")
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("dqn") && e.contains("ppo-kl"), "{e}");
}

/// `train --profile mission --algo a2c` once trained PPO without a word: a
/// profile other than the default dropped the algorithm.
#[test]
fn a_profile_keeps_the_algorithm_it_is_given() {
    let mission = TrainConfig::mission();
    let a2c = TrainConfig::profile_with_algorithm("mission", "a2c").unwrap();
    assert_eq!(a2c.algorithm.name(), "a2c");
    assert_eq!((a2c.num_steps, a2c.gae_lambda), (5, 1.0));
    assert_eq!(a2c.maps, mission.maps);
    assert_eq!(a2c.total_steps, mission.total_steps);
    assert_eq!(a2c.env.target_waypoints, mission.env.target_waypoints);
    let kl = TrainConfig::profile_with_algorithm("mission", "ppo-kl").unwrap();
    assert_eq!(kl.algorithm.name(), "ppo-kl");
    assert_eq!(kl.learning_rate, mission.learning_rate);
    let ppo = TrainConfig::profile_with_algorithm("mission", "ppo").unwrap();
    assert_eq!(
        serde_json::to_string(&ppo).unwrap(),
        serde_json::to_string(&mission).unwrap()
    );
    let e = TrainConfig::profile_with_algorithm("paper", "vpg")
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("paper profile is PPO's"), "{e}");
}

/// PPO-KL once named `update_epochs` for a minibatch of 0 and took any
/// clipping epsilon and coefficient; both PPOs now name each field.
#[test]
fn each_bad_ppo_setting_is_refused_by_its_name() {
    use auditrl_agents::algorithm::AlgorithmConfig;
    let cases = [
        ("ppo", "update_epochs", "0"),
        ("ppo", "minibatch_size", "0"),
        ("ppo", "clip_coef", "-0.2"),
        ("ppo", "ent_coef", "-0.5"),
        ("ppo-kl", "update_epochs", "0"),
        ("ppo-kl", "minibatch_size", "0"),
        ("ppo-kl", "clip_coef", "0"),
        ("ppo-kl", "vf_coef", "-1"),
        ("ppo-kl", "kl_target", "0"),
    ];
    for (algo, field, value) in cases {
        let text = format!(r#"{{"name": "{algo}", "{field}": {value}}}"#);
        let c: AlgorithmConfig = serde_json::from_str(&text).unwrap();
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains(&format!("`algorithm.{field}`")),
            "{algo} {field}: {e}"
        );
    }
}

/// A tiny config of `algo` with target waypoints on generated floors and
/// the target-dirt loss.
fn target_dirt_config(algo: &str, seed: u64) -> TrainConfig {
    let mut cfg = tiny_config(algo, seed, 4096);
    cfg.maps = vec!["gen:8x8:floor:open:dirt=0.3:seed=0..4".into()];
    cfg.env.action_set = auditrl_env::ActionSet::Compass;
    (cfg.env.target_waypoints, cfg.env.mask_actions) = (true, true);
    cfg.target_dirt_loss = Some(1.0);
    cfg
}

#[test]
fn the_target_dirt_loss_is_learned_by_every_algorithm_and_resumes_exactly() {
    for &algo in ALGORITHMS {
        let mut t = Trainer::new(target_dirt_config(algo, 5)).unwrap();
        assert_eq!(t.config.network.target_dirt_head, 5, "one per rule");
        let mut bce = Vec::new();
        while !t.is_done() {
            let r = t.run_update().unwrap();
            bce.extend(
                r.stats
                    .iter()
                    .filter(|s| s.0 == "target_dirt_loss")
                    .map(|s| s.1),
            );
        }
        // From ln 2 (logits near 0) towards what the targets' dirt allows.
        assert!((bce[0] - 2f64.ln()).abs() < 0.02, "{algo}: {bce:?}");
        let last = bce[bce.len() - 3..].iter().sum::<f64>() / 3.0;
        assert!(last < bce[0] - 0.05, "{algo}: {bce:?}");
    }
    // The loss reaches the trunk, and a resumed run ends where an unbroken
    // one does (the head's weights and moments in the checkpoint).
    let cfg = target_dirt_config("a2c", 6);
    let mut unbroken = Trainer::new(cfg.clone()).unwrap();
    let mut without = cfg.clone();
    without.target_dirt_loss = None;
    let mut plain = Trainer::new(without).unwrap();
    for _ in 0..4 {
        unbroken.run_update().unwrap();
        plain.run_update().unwrap();
    }
    let run = std::env::temp_dir().join(format!("auditrl-tdl-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&run);
    checkpoint::save(&unbroken, &run).unwrap();
    let mut resumed = checkpoint::resume(&run).unwrap();
    for t in [&mut unbroken, &mut resumed, &mut plain] {
        while !t.is_done() {
            t.run_update().unwrap();
        }
    }
    let weights = |t: &Trainer| t.learner().net.flat_parameters().unwrap();
    assert_eq!(weights(&resumed), weights(&unbroken));
    let n = weights(&plain).len();
    assert_ne!(weights(&plain), weights(&unbroken)[..n]);
    // A policy of it loads and acts as any other (the head unread).
    checkpoint::save(&unbroken, &run).unwrap();
    let p = auditrl_agents::policy::Policy::load(&run).unwrap();
    assert_eq!(p.net.config().target_dirt_head, 5);
    let obs = unbroken.venv().observations();
    let (logp, value) = p.evaluate(&obs[..p.net.obs_dim()]).unwrap();
    assert_eq!(logp.len(), p.net.num_actions());
    let total: f32 = logp.iter().map(|l| l.exp()).sum();
    assert!(
        value.is_finite() && (total - 1.0).abs() < 1e-4,
        "{value} {total}"
    );
    std::fs::remove_dir_all(&run).unwrap();
}

#[test]
fn the_target_dirt_loss_refuses_bad_settings_by_name() {
    let mut no_targets = target_dirt_config("a2c", 1);
    no_targets.env.target_waypoints = false;
    let mut negative = target_dirt_config("a2c", 1);
    negative.target_dirt_loss = Some(-1.0);
    let mut head_alone = target_dirt_config("a2c", 1);
    (
        head_alone.target_dirt_loss,
        head_alone.network.target_dirt_head,
    ) = (None, 5);
    let mut wrong_head = target_dirt_config("a2c", 1);
    wrong_head.network.target_dirt_head = 3;
    for (cfg, field, says) in [
        (no_targets, "`target_dirt_loss`", "target_waypoints"),
        (negative, "`target_dirt_loss`", "positive"),
        (head_alone, "`network.target_dirt_head`", "target_dirt_loss"),
        (wrong_head, "`network.target_dirt_head`", "5 target actions"),
    ] {
        let e = Trainer::new(cfg).err().unwrap().to_string();
        assert!(e.contains(field) && e.contains(says), "{e}");
    }
}
