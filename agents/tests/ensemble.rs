//! Ensembles: members named in the checkpoint, acting on the product of
//! their distributions, covered by the digest, and refused where they
//! cannot be one policy.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use auditrl_agents::checkpoint;
use auditrl_agents::distribution::log_softmax;
use auditrl_agents::ensemble;
use auditrl_agents::policy::Policy;
use auditrl_agents::trainer::{TrainConfig, Trainer};
use auditrl_agents::NetworkConfig;
use auditrl_env::{AuditEnv, GridMap};

mod common;
use common::{tiny_config, TINY};

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("auditrl-ens-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A masked tiny run of two updates, saved under `run`.
fn trained(config: TrainConfig, run: &Path) -> PathBuf {
    let mut t = Trainer::new(config).unwrap();
    t.run_update().unwrap();
    t.run_update().unwrap();
    checkpoint::save(&t, run).unwrap();
    run.to_path_buf()
}

/// Seed `seed` of one masked configuration on the tiny map written once
/// in `root` (so that the configs differ only in the seed, and no other
/// test rewrites the file while this one reads it).
fn masked(seed: u64, root: &Path) -> TrainConfig {
    let map = root.join("tiny.map");
    if !map.is_file() {
        std::fs::create_dir_all(root).unwrap();
        std::fs::write(&map, TINY).unwrap();
    }
    let mut c = tiny_config("ppo", seed, 1024);
    c.maps = vec![map.display().to_string()];
    c.env.action_set = auditrl_env::ActionSet::Compass;
    c.env.mask_actions = true;
    c
}

#[test]
fn an_ensemble_acts_on_the_product_of_its_members_distributions() {
    let root = scratch("product");
    let a = trained(masked(1, &root), &root.join("a"));
    let b = trained(masked(2, &root), &root.join("b"));
    let out = root.join("ens");
    ensemble::write(&[a.clone(), b.clone()], &out).unwrap();

    let ens = Policy::load(&out).unwrap();
    assert!(ens.is_ensemble());
    let named: Vec<u64> = ens.config.ensemble.iter().map(|m| m.seed).collect();
    assert_eq!(named, [1, 2]);
    assert_eq!(
        ens.config.ensemble[1].digest,
        checkpoint::digest(&b).unwrap()
    );
    let (pa, pb) = (Policy::load(&a).unwrap(), Policy::load(&b).unwrap());
    assert!(!pa.is_ensemble());

    let map = Arc::new(GridMap::parse("tiny", TINY).unwrap());
    let mut env = AuditEnv::new(map, *ens.env_config()).unwrap();
    env.reset(Some(0));
    for step in 0..6 {
        let obs = env.observation().to_vec();
        let mask = ens.mask_in(env.core());
        let (lp, v) = ens.evaluate_masked(&obs, &mask).unwrap();
        let (la, va) = pa.evaluate_masked(&obs, &mask).unwrap();
        let (lb, vb) = pb.evaluate_masked(&obs, &mask).unwrap();
        let sum: Vec<f32> = la.iter().zip(&lb).map(|(x, y)| x + y).collect();
        let mut want = vec![0.0; sum.len()];
        log_softmax(&sum, &mut want);
        assert_eq!(lp, want, "step {step}");
        assert_eq!(v, (va + vb) / 2.0);
        // A masked action stays at probability 0.
        for (k, &ok) in mask.iter().enumerate() {
            assert_eq!(lp[k].exp() > 0.0, ok, "step {step}, action {k}");
        }
        let action = auditrl_agents::distribution::argmax(&lp);
        let t = env.step(action).unwrap();
        if t.terminated || t.truncated {
            break;
        }
    }

    // The digest covers every member's weights.
    let before = checkpoint::digest(&out).unwrap();
    let w = out.join(checkpoint::member_file(1));
    let mut bytes = std::fs::read(&w).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&w, bytes).unwrap();
    assert_ne!(checkpoint::digest(&out).unwrap(), before);
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn an_ensemble_of_other_configurations_or_of_one_is_refused_by_name() {
    let root = scratch("refused");
    let a = trained(masked(1, &root), &root.join("a"));
    let mut other = masked(2, &root);
    other.network = NetworkConfig {
        hidden: vec![32, 32],
        ..NetworkConfig::default()
    };
    let b = trained(other, &root.join("b"));
    let err = ensemble::write(&[a.clone(), b], &root.join("x"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("network.hidden"), "{err}");
    assert!(!root.join("x").exists(), "nothing written");

    let err = ensemble::write(std::slice::from_ref(&a), &root.join("x"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("2 to 16"), "{err}");

    // An existing directory is not overwritten.
    let err = ensemble::write(&[a.clone(), a.clone()], &a)
        .unwrap_err()
        .to_string();
    assert!(err.contains("exists"), "{err}");

    let c = trained(masked(3, &root), &root.join("c"));
    let ens = root.join("ens");
    ensemble::write(&[a.clone(), c], &ens).unwrap();
    let err = ensemble::write(&[a, ens.clone()], &root.join("y"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("is an ensemble itself"), "{err}");
    let err = checkpoint::resume(&ens).err().unwrap().to_string();
    assert!(err.contains("cannot be trained further"), "{err}");
    std::fs::remove_dir_all(&root).unwrap();
}
