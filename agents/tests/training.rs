//! Training end to end on a tiny map: reward rises, checkpoints round-trip
//! exactly, and a resumed run ends with the same weights as an unbroken one.

mod common;

use auditrl_agents::algorithm::AlgorithmConfig;
use auditrl_agents::algorithms::ppo::PpoConfig;
use auditrl_agents::checkpoint;
use auditrl_agents::policy::{ActMode, Policy};
use auditrl_agents::trainer::{TrainConfig, Trainer};
use auditrl_agents::NetworkConfig;
use auditrl_env::level_replay::LevelReplayConfig;

fn tiny_map_file(seed: u64) -> std::path::PathBuf {
    common::map_file(&format!("tiny-{seed}.map"), common::TINY)
}

fn tiny_config(seed: u64, total_steps: u64) -> TrainConfig {
    let mut c = TrainConfig {
        seed,
        maps: vec![tiny_map_file(seed).display().to_string()],
        total_steps,
        num_envs: 8,
        num_steps: 32,
        learning_rate: 1e-3,
        network: NetworkConfig {
            hidden: vec![64, 64],
            ..NetworkConfig::default()
        },
        algorithm: AlgorithmConfig::Ppo(PpoConfig {
            minibatch_size: 64,
            ..PpoConfig::default()
        }),
        checkpoint_every: 0,
        ..TrainConfig::default()
    };
    // Three dirty cells: the reward cap is 6.
    c.env.episode.max_reward = 6.0;
    c.env.episode.max_steps = 20;
    c
}

/// Updates `t` until its run is done.
fn run_to_end(t: &mut Trainer) {
    while !t.is_done() {
        t.run_update().unwrap();
    }
}

/// A run of `cfg` broken once: `updates` updates, a checkpoint in `run`,
/// then resumed from it and trained to the end.
fn resumed_after(cfg: &TrainConfig, updates: usize, run: &std::path::Path) -> Trainer {
    let mut first = Trainer::new(cfg.clone()).unwrap();
    for _ in 0..updates {
        first.run_update().unwrap();
    }
    checkpoint::save(&first, run).unwrap();
    drop(first);
    let mut resumed = checkpoint::resume(run).unwrap();
    run_to_end(&mut resumed);
    resumed
}

fn temp_run(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("auditrl-run-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn reward_clearly_rises_on_a_tiny_map() {
    let mut t = Trainer::new(tiny_config(1, 12_288)).unwrap();
    let mut curve = Vec::new();
    while !t.is_done() {
        let r = t.run_update().unwrap();
        assert!(
            r.stats
                .iter()
                .all(|(k, v)| k == &"explained_variance" || v.is_finite()),
            "{:?}",
            r.stats
        );
        curve.push(r.reward_mean);
    }
    let first = curve[..3].iter().sum::<f64>() / 3.0;
    let last = curve[curve.len() - 3..].iter().sum::<f64>() / 3.0;
    // A random policy collides often (about -70 a episode here); the trained
    // one has learnt to stop colliding.
    assert!(
        last > first + 30.0,
        "mean episode reward {first:.2} -> {last:.2}: {curve:?}"
    );
}

#[test]
fn resumed_run_ends_with_the_same_weights_as_an_unbroken_one() {
    let cfg = tiny_config(7, 2048);
    let mut unbroken = Trainer::new(cfg.clone()).unwrap();
    run_to_end(&mut unbroken);
    let run = temp_run("resume");
    let mut first = Trainer::new(cfg).unwrap();
    for _ in 0..3 {
        first.run_update().unwrap();
    }
    let ck = checkpoint::save(&first, &run).unwrap();
    drop(first);
    let mut resumed = checkpoint::resume(&run).unwrap();
    assert_eq!(resumed.state.update, 3);
    run_to_end(&mut resumed);
    assert_eq!(
        resumed.learner().net.flat_parameters().unwrap(),
        unbroken.learner().net.flat_parameters().unwrap()
    );
    assert_eq!(resumed.learner().adam, unbroken.learner().adam);
    assert_eq!(resumed.state.env_steps, unbroken.state.env_steps);
    assert!(ck.ends_with("update-000003"));
    std::fs::remove_dir_all(&run).unwrap();
}

#[test]
fn checkpoint_round_trip_is_exact_and_bad_checkpoints_are_refused() {
    let run = temp_run("roundtrip");
    let mut t = Trainer::new(tiny_config(3, 512)).unwrap();
    t.run_update().unwrap();
    let dir = checkpoint::save(&t, &run).unwrap();
    let p = Policy::load(&run).unwrap();
    assert_eq!(
        p.net.flat_parameters().unwrap(),
        t.learner().net.flat_parameters().unwrap()
    );
    let obs = t.venv().observations()[..p.config.obs_dim].to_vec();
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
    let a = p.act(&obs, &[], ActMode::Greedy, &mut rng).unwrap();
    assert!(a.action < 8 && a.probability > 0.0);
    // Another observation layout is refused.
    let mut other = *p.env_config();
    other.observation = auditrl_env::ObservationLayout::Egocentric { k: 5 };
    let e = p.check_env(&other, 52).unwrap_err().to_string();
    assert!(e.contains("observation"), "{e}");
    let mut other = *p.env_config();
    other.action_set = auditrl_env::ActionSet::Compass;
    assert!(p
        .check_env(&other, p.config.obs_dim)
        .unwrap_err()
        .to_string()
        .contains("action_set"));
    // A corrupt weights file names the file.
    std::fs::write(dir.join("model.safetensors"), b"garbage").unwrap();
    let e = Policy::load(&dir).err().unwrap().to_string();
    assert!(e.contains("model.safetensors"), "{e}");
    // A malformed config names the file.
    std::fs::write(dir.join("config.json"), b"{\"format\": 3}").unwrap();
    let e = Policy::load(&dir).err().unwrap().to_string();
    assert!(e.contains("config.json") && e.contains("malformed"), "{e}");
    // Not a checkpoint at all.
    let e = Policy::load(&run.join("nothing"))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("not a checkpoint"), "{e}");
    std::fs::remove_dir_all(&run).unwrap();
}

#[test]
fn a_crash_mid_write_leaves_the_last_good_checkpoint() {
    let run = temp_run("crash");
    let mut t = Trainer::new(tiny_config(4, 1024)).unwrap();
    t.run_update().unwrap();
    checkpoint::save(&t, &run).unwrap();
    let good = t.learner().net.flat_parameters().unwrap();
    // A half-written next checkpoint: its directory is still `.tmp`.
    let half = run.join("checkpoints").join("update-000002.tmp");
    std::fs::create_dir_all(&half).unwrap();
    std::fs::write(half.join("model.safetensors"), b"partial").unwrap();
    let p = Policy::load(&run).unwrap();
    assert_eq!(p.net.flat_parameters().unwrap(), good);
    // The next real save replaces the leftover.
    t.run_update().unwrap();
    checkpoint::save(&t, &run).unwrap();
    assert!(!half.exists());
    std::fs::remove_dir_all(&run).unwrap();
}

#[test]
fn non_finite_weights_stop_training_and_keep_the_last_good_checkpoint() {
    let run = temp_run("nan");
    let mut t = Trainer::new(tiny_config(5, 4096)).unwrap();
    t.run_update().unwrap();
    checkpoint::save(&t, &run).unwrap();
    let good = t.learner().net.flat_parameters().unwrap();
    // Poison one weight, as a diverging run would.
    let p = &t.learner().params()[0];
    let mut v = p
        .as_tensor()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    v[3] = f32::NAN;
    p.set(&candle_core::Tensor::from_vec(v, p.dims(), p.device()).unwrap())
        .unwrap();
    let e = t
        .run_update()
        .expect_err("a NaN weight must stop training")
        .to_string();
    assert!(e.contains("diverged"), "{e}");
    let e = checkpoint::save(&t, &run).unwrap_err().to_string();
    assert!(e.contains("NaN"), "{e}");
    let p = Policy::load(&run).unwrap();
    assert_eq!(p.net.flat_parameters().unwrap(), good);
    std::fs::remove_dir_all(&run).unwrap();
}

#[test]
fn separate_policies_train_and_resume_exactly() {
    // Two robots per fleet, a policy each: each learner updates from its
    // own robot's transitions only; a resumed run ends with the same two
    // networks as an unbroken one, and each robot loads its own policy.
    let mut cfg = tiny_config(11, 2048);
    cfg.robots = 2;
    cfg.num_envs = 4;
    cfg.separate_policies = true;
    let mut unbroken = Trainer::new(cfg.clone()).unwrap();
    assert_eq!(unbroken.learners().len(), 2);
    run_to_end(&mut unbroken);
    let weights = |t: &Trainer, g: usize| t.learners()[g].net.flat_parameters().unwrap();
    assert_ne!(weights(&unbroken, 0), weights(&unbroken, 1));
    // Both learners took every update.
    assert_eq!(unbroken.learners()[0].adam.t, unbroken.learners()[1].adam.t);
    assert!(unbroken.learners()[1].adam.t > 0);

    let run = temp_run("separate");
    let resumed = resumed_after(&cfg, 2, &run);
    for g in 0..2 {
        assert_eq!(weights(&resumed, g), weights(&unbroken, g), "robot {g}");
        assert_eq!(resumed.learners()[g].adam, unbroken.learners()[g].adam);
    }
    let final_dir = checkpoint::save(&resumed, &run).unwrap();
    assert!(final_dir.join("model-robot1.safetensors").is_file());
    for (robot, g) in [(0, 0), (1, 1), (2, 0), (3, 1)] {
        let p = Policy::load_robot(&run, robot).unwrap();
        assert_eq!(
            p.net.flat_parameters().unwrap(),
            weights(&resumed, g),
            "robot {robot}"
        );
    }

    // A shared-policy checkpoint gives every robot the one policy.
    cfg.separate_policies = false;
    let shared = Trainer::new(cfg.clone()).unwrap();
    let run2 = temp_run("shared-one");
    checkpoint::save(&shared, &run2).unwrap();
    assert_eq!(
        Policy::load_robot(&run2, 1)
            .unwrap()
            .net
            .flat_parameters()
            .unwrap(),
        weights(&shared, 0)
    );
    // One robot cannot have a separate policy.
    cfg.robots = 1;
    cfg.separate_policies = true;
    let e = Trainer::new(cfg).err().unwrap().to_string();
    assert!(e.contains("separate_policies"), "{e}");
    std::fs::remove_dir_all(&run).unwrap();
    std::fs::remove_dir_all(&run2).unwrap();
}

#[test]
fn the_reported_reward_stays_continuous_when_episodes_outlast_a_rollout() {
    // 50-step episodes, 32-step rollouts: some updates end no episode.
    let mut c = tiny_config(8, 8 * 32 * 6);
    c.env.episode.max_reward = f32::MAX;
    c.env.episode.max_steps = 50;
    let mut t = Trainer::new(c).unwrap();
    let mut rows = Vec::new();
    while !t.is_done() {
        let r = t.run_update().unwrap();
        rows.push((r.episodes, r.reward_mean));
    }
    assert!(
        rows.iter().any(|r| r.0 == 0),
        "an update with no episode: {rows:?}"
    );
    let first = rows.iter().position(|r| r.0 > 0).unwrap();
    assert!(rows[..first].iter().all(|r| r.1.is_nan()), "{rows:?}");
    assert!(rows[first..].iter().all(|r| r.1.is_finite()), "{rows:?}");
    assert!(t.state.recent_rewards.len() <= auditrl_agents::trainer::REWARD_WINDOW);
}

#[test]
fn re_saving_an_update_never_leaves_latest_pointing_at_nothing() {
    let run = temp_run("resave");
    let mut t = Trainer::new(tiny_config(6, 1024)).unwrap();
    t.run_update().unwrap();
    let dir = checkpoint::save(&t, &run).unwrap();
    let good = t.learner().net.flat_parameters().unwrap();
    // Saved again at the same update: replaced, still loadable.
    checkpoint::save(&t, &run).unwrap();
    assert!(dir.join("config.json").is_file());
    assert!(!run.join("checkpoints/update-000001.replaced").exists());
    // A crash between moving the old one aside and putting the new one in
    // place: `latest` names a missing directory, the old one is aside.
    std::fs::rename(&dir, run.join("checkpoints/update-000001.replaced")).unwrap();
    let p = Policy::load(&run).unwrap();
    assert_eq!(p.net.flat_parameters().unwrap(), good);
    // The next save at that update puts things right.
    checkpoint::save(&t, &run).unwrap();
    assert!(dir.join("config.json").is_file());
    assert!(!run.join("checkpoints/update-000001.replaced").exists());
    std::fs::remove_dir_all(&run).unwrap();
}

#[test]
fn a_config_that_describes_a_huge_network_is_refused_before_allocating() {
    let run = temp_run("huge");
    let mut t = Trainer::new(tiny_config(7, 1024)).unwrap();
    t.run_update().unwrap();
    let dir = checkpoint::save(&t, &run).unwrap();
    let path = dir.join("config.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    for obs_dim in [1u64 << 40, u64::MAX / 2] {
        v["obs_dim"] = serde_json::json!(obs_dim);
        std::fs::write(&path, serde_json::to_vec(&v).unwrap()).unwrap();
        let e = Policy::load(&run).err().unwrap().to_string();
        assert!(
            e.contains("model.safetensors") && e.contains("bytes"),
            "{e}"
        );
    }
    std::fs::remove_dir_all(&run).unwrap();
}

#[test]
fn an_initial_logit_bias_starts_the_policy_near_that_action_and_a_wrong_length_is_refused() {
    use candle_core::{Module, Tensor};
    let probe = Trainer::new(tiny_config(41, 1000)).unwrap();
    let actions = probe.learners()[0].net.num_actions();
    let mut bias = vec![0.0; actions];
    bias[actions - 1] = 3.0;
    let c = TrainConfig {
        initial_logit_bias: bias,
        ..tiny_config(41, 1000)
    };
    let trainer = Trainer::new(c).unwrap();
    let net = &trainer.learners()[0].net;
    let x = Tensor::zeros(
        (1, net.obs_dim()),
        candle_core::DType::F32,
        &candle_core::Device::Cpu,
    )
    .unwrap();
    let out: Vec<f32> = net
        .forward(&x)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    // Zero input: the head's output is its bias (the value's stays 0).
    assert_eq!(out[0], 0.0);
    assert!(out[1..actions].iter().all(|&l| l == 0.0), "{out:?}");
    assert_eq!(out[actions], 3.0);
    let bad = TrainConfig {
        initial_logit_bias: vec![1.0; actions + 1],
        ..tiny_config(41, 1000)
    };
    let Err(err) = Trainer::new(bad) else {
        panic!("a bias per action and one more was taken");
    };
    let err = err.to_string();
    assert!(
        err.contains("initial_logit_bias") && err.contains(&actions.to_string()),
        "{err}"
    );
}

#[test]
fn fleets_kept_to_territories_train_and_resume_exactly() {
    // Two robots per fleet whose target waypoints keep to their halves of
    // the map, as in a fleet mission: a resumed run (its envs restored
    // with the split) ends with the weights of an unbroken one, and the
    // split changes what is learned.
    let mut cfg = tiny_config(12, 2048);
    cfg.maps = vec!["gen:8x8:floor:open:seed=1".into()];
    cfg.robots = 2;
    cfg.num_envs = 4;
    cfg.env.target_waypoints = true;
    cfg.territories = true;
    let train = |cfg: &TrainConfig| {
        let mut t = Trainer::new(cfg.clone()).unwrap();
        run_to_end(&mut t);
        t.learners()[0].net.flat_parameters().unwrap()
    };
    let unbroken = train(&cfg);
    let run = temp_run("territories");
    let resumed = resumed_after(&cfg, 3, &run);
    assert_eq!(
        resumed.learners()[0].net.flat_parameters().unwrap(),
        unbroken
    );
    std::fs::remove_dir_all(&run).unwrap();

    let mut whole_map = cfg.clone();
    whole_map.territories = false;
    assert_ne!(train(&whole_map), unbroken);
    for (robots, waypoints) in [(1, true), (2, false)] {
        let mut bad = cfg.clone();
        (bad.robots, bad.env.target_waypoints) = (robots, waypoints);
        let e = Trainer::new(bad).err().unwrap().to_string();
        assert!(e.contains("territories"), "{e}");
    }
    // Robots passing through each other train too; a lone robot has no
    // one to pass.
    let mut pass = cfg.clone();
    pass.pass_through = true;
    assert_ne!(train(&pass), unbroken);
    (pass.robots, pass.territories) = (1, false);
    let e = Trainer::new(pass).err().unwrap().to_string();
    assert!(e.contains("pass_through"), "{e}");
}

#[test]
fn level_replay_draws_maps_by_score_and_resumes_exactly() {
    // Six maps for two envs (and for two fleets of two robots): each next
    // map is drawn by its score. A resumed run (the sampler's scores and
    // draws restored from the checkpoint) ends with the weights of an
    // unbroken one, and differs from taking the maps in turn.
    let mut cfg = tiny_config(13, 2048);
    cfg.maps = vec!["gen:8x8:floor:open:seed=0..6".into()];
    cfg.num_envs = 2;
    cfg.env.action_set = auditrl_env::ActionSet::Compass;
    cfg.level_replay = Some(LevelReplayConfig::default());
    let mut fleet = cfg.clone();
    (fleet.robots, fleet.num_envs) = (2, 4);
    for (name, cfg) in [("levels", cfg), ("levels-fleet", fleet)] {
        let mut unbroken = Trainer::new(cfg.clone()).unwrap();
        run_to_end(&mut unbroken);
        let levels = unbroken.venv().level_replay().unwrap();
        let scored = (0..6).filter(|&m| levels.score(m).is_some()).count();
        assert_eq!(scored, 6, "{name}: every map has had an episode");
        let p = levels.replay_probabilities();
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-9, "{name}: {p:?}");
        let weights = unbroken.learner().net.flat_parameters().unwrap();
        let run = temp_run(name);
        let resumed = resumed_after(&cfg, 3, &run);
        assert_eq!(
            resumed.learner().net.flat_parameters().unwrap(),
            weights,
            "{name}"
        );
        assert_eq!(
            resumed.venv().level_replay(),
            unbroken.venv().level_replay()
        );
        std::fs::remove_dir_all(&run).unwrap();

        let mut in_turn = cfg.clone();
        in_turn.level_replay = None;
        let mut t = Trainer::new(in_turn).unwrap();
        run_to_end(&mut t);
        assert_ne!(
            t.learner().net.flat_parameters().unwrap(),
            weights,
            "{name}"
        );
    }
    // With no more maps than envs, each env keeps its map: nothing to draw.
    let mut one_map = tiny_config(13, 512);
    one_map.level_replay = Some(LevelReplayConfig::default());
    let e = Trainer::new(one_map).err().unwrap().to_string();
    assert!(e.contains("level_replay") && e.contains("more maps"), "{e}");
}

#[test]
fn each_bad_setting_is_refused_by_its_name_in_the_config_file() {
    type Spoil = fn(&mut TrainConfig);
    let cases: [(&str, Spoil); 8] = [
        ("num_envs", |c| c.num_envs = 0),
        ("num_steps", |c| c.num_steps = 0),
        ("gamma", |c| c.gamma = 1.5),
        ("gamma", |c| c.gamma = f32::NAN),
        ("gae_lambda", |c| c.gae_lambda = -0.1),
        ("env.reward.recall", |c| c.env.reward.recall = Some(0.0)),
        ("level_replay.temperature", |c| {
            c.level_replay = Some(LevelReplayConfig {
                temperature: 0.0,
                ..LevelReplayConfig::default()
            })
        }),
        ("level_replay.staleness", |c| {
            c.level_replay = Some(LevelReplayConfig {
                staleness: -0.5,
                ..LevelReplayConfig::default()
            })
        }),
    ];
    for (field, spoil) in cases {
        let mut c = tiny_config(3, 100);
        spoil(&mut c);
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains(&format!("`{field}`")), "{field}: {e}");
    }
}
