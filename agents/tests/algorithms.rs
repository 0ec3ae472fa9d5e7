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
