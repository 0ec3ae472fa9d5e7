//! Action masking (`env.mask_actions`): masked actions get zero probability
//! and zero gradient, rollouts of every algorithm of the registry take only
//! allowed actions and its loss sees only the allowed ones, and evaluation
//! never collides with a known obstacle or re-samples a cell.

use std::sync::Arc;

use auditrl_agents::algorithm::ALGORITHMS;
use auditrl_agents::checkpoint;
use auditrl_agents::distribution::MASKED_LOGIT;
use auditrl_agents::evaluation::{run_trial, EvalMode};
use auditrl_agents::learner::{Learner, Rows};
use auditrl_agents::network::ActorCritic;
use auditrl_agents::policy::Policy;
use auditrl_agents::trainer::{TrainConfig, Trainer};
use auditrl_agents::NetworkConfig;
use auditrl_env::GridMap;
use rand::SeedableRng;

mod common;
use common::{tiny_config, TINY};

/// The tiny config of `algo` with compass moves and masked actions.
fn masked_config(algo: &str, seed: u64) -> TrainConfig {
    let mut c = tiny_config(algo, seed, 1024);
    c.env.action_set = auditrl_env::ActionSet::Compass;
    c.env.mask_actions = true;
    c
}

#[test]
fn every_algorithm_acts_and_learns_only_among_allowed_actions() {
    // On the tiny map every free cell has at most two free neighbours, so
    // at most 6 of the 10 compass actions are ever allowed: a masked
    // distribution's entropy is at most ln 6, an unmasked fresh one's is
    // near ln 10.
    for algo in ALGORITHMS {
        let mut t = Trainer::new(masked_config(algo, 4)).unwrap();
        let r = t.run_update().unwrap();
        let entropy = r.stats.iter().find(|(k, _)| *k == "entropy").unwrap().1;
        assert!(entropy <= 6f64.ln() + 1e-4, "{algo}: entropy {entropy}");
        let b = t.rollout(0);
        let na = b.num_actions;
        assert!(
            b.masks.iter().any(|&m| !m),
            "{algo}: the masks are the env's"
        );
        for (i, &a) in b.actions[..b.len()].iter().enumerate() {
            assert!(
                b.masks[i * na + a as usize],
                "{algo}: step {i} took masked action {a}"
            );
            for (j, &ok) in b.masks[i * na..(i + 1) * na].iter().enumerate() {
                let p = b.policy_log_probs[i * na + j].exp();
                assert!(
                    ok || p == 0.0,
                    "{algo}: masked action {j} has probability {p}"
                );
            }
        }
    }
}

#[test]
fn masked_logits_get_zero_gradient_whatever_the_loss_writes() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let cfg = NetworkConfig {
        hidden: vec![16],
        ..NetworkConfig::default()
    };
    let net = ActorCritic::new(&cfg, 6, 4, &mut rng).unwrap();
    let copy =
        ActorCritic::new(&cfg, 6, 4, &mut rand_chacha::ChaCha8Rng::seed_from_u64(1)).unwrap();
    let adam = auditrl_agents::optim::AdamConfig::default();
    let (mut a, mut b) = (
        Learner::new(net, adam, None),
        Learner::new(copy, adam, None),
    );
    let obs: Vec<f32> = (0..12).map(|i| (i as f32 * 0.37).sin()).collect();
    let mask = [true, false, true, false, false, true, true, true];
    // Learner a: masked; the loss writes a gradient everywhere, which the
    // learner must drop for masked logits.
    a.gradient_step(Rows::new(&obs, &mask, 2), 1e-2, |out, d| {
        for r in 0..2 {
            for j in 0..4 {
                let masked = !mask[r * 4 + j];
                assert_eq!(out[r * 5 + 1 + j] == MASKED_LOGIT, masked);
            }
        }
        d.fill(1.0);
        vec![("loss", 0.0)]
    })
    .unwrap();
    // Learner b: unmasked; its loss writes the same gradient only where the
    // mask allows.
    b.gradient_step(Rows::new(&obs, &[], 2), 1e-2, |_, d| {
        for (i, v) in d.iter_mut().enumerate() {
            let (r, c) = (i / 5, i % 5);
            *v = if c == 0 || mask[r * 4 + c - 1] {
                1.0
            } else {
                0.0
            };
        }
        vec![("loss", 0.0)]
    })
    .unwrap();
    assert_eq!(
        a.net.flat_parameters().unwrap(),
        b.net.flat_parameters().unwrap()
    );
}

#[test]
fn a_masked_policy_never_collides_nor_resamples_in_evaluation() {
    let run = std::env::temp_dir().join(format!("auditrl-masked-run-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&run);
    let mut t = Trainer::new(masked_config("ppo", 5)).unwrap();
    t.run_update().unwrap();
    checkpoint::save(&t, &run).unwrap();
    let policy = Policy::load(&run).unwrap();
    assert!(policy.masks_actions());
    let map = Arc::new(GridMap::parse("tiny", TINY).unwrap());
    let mut env = *policy.env_config();
    env.episode.max_steps = 200;
    env.episode.max_reward = f32::MAX;
    for mode in [EvalMode::new(true, false), EvalMode::new(false, true)] {
        let (trial, _) = run_trial(&policy, map.clone(), env, mode, 3).unwrap();
        assert_eq!(trial.collisions(), 0, "{mode:?}");
        let mut cells: Vec<_> = trial
            .waypoints
            .iter()
            .filter(|w| w.decision == auditrl_env::Decision::Sample)
            .map(|w| w.cell)
            .collect();
        let samples = cells.len();
        cells.sort_by_key(|c| (c.row, c.col));
        cells.dedup();
        assert!(samples > 0, "{mode:?}: sampled something");
        assert_eq!(cells.len(), samples, "{mode:?}: a cell sampled twice");
    }
    let _ = std::fs::remove_dir_all(&run);
}
