//! The MDP: every reward case through real steps, termination, truncation,
//! both action sets, both observation layouts against hand-written vectors,
//! the vectorised env, and bad input.

use std::sync::Arc;

use auditrl_env::{
    ActionSet, AuditEnv, Cell, EnvConfig, EnvError, GridMap, ObservationLayout, Trial, VecEnv,
};

/// 3 x 3, no outer walls, so moves can leave the map:
/// ```text
/// S1.
/// .#2
/// ...
/// ```
fn tiny() -> Arc<GridMap> {
    Arc::new(GridMap::parse("tiny", "S1.\n.#2\n...\n").unwrap())
}

fn env(config: EnvConfig) -> AuditEnv {
    AuditEnv::new(tiny(), config).unwrap()
}

// Paper action indices: a = 2p + S; p: 0 stay, 1 left (north), 2 forward
// (east), 3 right (south).
const STAY: usize = 0;
const STAY_SAMPLE: usize = 1;
const LEFT: usize = 2;
const FORWARD: usize = 4;
const FORWARD_SAMPLE: usize = 5;
const RIGHT: usize = 6;
const RIGHT_SAMPLE: usize = 7;

#[test]
fn every_reward_case_through_real_steps() {
    let mut e = env(EnvConfig::default());
    e.reset(Some(0));
    // Forward onto the 0.1 cell and sample: dirty + unique = +2.
    let t = e.step(FORWARD_SAMPLE).unwrap();
    assert_eq!(t.info.waypoint, Cell::new(0, 1));
    assert_eq!(
        (t.reward, t.info.terms.dirt, t.info.terms.unique),
        (2.0, 1.0, 1.0)
    );
    assert_eq!(t.info.score, Some(0.1));
    assert!(t.info.unique && t.info.truly_dirty && !t.info.collided);
    // Sample it again: dirty (+1) but a repeat (-1) = 0.
    let t = e.step(STAY_SAMPLE).unwrap();
    assert_eq!(
        (t.reward, t.info.terms.dirt, t.info.terms.unique),
        (0.0, 1.0, -1.0)
    );
    assert!(!t.info.unique);
    // Left = north from row 0: off the map, -10, the robot stays.
    let t = e.step(LEFT).unwrap();
    assert_eq!((t.reward, t.info.collided), (-10.0, true));
    assert_eq!(t.info.waypoint, Cell::new(0, 1));
    // Right = south into the obstacle at (1, 1): -10.
    let t = e.step(RIGHT).unwrap();
    assert_eq!((t.reward, t.info.collided), (-10.0, true));
    // Forward to (0, 2), clean, sample: clean unique = +1.
    let t = e.step(FORWARD_SAMPLE).unwrap();
    assert_eq!(
        (t.reward, t.info.terms.dirt, t.info.terms.unique),
        (1.0, 0.0, 1.0)
    );
    assert!(!t.info.truly_dirty);
    // Clean repeat: -1.
    let t = e.step(STAY_SAMPLE).unwrap();
    assert_eq!(t.reward, -1.0);
    // Idle steps: 0.
    let t = e.step(STAY).unwrap();
    assert_eq!((t.reward, t.info.score), (0.0, None));
    // Forward off the east edge: -10.
    assert_eq!(e.step(FORWARD).unwrap().reward, -10.0);
    let t = e.step(RIGHT_SAMPLE).unwrap();
    assert_eq!(t.info.waypoint, Cell::new(1, 2));
    assert_eq!(t.reward, 2.0);
    assert_eq!(
        t.info.episode_reward,
        2.0 + 0.0 - 10.0 - 10.0 + 1.0 - 1.0 + 0.0 - 10.0 + 2.0
    );
}

#[test]
fn clean_sample_option_costs_type_one_errors() {
    let mut c = EnvConfig::default();
    c.reward.clean_sample = -2.0;
    let mut e = env(c);
    e.step(FORWARD).unwrap();
    let t = e.step(FORWARD_SAMPLE).unwrap();
    assert_eq!((t.reward, t.info.terms.clean_sample), (-1.0, -2.0));
}

#[test]
fn the_recall_reward_pays_each_find_its_share_of_the_maps_dirt() {
    // One dirty cell east of the start on both maps; `few` has 2 dirty
    // cells in all, `many` 5. The envs cycle through both maps (one step
    // an episode), so a switch of maps must switch the pay too.
    let few = Arc::new(GridMap::parse("few", "S5.\n..5\n").unwrap());
    let many = Arc::new(GridMap::parse("many", "S55\n555\n").unwrap());
    let mut c = EnvConfig::default();
    c.reward.unique = 0.0;
    c.reward.recall = Some(10.0);
    c.episode.max_steps = 1;
    let mut v = VecEnv::new(&[few, many], 1, c).unwrap();
    v.reset(0);
    let mut seen = [false; 2];
    for _ in 0..6 {
        let map = v.map_indices()[0];
        v.step(&[FORWARD_SAMPLE]).unwrap();
        let want = if map == 0 { 10.0 / 2.0 } else { 10.0 / 5.0 };
        assert_eq!(v.rewards()[0], want, "map {map}");
        seen[map] = true;
    }
    assert_eq!(seen, [true, true]);
}

#[test]
fn terminates_at_the_reward_cap_and_truncates_at_the_step_limit() {
    let mut c = EnvConfig::default();
    c.episode.max_reward = 4.0;
    let mut e = env(c);
    let t = e.step(FORWARD_SAMPLE).unwrap();
    assert!(!t.terminated && !t.truncated);
    e.step(FORWARD).unwrap();
    let t = e.step(RIGHT_SAMPLE).unwrap();
    assert!(t.terminated && !t.truncated, "4 reached");
    assert!(matches!(e.step(STAY), Err(EnvError::EpisodeOver)));
    e.reset(None);
    assert_eq!(e.position(), Cell::new(0, 0));

    let mut c = EnvConfig::default();
    c.episode.max_steps = 3;
    let mut e = env(c);
    assert!(!e.step(STAY).unwrap().truncated);
    assert!(!e.step(STAY).unwrap().truncated);
    let t = e.step(STAY).unwrap();
    assert!(t.truncated && !t.terminated);
    // The paper's limits by default.
    let d = EnvConfig::default();
    assert_eq!((d.episode.max_reward, d.episode.max_steps), (10.0, 35));
}

#[test]
fn termination_wins_over_truncation_on_the_same_step() {
    let mut c = EnvConfig::default();
    c.episode.max_reward = 2.0;
    c.episode.max_steps = 1;
    let mut e = env(c);
    let t = e.step(FORWARD_SAMPLE).unwrap();
    assert!(t.terminated && !t.truncated);
}

#[test]
fn with_end_when_all_sampled_the_episode_ends_at_the_last_free_cell() {
    // Compass: 2 x move + sample; moves 1 north, 2 east, 3 south, 4 west.
    // A tour of the tiny map's 8 free cells, sampling each.
    let tour = [1, 5, 5, 7, 7, 9, 9, 3];
    let mut c = EnvConfig {
        action_set: ActionSet::Compass,
        ..EnvConfig::default()
    };
    c.episode = auditrl_env::EpisodeConfig::unlimited();
    for end in [false, true] {
        c.episode.end_when_all_sampled = end;
        let mut e = env(c);
        e.reset(Some(0));
        for (k, &a) in tour.iter().enumerate() {
            let t = e.step(a).unwrap();
            assert!(t.info.unique, "step {k}");
            assert_eq!(t.terminated, end && k == tour.len() - 1, "step {k}");
            assert_eq!(e.core().all_sampled(), k == tour.len() - 1);
        }
    }
    // Cells other robots sampled count; a snapshot keeps the count, and
    // one that says an obstacle was sampled is refused.
    let mut e = env(c);
    e.reset(Some(0));
    let map = tiny();
    let mut obs = e.observation().to_vec();
    let mut core = e.core().clone();
    for cell in map.free_cells().filter(|&x| x != Cell::new(0, 1)) {
        core.mark_sampled(cell, 0.0, &mut obs);
    }
    assert!(
        !core.mark_sampled(Cell::new(1, 1), 0.5, &mut obs),
        "an obstacle"
    );
    assert!(!core.all_sampled());
    let snap = core.snapshot();
    let t = core.step_into(5, &mut obs).unwrap();
    assert!(t.terminated && core.all_sampled());
    let mut restored = env(c).core().clone();
    restored.restore(&snap, &mut obs).unwrap();
    assert!(!restored.all_sampled());
    assert!(restored.step_into(5, &mut obs).unwrap().terminated);
    let mut bad = snap.clone();
    bad.sampled.push((map.index(Cell::new(1, 1)) as u32, 0.5));
    let err = restored.restore(&bad, &mut obs).unwrap_err().to_string();
    assert!(err.contains("does not fit"), "{err}");
    // Off by default, and absent from a config that does not set it.
    assert!(!EnvConfig::default().episode.end_when_all_sampled);
    let text = toml::to_string(&EnvConfig::default()).unwrap();
    assert!(!text.contains("end_when_all_sampled"), "{text}");
    let e = toml::from_str::<EnvConfig>("[episode]\nend_when_all_sampled = true\n").unwrap();
    assert!(e.episode.end_when_all_sampled);
}

#[test]
fn compass_moves_and_west() {
    let c = EnvConfig {
        action_set: ActionSet::Compass,
        ..EnvConfig::default()
    };
    let mut e = env(c);
    assert_eq!(e.num_actions(), 10);
    // p: 0 stay, 1 N, 2 E, 3 S, 4 W.
    assert!(e.step(2).unwrap().info.collided, "north off the map");
    assert_eq!(e.step(4).unwrap().info.waypoint, Cell::new(0, 1));
    assert_eq!(e.step(8).unwrap().info.waypoint, Cell::new(0, 0), "west");
    assert!(e.step(8).unwrap().info.collided, "west off the map");
    assert_eq!(e.step(6).unwrap().info.waypoint, Cell::new(1, 0), "south");
    assert!(e.step(4).unwrap().info.collided, "east into the obstacle");
    let t = e.step(9).unwrap();
    assert!(t.info.collided && t.info.action.sample);
}

#[test]
fn action_out_of_range_is_an_error_naming_the_set() {
    let mut e = env(EnvConfig::default());
    let msg = e.step(8).unwrap_err().to_string();
    assert!(
        msg.contains("action 8") && msg.contains("paper") && msg.contains("0 to 7"),
        "{msg}"
    );
    // Nothing changed.
    assert_eq!(e.position(), Cell::new(0, 0));
    assert_eq!(e.core().steps(), 0);
}

#[test]
fn global_observation_matches_hand_written_vector() {
    let mut e = env(EnvConfig::default());
    let obs = e.reset(Some(0)).to_vec();
    #[rustfmt::skip]
    let expect0 = vec![
        0., 0., 0.,  0., 1., 0.,  0., 0., 0., // obstacles
        0., 0., 0.,  0., 0., 0.,  0., 0., 0., // sampled
        0., 0.,                               // col / 2, row / 2
    ];
    assert_eq!(obs, expect0);
    e.step(FORWARD_SAMPLE).unwrap(); // (0,1), score 0.1
    e.step(FORWARD).unwrap(); // (0,2)
    e.step(RIGHT_SAMPLE).unwrap(); // (1,2), score 0.2
    #[rustfmt::skip]
    let expect = vec![
        0., 0., 0.,  0., 1., 0.,  0., 0., 0.,
        0., 0.55, 0.,  0., 0., 0.6,  0., 0., 0.,
        1.0, 0.5,
    ];
    assert_eq!(e.observation(), &expect[..]);
    // A sampled clean cell shows as 0.5, not as unsampled 0.
    e.step(RIGHT).unwrap(); // (2,2)
    let t = e.step(STAY_SAMPLE).unwrap();
    assert_eq!(t.obs[9 + 8], 0.5);
    // The paper's 7x7 maps give the paper's 100 floats.
    let p = AuditEnv::new(
        Arc::new(auditrl_env::load_map("paper-1").unwrap()),
        EnvConfig::default(),
    )
    .unwrap();
    assert_eq!(p.obs_dim(), 100);
}

#[test]
fn egocentric_observation_matches_hand_written_vector() {
    let c = EnvConfig {
        observation: ObservationLayout::Egocentric { k: 3 },
        ..EnvConfig::default()
    };
    let mut e = env(c);
    assert_eq!(e.obs_dim(), 2 * 9 + 2);
    #[rustfmt::skip]
    let at_start = vec![
        1., 1., 1.,  1., 0., 0.,  1., 0., 1., // window obstacles (off-map = 1)
        0., 0., 0.,  0., 0., 0.,  0., 0., 0., // window sampled
        0., 0.,
    ];
    assert_eq!(e.reset(Some(0)), &at_start[..]);
    let t = e.step(FORWARD_SAMPLE).unwrap(); // at (0,1), sampled 0.1
    #[rustfmt::skip]
    let expect = vec![
        1., 1., 1.,  0., 0., 0.,  0., 1., 0.,
        0., 0., 0.,  0., 0.55, 0.,  0., 0., 0.,
        0.5, 0.,
    ];
    assert_eq!(t.obs, &expect[..]);
    // Staying and sampling again changes nothing; moving re-centres.
    let t = e.step(STAY_SAMPLE).unwrap();
    assert_eq!(t.obs, &expect[..]);
    e.step(FORWARD).unwrap(); // (0,2)
    let t = e.step(RIGHT).unwrap(); // (1,2)
    #[rustfmt::skip]
    let expect = vec![
        0., 0., 1.,  1., 0., 1.,  0., 0., 1.,
        0.55, 0., 0.,  0., 0., 0.,  0., 0., 0.,
        1.0, 0.5,
    ];
    assert_eq!(t.obs, &expect[..]);
    // A 7 window on a 3x3 map: a frame of off-map obstacles.
    let c = EnvConfig {
        observation: ObservationLayout::Egocentric { k: 7 },
        ..EnvConfig::default()
    };
    let e = env(c);
    assert_eq!(e.obs_dim(), 100);
    let o = e.observation();
    assert_eq!(o[..49].iter().filter(|&&v| v == 1.0).count(), 49 - 8);
}

#[test]
fn incremental_observations_equal_full_rewrites() {
    // After any sequence, the incrementally kept observation equals one
    // written from scratch (a fresh env replaying the same actions, read
    // right after each step, is compared against `write_full`).
    use auditrl_env::observation::ObservationEncoder;
    use rand::{Rng, SeedableRng};
    let map = Arc::new(auditrl_env::load_map("gen:9x8:clusters:rooms:seed=4").unwrap());
    for (layout, regions) in [
        (ObservationLayout::Global, 0),
        (ObservationLayout::Egocentric { k: 5 }, 0),
        (ObservationLayout::Global, 3),
        (ObservationLayout::Egocentric { k: 5 }, 2),
    ] {
        let c = EnvConfig {
            observation: layout,
            action_set: ActionSet::Compass,
            summary_regions: regions,
            ..EnvConfig::default()
        };
        let mut e = AuditEnv::new(map.clone(), c).unwrap();
        let enc = ObservationEncoder::new(layout, &map).with_summary(&map, regions);
        let mut full = vec![0.0; e.obs_dim()];
        let mut rng = rand::rngs::SmallRng::seed_from_u64(9);
        for _ in 0..2000 {
            if e.core().is_done() {
                e.reset(None);
            }
            e.step(rng.random_range(0..10)).unwrap();
            enc.write_full(e.core().sampled_channel(), e.position(), &mut full);
            assert_eq!(e.observation(), &full[..], "{layout}");
        }
    }
}

#[test]
fn unknown_config_field_and_bad_values_are_refused() {
    let e = toml::from_str::<EnvConfig>("[reward]\ndirtt = 2.0\n").unwrap_err();
    assert!(e.to_string().contains("dirtt"), "{e}");
    let e = toml::from_str::<EnvConfig>("observation = \"egocentric:4\"\n").unwrap_err();
    assert!(e.to_string().contains("odd"), "{e}");
    let e = toml::from_str::<EnvConfig>("action_set = \"hex\"\n").unwrap_err();
    assert!(e.to_string().contains("hex"), "{e}");
    let c: EnvConfig =
        toml::from_str("action_set = \"compass\"\n[reward]\ncollision = -5.0\n").unwrap();
    assert_eq!(
        (c.action_set, c.reward.collision, c.reward.dirt),
        (ActionSet::Compass, -5.0, 1.0)
    );
    let mut c = EnvConfig::default();
    c.episode.max_steps = 0;
    let e = AuditEnv::new(tiny(), c).unwrap_err().to_string();
    assert!(e.contains("episode.max_steps"), "{e}");
    // Round trip of the resolved config through TOML and JSON.
    let d = EnvConfig::default();
    assert_eq!(
        toml::from_str::<EnvConfig>(&toml::to_string(&d).unwrap()).unwrap(),
        d
    );
    assert_eq!(
        serde_json::from_str::<EnvConfig>(&serde_json::to_string(&d).unwrap()).unwrap(),
        d
    );
}

#[test]
fn vec_env_matches_single_envs_and_resets_automatically() {
    let maps: Vec<_> = ["paper-1", "paper-2", "paper-3"]
        .iter()
        .map(|n| Arc::new(auditrl_env::load_map(n).unwrap()))
        .collect();
    let c = EnvConfig::default();
    let n = 5;
    let mut v = VecEnv::new(&maps, n, c).unwrap();
    v.reset(42);
    let mut singles: Vec<AuditEnv> = (0..n)
        .map(|i| {
            let mut e = AuditEnv::new(maps[i % 3].clone(), c).unwrap();
            e.reset(Some(auditrl_env::vec_env::env_seed(42, i)));
            e
        })
        .collect();
    let d = v.obs_dim();
    let mut dones = 0;
    for t in 0..300 {
        let actions: Vec<usize> = (0..n).map(|i| (t * 7 + i * 3) % 8).collect();
        v.step(&actions).unwrap();
        for (i, e) in singles.iter_mut().enumerate() {
            let tr = e.step(actions[i]).unwrap();
            let (r, term, trunc, obs) = (tr.reward, tr.terminated, tr.truncated, tr.obs.to_vec());
            assert_eq!(v.rewards()[i], r);
            assert_eq!((v.terminated()[i], v.truncated()[i]), (term, trunc));
            if term || trunc {
                dones += 1;
                assert_eq!(&v.final_observations()[i * d..(i + 1) * d], &obs[..]);
                let first = e.reset(None).to_vec();
                assert_eq!(&v.observations()[i * d..(i + 1) * d], &first[..]);
            } else {
                assert_eq!(&v.observations()[i * d..(i + 1) * d], &obs[..]);
            }
        }
    }
    assert!(dones > 10);
    // A bad action in the batch: an error naming the env, and nothing moved.
    let before = v.observations().to_vec();
    let e = v.step(&[0, 0, 99, 0, 0]).unwrap_err().to_string();
    assert!(e.contains("env 2") && e.contains("99"), "{e}");
    assert_eq!(v.observations(), &before[..]);
    assert!(v.step(&[0, 0]).is_err());
}

#[test]
fn vec_env_refuses_maps_of_different_observation_size() {
    let a = Arc::new(auditrl_env::load_map("paper-1").unwrap());
    let b = Arc::new(auditrl_env::load_map("gen:9x9:seed=1").unwrap());
    let c = EnvConfig {
        action_set: ActionSet::Compass,
        ..EnvConfig::default()
    };
    let e = VecEnv::new(&[a.clone(), b.clone()], 2, c)
        .unwrap_err()
        .to_string();
    assert!(e.contains("egocentric"), "{e}");
    let c = EnvConfig {
        observation: ObservationLayout::Egocentric { k: 5 },
        ..c
    };
    assert!(VecEnv::new(&[a, b], 2, c).is_ok());
}

#[test]
fn trial_of_a_hand_made_episode() {
    let map = tiny();
    let c = EnvConfig::default();
    let mut e = AuditEnv::new(map.clone(), c).unwrap();
    let mut trial = Trial::new(&map, &c);
    // (0,1) dirty sampled: Success; (0,2) clean skipped: Success;
    // (1,2) dirty skipped: Type-II; (2,2) clean sampled: Type-I;
    // (2,1) clean, blocked move south (off map), skipped: Success.
    for a in [FORWARD_SAMPLE, FORWARD, RIGHT, RIGHT_SAMPLE] {
        trial.record(&e.step(a).unwrap().info);
    }
    let t = e.step(RIGHT).unwrap(); // south off the map from (2,2)
    trial.record(&t.info);
    use auditrl_env::Outcome::*;
    let outcomes: Vec<_> = trial.waypoints.iter().map(|w| w.outcome).collect();
    assert_eq!(outcomes, vec![Success, Success, TypeII, TypeI, Success]);
    assert_eq!(trial.successes(), 3);
    assert_eq!((trial.type_i_errors(), trial.type_ii_errors()), (1, 1));
    assert_eq!(trial.decision_accuracy(), Some(0.6));
    // Dirty cells on the map: (0,1) and (1,2); one sampled.
    assert_eq!(trial.recall(), Some(0.5));
    assert_eq!(trial.precision(), Some(0.5));
    // Path: 1 + 1 + 1 + 1 + 0 metres.
    assert!((trial.path_length_m - 4.0).abs() < 1e-9);
    // 4 m at 0.25 m/s + 2 samples x 5 s.
    assert!((trial.time_taken_s() - 26.0).abs() < 1e-9);
    assert_eq!(trial.waypoints[0].location, (1.5, 2.5));
    let md = trial.to_markdown();
    assert!(
        md.contains("| W2 | (2.50, 1.50) | Not sample | Type-II error |"),
        "{md}"
    );
    assert!(md.contains("Accuracy of decision | 60.0 %"), "{md}");
    let csv = trial.to_csv();
    assert_eq!(csv.lines().count(), 6);
    assert!(csv
        .lines()
        .nth(1)
        .unwrap()
        .starts_with("0,0,1,1.500,2.500,Sample,Success,0.100,false"));
    assert!(csv.lines().nth(5).unwrap().ends_with(",true"));
}

#[test]
fn skipping_a_cell_already_sampled_is_a_success() {
    let map = tiny();
    let c = EnvConfig {
        action_set: ActionSet::Compass,
        ..EnvConfig::default()
    };
    let mut e = AuditEnv::new(map.clone(), c).unwrap();
    let mut trial = Trial::new(&map, &c);
    // Compass: 5 = east + sample, 8 = west, 4 = east.
    for a in [5, 8, 4] {
        trial.record(&e.step(a).unwrap().info);
    }
    use auditrl_env::Outcome::*;
    let outcomes: Vec<_> = trial.waypoints.iter().map(|w| w.outcome).collect();
    // (0,1) sampled dirty; back to (0,0); over (0,1) again, skipped: known.
    assert_eq!(outcomes, vec![Success, Success, Success]);
    assert_eq!(trial.type_ii_errors(), 0);
}

#[test]
fn vec_env_snapshot_restores_exactly() {
    use rand::{Rng, SeedableRng};
    let maps: Vec<_> = ["paper-1", "paper-4"]
        .iter()
        .map(|n| Arc::new(auditrl_env::load_map(n).unwrap()))
        .collect();
    let mut c = EnvConfig::default();
    c.sensor.noise_sigma = 0.2;
    let mut a = VecEnv::new(&maps, 4, c).unwrap();
    a.reset(5);
    let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
    let mut act = |_: usize| -> Vec<usize> { (0..4).map(|_| rng.random_range(0..8)).collect() };
    for t in 0..50 {
        a.step(&act(t)).unwrap();
    }
    let snap = a.snapshot();
    let mut b = VecEnv::new(&maps, 4, c).unwrap();
    b.restore(&snap).unwrap();
    assert_eq!(a.observations(), b.observations());
    for t in 0..200 {
        let acts = act(t);
        a.step(&acts).unwrap();
        b.step(&acts).unwrap();
        assert_eq!(a.observations(), b.observations());
        assert_eq!(a.rewards(), b.rewards());
    }
    let mut wrong = snap.clone();
    wrong.envs[1].position = Cell::new(0, 0);
    let e = b.restore(&wrong).unwrap_err().to_string();
    assert!(e.contains("env 1") && e.contains("not a free cell"), "{e}");
}

/// Seven generated 8x8 maps and a config whose observation fits them all.
fn seven_map_pool() -> (Vec<Arc<GridMap>>, EnvConfig) {
    let maps = auditrl_env::load_maps("gen:8x8:clusters:seed=0..7")
        .unwrap()
        .into_iter()
        .map(Arc::new)
        .collect();
    let c = EnvConfig {
        action_set: ActionSet::Compass,
        observation: ObservationLayout::Egocentric { k: 5 },
        ..EnvConfig::default()
    };
    (maps, c)
}

#[test]
fn with_more_maps_than_envs_every_map_is_used_and_snapshots_hold() {
    use rand::{Rng, SeedableRng};
    let (maps, c) = seven_map_pool();
    let mut v = VecEnv::new(&maps, 3, c).unwrap();
    v.reset(1);
    let mut seen = std::collections::BTreeSet::new();
    let mut rng = rand::rngs::SmallRng::seed_from_u64(2);
    let mut snap = None;
    for t in 0..400 {
        let acts: Vec<usize> = (0..3).map(|_| rng.random_range(0..10)).collect();
        v.step(&acts).unwrap();
        seen.extend(v.map_indices().iter().copied());
        for (i, e) in v.envs().iter().enumerate() {
            assert_eq!(e.map().name, maps[v.map_indices()[i]].name);
        }
        if t == 100 {
            snap = Some(v.clone());
        }
    }
    assert_eq!(seen.len(), 7, "{seen:?}");
    // A restored copy continues identically.
    let mut a = snap.unwrap();
    let mut b = VecEnv::new(&maps, 3, c).unwrap();
    b.restore(&a.snapshot()).unwrap();
    for _ in 0..300 {
        let acts: Vec<usize> = (0..3).map(|_| rng.random_range(0..10)).collect();
        a.step(&acts).unwrap();
        b.step(&acts).unwrap();
        assert_eq!(a.observations(), b.observations());
        assert_eq!(a.map_indices(), b.map_indices());
    }
}

#[test]
fn with_level_replay_next_maps_are_drawn_by_score_and_snapshots_hold() {
    use auditrl_env::level_replay::LevelReplayConfig;
    use rand::{Rng, SeedableRng};
    let (maps, mut c) = seven_map_pool();
    c.episode.max_steps = 10;
    let mut v = VecEnv::new(&maps, 3, c).unwrap();
    v.set_level_replay(LevelReplayConfig::default(), 5).unwrap();
    v.reset(1);
    let mut rng = rand::rngs::SmallRng::seed_from_u64(2);
    let step = |v: &mut VecEnv, rng: &mut rand::rngs::SmallRng| {
        let before = v.map_indices().to_vec();
        let acts: Vec<usize> = (0..3).map(|_| rng.random_range(0..10)).collect();
        v.step(&acts).unwrap();
        // A learner's score: here map 6 is the one it mispredicts most.
        for (e, &m) in before.iter().enumerate() {
            let done = v.terminated()[e] || v.truncated()[e];
            let score = if m == 6 { 5.0 } else { 0.1 * m as f32 };
            v.level_replay_mut().unwrap().observe(e, m, score, done);
        }
        for (i, e) in v.envs().iter().enumerate() {
            assert_eq!(e.map().name, maps[v.map_indices()[i]].name);
        }
    };
    for _ in 0..200 {
        step(&mut v, &mut rng);
    }
    let levels = v.level_replay().unwrap();
    assert!((0..7).all(|m| levels.score(m).is_some()), "every map seen");
    // Once every map is seen, the top-scored one is drawn most.
    let mut on_six = 0;
    let mut a = v.clone();
    for _ in 0..300 {
        step(&mut v, &mut rng);
        on_six += v.map_indices().iter().filter(|&&m| m == 6).count();
    }
    assert!(on_six > 600, "map 6 in {on_six} of 900 env steps");
    // A restored copy draws what the original draws.
    let mut b = VecEnv::new(&maps, 3, c).unwrap();
    b.set_level_replay(LevelReplayConfig::default(), 5).unwrap();
    b.restore(&a.snapshot()).unwrap();
    let mut rng_b = rng.clone();
    for _ in 0..100 {
        step(&mut a, &mut rng);
        step(&mut b, &mut rng_b);
        assert_eq!(a.observations(), b.observations());
        assert_eq!(a.map_indices(), b.map_indices());
    }
    assert_eq!(a.level_replay(), b.level_replay());
    // A snapshot and a batch that disagree on level replay are refused.
    let mut plain = VecEnv::new(&maps, 3, c).unwrap();
    let e = plain.restore(&a.snapshot()).unwrap_err().to_string();
    assert!(e.contains("level replay"), "{e}");
    let e = b.restore(&plain.snapshot()).unwrap_err().to_string();
    assert!(e.contains("level replay"), "{e}");
    // Without more maps than envs there is nothing to draw.
    let mut few = VecEnv::new(&maps, 7, c).unwrap();
    let e = few
        .set_level_replay(LevelReplayConfig::default(), 5)
        .unwrap_err()
        .to_string();
    assert!(e.contains("level_replay"), "{e}");
}

#[test]
fn relocate_and_mark_sampled_keep_the_observation_exact() {
    // Deployment moves the robot to where its localisation says it is
    // (jumps of any length) and marks the scores it reports: the kept
    // observation equals one written from scratch, and a jump into an
    // obstacle or off the map is refused.
    use auditrl_env::observation::ObservationEncoder;
    use auditrl_env::EnvCore;
    use rand::{Rng, SeedableRng};
    let map = Arc::new(auditrl_env::load_map("gen:9x8:clusters:rooms:seed=4").unwrap());
    let free: Vec<Cell> = map.free_cells().collect();
    for layout in [
        ObservationLayout::Global,
        ObservationLayout::Egocentric { k: 5 },
    ] {
        let c = EnvConfig {
            observation: layout,
            action_set: ActionSet::Compass,
            ..EnvConfig::default()
        };
        let mut e = EnvCore::new(map.clone(), c).unwrap();
        let mut obs = vec![0.0; e.obs_dim()];
        e.reset_into(Some(1), &mut obs);
        let enc = ObservationEncoder::new(layout, &map);
        let mut full = vec![0.0; e.obs_dim()];
        let mut rng = rand::rngs::SmallRng::seed_from_u64(3);
        for _ in 0..500 {
            let cell = free[rng.random_range(0..free.len())];
            e.relocate(cell, &mut obs).unwrap();
            if rng.random_bool(0.5) {
                e.mark_sampled(cell, rng.random_range(0.0..1.0), &mut obs);
            }
            enc.write_full(e.sampled_channel(), e.position(), &mut full);
            assert_eq!(obs, full, "{layout}");
        }
        let wall = map.cells().find(|&c| map.is_obstacle(c)).unwrap();
        assert!(e.relocate(wall, &mut obs).is_err());
        assert!(e.relocate(Cell::new(99, 0), &mut obs).is_err());
    }
}

#[test]
fn the_action_mask_forbids_known_obstacles_edges_and_sampled_cells() {
    // Compass set: p 0 stay, 1 north, 2 east, 3 south, 4 west; a = 2p + S.
    let config = EnvConfig {
        action_set: ActionSet::Compass,
        ..EnvConfig::default()
    };
    let mut e = env(config);
    e.reset(Some(0));
    let mut mask = vec![false; 10];
    e.core().action_mask(&mut mask);
    // At (0, 0): north and west leave the map; stay and east and south are
    // free, and nothing is sampled yet.
    let want = [
        true, true, false, false, true, true, true, true, false, false,
    ];
    assert_eq!(mask, want);
    // Sample here, step east onto (0, 1): sampling the start cell again
    // (west + sample) is out; south is the obstacle.
    e.step(1).unwrap();
    e.step(4).unwrap();
    e.core().action_mask(&mut mask);
    let want = [
        true, true, false, false, true, true, false, false, true, false,
    ];
    assert_eq!(mask, want);
    // Cells sampled by another robot count the same.
    let mut obs = e.observation().to_vec();
    let mut core = e.core().clone();
    core.mark_sampled(Cell::new(0, 2), 0.0, &mut obs);
    core.action_mask(&mut mask);
    assert!(mask[4] && !mask[5], "east allowed, sampling there not");
    // The vectorised env gives the same masks, row by row.
    let v = VecEnv::new(&[tiny()], 2, config).unwrap();
    let mut rows = vec![false; 20];
    v.action_masks(&mut rows);
    assert_eq!(
        &rows[..10],
        &[true, true, false, false, true, true, true, true, false, false]
    );
    assert_eq!(rows[..10], rows[10..]);
}

#[test]
fn steps_take_mission_seconds_and_a_time_budget_truncates() {
    // 1 m cells, 0.25 m/s, 5 s per sample: a move 4 s, a move and a
    // sample 9 s, a stay or a blocked move 1 s, a sample in place 5 s.
    let mut c = EnvConfig {
        action_set: ActionSet::Compass,
        ..EnvConfig::default()
    };
    c.episode.max_reward = f32::MAX;
    c.episode.max_steps = 100;
    c.episode.max_seconds = Some(20.0);
    let mut e = env(c);
    e.reset(Some(0));
    let mut t = Vec::new();
    for a in [4, 5, 0, 2, 1] {
        // east, east + sample, stay, north (off the map), stay + sample
        let s = e.step(a).unwrap();
        t.push((s.info.seconds, s.truncated));
    }
    assert_eq!(
        t,
        [
            (4.0, false),
            (9.0, false),
            (1.0, false),
            (1.0, false),
            (5.0, true)
        ]
    );
    assert_eq!(e.core().elapsed(), 20.0);
    // Snapshots keep the clock.
    let mut e = env(c);
    e.reset(Some(0));
    e.step(5).unwrap();
    let snap = e.core().snapshot();
    let other = env(c);
    let mut obs = other.observation().to_vec();
    let mut core = other.core().clone();
    core.restore(&snap, &mut obs).unwrap();
    assert_eq!(core.elapsed(), 9.0);
    // A budget of zero or below, or not a number, is refused by name.
    for bad in [0.0, -3.0, f32::NAN] {
        c.episode.max_seconds = Some(bad);
        let err = AuditEnv::new(tiny(), c).unwrap_err().to_string();
        assert!(err.contains("episode.max_seconds"), "{err}");
    }
    let e = toml::from_str::<EnvConfig>("[episode]\nmax_seconds = 600.0\n").unwrap();
    assert_eq!(e.episode.max_seconds, Some(600.0));
}

#[test]
fn the_region_summary_shows_what_is_sampled_and_found_per_region() {
    // The tiny map in 2 x 2 regions (region of a row: row * 2 / 3): rows
    // 0-1 | 2, cols 0-1 | 2. Free cells per region: 3, 2, 2, 1.
    let c = EnvConfig {
        action_set: ActionSet::Compass,
        observation: ObservationLayout::Egocentric { k: 1 },
        summary_regions: 2,
        ..EnvConfig::default()
    };
    let mut e = env(c);
    e.reset(Some(0));
    assert_eq!(e.obs_dim(), 2 + 8 + 2);
    assert_eq!(&e.observation()[2..10], &[0.0; 8]);
    // Sample the start (clean), then east onto the 0.1 cell and sample it:
    // region 0 has 2 of its 3 cells sampled and 0.1 of dirt over 3 cells.
    e.step(1).unwrap();
    e.step(5).unwrap();
    let summary = &e.observation()[2..10];
    assert!((summary[0] - 2.0 / 3.0).abs() < 1e-6, "{summary:?}");
    assert_eq!(summary[1..4], [0.0, 0.0, 0.0]);
    assert!((summary[4] - 0.1 / 3.0).abs() < 1e-6, "{summary:?}");
    assert_eq!(summary[5..], [0.0, 0.0, 0.0]);
    let mut bad = c;
    bad.summary_regions = 17;
    let err = AuditEnv::new(tiny(), bad).unwrap_err().to_string();
    assert!(err.contains("summary_regions"), "{err}");
}

#[test]
fn target_waypoints_walk_a_shortest_path_and_sample_the_target() {
    // 5 x 4 with an inner wall: from S the only corner left, (1, 3), is
    // four moves away around the wall.
    use auditrl_env::targets::{TargetFinder, BASE_RULES as TARGET_RULES, TARGET_FEATURES};
    let map = Arc::new(GridMap::parse("t", "#####\n#S#.#\n#...#\n#####\n").unwrap());
    let c = EnvConfig {
        mask_actions: true,
        ..target_config(3, false)
    };
    let mut e = AuditEnv::new(map.clone(), c).unwrap();
    assert_eq!(e.num_actions(), 10 + TARGET_RULES);
    assert_eq!(e.obs_dim(), 2 * 9 + 2 + TARGET_RULES * TARGET_FEATURES);
    e.reset(Some(0));
    let mut mask = vec![false; e.num_actions()];
    e.core().action_mask(&mut mask);
    // While targets are left, only target actions; no dirt found yet, so
    // no next-to-dirt target.
    assert!(mask[..10].iter().all(|&m| !m), "{mask:?}");
    assert_eq!(&mask[10..], &[true, true, true, false, true]);
    // `nearest` five times samples the five free cells, one per arrival.
    let mut samples = Vec::new();
    for _ in 0..9 {
        if e.core().targets()[0].is_none() {
            break;
        }
        let t = e.step(10).unwrap();
        assert!(!t.info.collided);
        if t.info.score.is_some() {
            samples.push(t.info.waypoint);
        }
    }
    let free: Vec<_> = map.free_cells().collect();
    assert_eq!(samples.len(), free.len(), "{samples:?}");
    assert!(free.iter().all(|&c| e.core().is_sampled(c)));
    // All done: only the moves' mask is left (stay allowed).
    e.core().action_mask(&mut mask);
    assert!(mask[0] && mask[10..].iter().all(|&m| !m));
    // A rule without a target stays.
    assert_eq!(e.core().resolve_action(10 + 3), 0);
    // The features of a fresh finder on the same state agree (none left).
    let mut f = TargetFinder::new(&map, false);
    let t = f.find(
        &map,
        e.position(),
        e.core().sampled_channel(),
        &c.sensor,
        ActionSet::Compass.deltas(),
    );
    assert_eq!(&t, e.core().targets());
}

#[test]
fn target_features_stay_exact_through_steps_relocations_and_shared_samples() {
    // The kept features equal a fresh env's after restoring the same state.
    use auditrl_env::EnvCore;
    use rand::{Rng, SeedableRng};
    let map = Arc::new(auditrl_env::load_map("gen:9x8:clusters:rooms:seed=4").unwrap());
    let free: Vec<Cell> = map.free_cells().collect();
    for (yields, likely, chance) in [
        (false, false, false),
        (true, false, true),
        (true, true, false),
    ] {
        let c = EnvConfig {
            summary_regions: 2,
            robots_channel: true,
            target_likely: likely,
            target_chance: chance,
            target_rate: chance,
            ..target_config(5, yields)
        };
        let mut e = EnvCore::new(map.clone(), c).unwrap();
        let mut fresh = EnvCore::new(map.clone(), c).unwrap();
        let mut obs = vec![0.0; e.obs_dim()];
        let mut full = vec![0.0; e.obs_dim()];
        e.reset_into(Some(1), &mut obs);
        let mut rng = rand::rngs::SmallRng::seed_from_u64(5);
        for _ in 0..600 {
            match rng.random_range(0..3) {
                0 => {
                    let cell = free[rng.random_range(0..free.len())];
                    e.mark_sampled(cell, rng.random_range(0.0..1.0), &mut obs);
                }
                1 => e
                    .relocate(free[rng.random_range(0..free.len())], &mut obs)
                    .unwrap(),
                _ => {
                    if e.is_done() {
                        e.reset_into(None, &mut obs);
                    }
                    e.step_into(rng.random_range(0..e.num_actions()), &mut obs)
                        .unwrap();
                }
            }
            fresh.restore(&e.snapshot(), &mut full).unwrap();
            assert_eq!(obs, full);
            assert_eq!(fresh.targets(), e.targets());
        }
    }
}

#[test]
fn target_yields_show_what_each_kind_of_cell_gave() {
    // 3 x 4 room: corners (2+ walls) at the four ends, the rest by a wall.
    use auditrl_env::targets::{BASE_RULES as TARGET_RULES, TARGET_FEATURES, YIELD_FEATURES};
    use auditrl_env::EnvCore;
    let map = Arc::new(GridMap::parse("t", "######\n#S...#\n#....#\n######\n").unwrap());
    let c = target_config(3, true);
    let mut e = EnvCore::new(map.clone(), c).unwrap();
    assert_eq!(
        e.obs_dim(),
        2 * 9 + 2 + TARGET_RULES * TARGET_FEATURES + YIELD_FEATURES
    );
    let mut obs = vec![0.0; e.obs_dim()];
    e.reset_into(Some(0), &mut obs);
    // Two of the four corners sampled, one dirty; one of the four others,
    // clean. No open floor on this map.
    e.mark_sampled(Cell::new(1, 1), 0.0, &mut obs);
    e.mark_sampled(Cell::new(2, 4), 0.8, &mut obs);
    e.mark_sampled(Cell::new(1, 2), 0.0, &mut obs);
    let end = obs.len() - 2;
    assert_eq!(
        &obs[end - YIELD_FEATURES..end],
        &[0.0, 0.25, 0.5, 0.0, 0.0, 0.5]
    );
    // Yields without target waypoints are refused by name.
    let bad = EnvConfig {
        target_yields: true,
        ..EnvConfig::default()
    };
    let err = EnvCore::new(map, bad).unwrap_err().to_string();
    assert!(err.contains("target_yields"), "{err}");
}

#[test]
fn target_clustering_tells_dirt_in_blobs_from_dirt_strewn_uniformly() {
    use auditrl_env::targets::{CLUSTER_FEATURES, YIELD_FEATURES};
    use auditrl_env::EnvCore;
    let text = "#######\n#S....#\n#.....#\n#.....#\n#######\n";
    let map = Arc::new(GridMap::parse("t", text).unwrap());
    let c = EnvConfig {
        target_clustering: true,
        ..target_config(3, true)
    };
    let mut e = EnvCore::new(map.clone(), c).unwrap();
    let plain = EnvCore::new(map.clone(), target_config(3, true)).unwrap();
    assert_eq!(e.obs_dim(), plain.obs_dim() + CLUSTER_FEATURES);
    let mut obs = vec![0.0; e.obs_dim()];
    e.reset_into(Some(0), &mut obs);
    let end = obs.len() - 2;
    let clustering = |obs: &[f32]| obs[end - CLUSTER_FEATURES..end].to_vec();
    // Nothing sampled, or a sample with no sampled neighbour: no group.
    assert_eq!(clustering(&obs), vec![0.0; 4]);
    e.mark_sampled(Cell::new(1, 1), 0.8, &mut obs);
    assert_eq!(clustering(&obs), vec![0.0; 4]);
    // Two dirty finds side by side and a clean one next to them: next to
    // a dirty find, 2 of 3 dirty; two clean finds apart from them, next
    // to clean ones only: 0 of 2.
    e.mark_sampled(Cell::new(1, 2), 0.8, &mut obs);
    e.mark_sampled(Cell::new(2, 3), 0.0, &mut obs);
    e.mark_sampled(Cell::new(3, 5), 0.0, &mut obs);
    e.mark_sampled(Cell::new(3, 4), 0.0, &mut obs);
    let got = clustering(&obs);
    let want = [2.0 / 3.0, 0.0, 3.0 / 8.0, 2.0 / 7.0];
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-6, "{got:?} against {want:?}");
    }
    // The yields before them are those of the plain config.
    let mut p = plain;
    let mut plain_obs = vec![0.0; p.obs_dim()];
    p.reset_into(Some(0), &mut plain_obs);
    for (cell, v) in [
        ((1, 1), 0.8),
        ((1, 2), 0.8),
        ((2, 3), 0.0),
        ((3, 5), 0.0),
        ((3, 4), 0.0),
    ] {
        p.mark_sampled(Cell::new(cell.0, cell.1), v, &mut plain_obs);
    }
    let yields = |o: &[f32], end: usize| o[end - YIELD_FEATURES..end].to_vec();
    assert_eq!(
        yields(&obs, end - CLUSTER_FEATURES),
        yields(&plain_obs, plain_obs.len() - 2)
    );
    // Clustering without yields is refused by name.
    let bad = EnvConfig {
        target_clustering: true,
        ..target_config(3, false)
    };
    let err = EnvCore::new(map, bad).unwrap_err().to_string();
    assert!(err.contains("target_clustering"), "{err}");
}

#[test]
fn target_fresh_proposes_the_nearest_cell_of_a_region_not_sampled_yet() {
    // A 10 x 10 map cut into 4 x 4 regions: rows (and columns) 0-2, 3-4,
    // 5-7, 8-9.
    use auditrl_env::targets::{TargetRule, BASE_RULES, TARGET_FEATURES};
    use auditrl_env::EnvCore;
    let mut text = String::from("##########\n#S.......#\n");
    for _ in 0..7 {
        text.push_str("#........#\n");
    }
    text.push_str("##########\n");
    let map = Arc::new(GridMap::parse("t", &text).unwrap());
    let c = EnvConfig {
        mask_actions: true,
        target_fresh: true,
        ..target_config(3, true)
    };
    let mut e = EnvCore::new(map.clone(), c).unwrap();
    let plain = EnvCore::new(map.clone(), target_config(3, true)).unwrap();
    assert_eq!(e.num_actions(), plain.num_actions() + 1);
    assert_eq!(e.obs_dim(), plain.obs_dim() + TARGET_FEATURES);
    assert_eq!(TargetRule::ALL[6].name(), "fresh");
    let mut obs = vec![0.0; e.obs_dim()];
    e.reset_into(Some(0), &mut obs);
    let fresh = |e: &EnvCore| e.targets()[BASE_RULES].map(|t| (t.cell, t.moves));
    // Nothing sampled: the robot's own cell.
    assert_eq!(fresh(&e), Some((Cell::new(1, 1), 0)));
    // Its region sampled: of the two cells 2 moves away in other regions,
    // the first in sweep order (column 1 before column 3); `nearest`
    // stays next door.
    e.mark_sampled(Cell::new(1, 1), 0.0, &mut obs);
    assert_eq!(fresh(&e), Some((Cell::new(3, 1), 2)));
    assert_eq!(e.targets()[0].map(|t| t.moves), Some(1));
    e.mark_sampled(Cell::new(3, 1), 0.0, &mut obs);
    assert_eq!(fresh(&e), Some((Cell::new(1, 3), 2)));
    // Its action is allowed and goes there.
    let mut mask = vec![false; e.num_actions()];
    e.action_mask(&mut mask);
    let action = e.num_actions() - 1;
    assert!(mask[action]);
    assert_eq!(
        e.resolve_action(action),
        e.targets()[BASE_RULES].unwrap().action()
    );
    // With `likely` too, `fresh` comes after it.
    let both = EnvConfig {
        target_likely: true,
        ..c
    };
    let mut b = EnvCore::new(map.clone(), both).unwrap();
    let mut obs_b = vec![0.0; b.obs_dim()];
    b.reset_into(Some(0), &mut obs_b);
    b.mark_sampled(Cell::new(1, 1), 0.0, &mut obs_b);
    assert_eq!(b.num_actions(), plain.num_actions() + 2);
    assert_eq!(
        b.targets()[BASE_RULES + 1].map(|t| t.cell),
        Some(Cell::new(3, 1))
    );
    // Without target waypoints it is refused by name.
    let bad = EnvConfig {
        target_fresh: true,
        ..EnvConfig::default()
    };
    let err = EnvCore::new(map, bad).unwrap_err().to_string();
    assert!(err.contains("target_fresh"), "{err}");
}

#[test]
fn target_likely_proposes_the_cell_with_the_most_expected_dirt_per_second() {
    // An open room whose dirt so far lay by the walls: the `likely` rule
    // goes to a wall cell, the one with the best chance per second of the
    // way there and its sample, while `nearest` takes the open cell next
    // to the robot.
    use auditrl_env::estimate::DirtEstimate;
    use auditrl_env::targets::{TargetRule, BASE_RULES, TARGET_FEATURES};
    use auditrl_env::EnvCore;
    let text = "##########\n#S.......#\n#........#\n#........#\n#........#\n##########\n";
    let map = Arc::new(GridMap::parse("t", text).unwrap());
    let c = EnvConfig {
        mask_actions: true,
        target_likely: true,
        ..target_config(3, true)
    };
    let mut e = EnvCore::new(map.clone(), c).unwrap();
    let plain = EnvCore::new(map.clone(), target_config(3, true)).unwrap();
    assert_eq!(e.num_actions(), plain.num_actions() + 1);
    assert_eq!(e.obs_dim(), plain.obs_dim() + TARGET_FEATURES);
    let mut obs = vec![0.0; e.obs_dim()];
    e.reset_into(Some(0), &mut obs);
    for (r, col) in [(1, 1), (2, 2), (2, 3), (3, 2), (3, 3), (2, 4)] {
        e.mark_sampled(Cell::new(r, col), 0.0, &mut obs); // open floor: clean
    }
    for (r, col) in [(1, 8), (4, 8), (4, 5)] {
        e.mark_sampled(Cell::new(r, col), 0.9, &mut obs); // by a wall: dirty
    }
    e.relocate(Cell::new(1, 1), &mut obs).unwrap();
    let targets = e.targets();
    let likely = targets[BASE_RULES].expect("a likely target");
    let nearest = targets[TargetRule::Nearest as usize].unwrap();
    assert!(map.walls_around(likely.cell) > 0, "{:?}", likely.cell);
    assert_ne!(likely.cell, nearest.cell);
    // It is the best rate of every unsampled cell (open room: moves are
    // the Manhattan distance; 4 s a move, 5 s a sample).
    let estimate = DirtEstimate::new(&map, e.sampled_channel(), &c.sensor);
    let rate = |cell: Cell| {
        let moves = cell.row.abs_diff(1) + cell.col.abs_diff(1);
        estimate.chance(cell) / (4.0 * moves as f32 + 5.0)
    };
    let best = map
        .free_cells()
        .filter(|&cell| !e.is_sampled(cell))
        .map(rate)
        .fold(0.0, f32::max);
    assert!((rate(likely.cell) - best).abs() < 1e-6);
    assert_eq!(
        likely.moves as u16,
        likely.cell.row - 1 + likely.cell.col - 1
    );
    // Its action is allowed and goes there.
    let mut mask = vec![false; e.num_actions()];
    e.action_mask(&mut mask);
    assert!(mask[10 + BASE_RULES]);
    assert_eq!(e.resolve_action(10 + BASE_RULES), likely.action());
    // Refused without target waypoints, by name.
    let bad = EnvConfig {
        target_likely: true,
        ..EnvConfig::default()
    };
    let err = EnvCore::new(map, bad).unwrap_err().to_string();
    assert!(err.contains("target_likely"), "{err}");
}

#[test]
fn target_chance_shows_each_targets_estimated_chance_of_dirt() {
    // The room of the likely rule's test: dirt so far by the walls only.
    use auditrl_env::estimate::DirtEstimate;
    use auditrl_env::targets::{BASE_RULES, TARGET_FEATURES, YIELD_FEATURES};
    use auditrl_env::EnvCore;
    let text = "##########\n#S.......#\n#........#\n#........#\n#........#\n##########\n";
    let map = Arc::new(GridMap::parse("t", text).unwrap());
    let c = EnvConfig {
        target_chance: true,
        ..target_config(3, true)
    };
    let mut e = EnvCore::new(map.clone(), c).unwrap();
    let plain = EnvCore::new(map.clone(), target_config(3, true)).unwrap();
    assert_eq!(e.num_actions(), plain.num_actions());
    assert_eq!(e.obs_dim(), plain.obs_dim() + BASE_RULES);
    let mut obs = vec![0.0; e.obs_dim()];
    e.reset_into(Some(0), &mut obs);
    for (r, col) in [(1, 1), (2, 2), (2, 3), (3, 2), (3, 3), (2, 4)] {
        e.mark_sampled(Cell::new(r, col), 0.0, &mut obs);
    }
    for (r, col) in [(1, 8), (4, 8), (4, 5)] {
        e.mark_sampled(Cell::new(r, col), 0.9, &mut obs);
    }
    e.relocate(Cell::new(2, 6), &mut obs).unwrap();
    // The chances sit after the rules' features, before the yields and
    // the position.
    let end = obs.len() - 2 - YIELD_FEATURES;
    let chances = &obs[end - BASE_RULES..end];
    let estimate = DirtEstimate::new(&map, e.sampled_channel(), &c.sensor);
    for (t, &f) in e.targets()[..BASE_RULES].iter().zip(chances) {
        let t = t.expect("every rule has a target here");
        assert_eq!(f, estimate.chance(t.cell));
    }
    // The wall target (1, 6) is likelier than the nearest (open floor
    // (2, 5), by a clean find).
    assert!(chances[1] > chances[0], "{chances:?}");
    // With the rates too: each target's chance over its time (4 s a move,
    // 5 s a sample) over the best of them, after the chances.
    let with_rate = EnvConfig {
        target_rate: true,
        ..c
    };
    let mut r = EnvCore::new(map.clone(), with_rate).unwrap();
    let mut rate_obs = vec![0.0; r.obs_dim()];
    assert_eq!(rate_obs.len(), obs.len() + BASE_RULES);
    r.restore(&e.snapshot(), &mut rate_obs).unwrap();
    let rate_end = rate_obs.len() - 2 - YIELD_FEATURES;
    let rates = &rate_obs[rate_end - BASE_RULES..rate_end];
    assert_eq!(
        &rate_obs[rate_end - 2 * BASE_RULES..rate_end - BASE_RULES],
        chances
    );
    let raw: Vec<f32> = e.targets()[..BASE_RULES]
        .iter()
        .zip(chances)
        .map(|(t, &p)| p / (4.0 * t.unwrap().moves as f32 + 5.0))
        .collect();
    let best = raw.iter().copied().fold(0.0, f32::max);
    for (&got, &want) in rates.iter().zip(&raw) {
        assert!((got - want / best).abs() < 1e-6, "{rates:?}");
    }
    assert!(rates.contains(&1.0));
    let bad = EnvConfig {
        target_chance: false,
        ..with_rate
    };
    let err = EnvCore::new(map.clone(), bad).unwrap_err().to_string();
    assert!(err.contains("target_rate"), "{err}");
    // The rules' own features are the plain env's on the same state.
    let mut p = EnvCore::new(map.clone(), target_config(3, true)).unwrap();
    let mut plain_obs = vec![0.0; p.obs_dim()];
    p.restore(&e.snapshot(), &mut plain_obs).unwrap();
    let rules_end = end - BASE_RULES;
    let rules_start = rules_end - BASE_RULES * TARGET_FEATURES;
    let plain_end = plain_obs.len() - 2 - YIELD_FEATURES;
    assert_eq!(
        &obs[rules_start..rules_end],
        &plain_obs[plain_end - BASE_RULES * TARGET_FEATURES..plain_end]
    );
    // Refused without target waypoints, by name.
    let bad = EnvConfig {
        target_chance: true,
        ..EnvConfig::default()
    };
    let err = EnvCore::new(map, bad).unwrap_err().to_string();
    assert!(err.contains("target_chance"), "{err}");
}

/// Compass moves, a k x k egocentric window and target waypoints (with
/// `yields` or not): the settings the target tests share.
fn target_config(k: usize, yields: bool) -> EnvConfig {
    EnvConfig {
        action_set: ActionSet::Compass,
        observation: ObservationLayout::Egocentric { k },
        target_waypoints: true,
        target_yields: yields,
        ..EnvConfig::default()
    }
}

#[test]
fn target_truth_is_each_targets_true_dirt_and_minus_one_without_a_target() {
    // A generated floor walked by its `corner` rule: at every step each
    // rule's truth is whether its target cell is truly dirty (read from
    // the map, above the sensor's threshold), -1 where it has none.
    let map = Arc::new(auditrl_env::load_map("gen:10x10:floor:open:dirt=0.3:seed=4").unwrap());
    let mut config = target_config(5, true);
    config.sensor.dirty_threshold = 0.25;
    config.episode.max_reward = f32::MAX;
    let mut e = AuditEnv::new(map.clone(), config).unwrap();
    assert_eq!(e.core().target_actions(), 5);
    e.reset(Some(0));
    let mut truth = vec![9.0; 5];
    let (mut dirty, mut clean, mut none) = (0, 0, 0);
    for _ in 0..60 {
        e.core().target_truth(&mut truth);
        for (t, &y) in e.core().targets().iter().zip(&truth) {
            let want = t.map_or(-1.0, |t| (map.dirt(t.cell) > 0.25) as u8 as f32);
            assert_eq!(y, want);
            match y as i32 {
                1 => dirty += 1,
                0 => clean += 1,
                _ => none += 1,
            }
        }
        e.step(10 + 2).unwrap();
        if e.core().is_done() {
            break;
        }
    }
    assert!(dirty > 0 && clean > 0 && none > 0, "{dirty} {clean} {none}");
    // A vector of envs gives each env's row.
    let mut v = VecEnv::new(&[map.clone(), map.clone()], 2, config).unwrap();
    v.reset(0);
    let mut rows = vec![9.0; 10];
    v.target_truths(&mut rows);
    let mut one = AuditEnv::new(map, config).unwrap();
    one.reset(Some(0));
    one.core().target_truth(&mut truth);
    assert_eq!(rows[..5], truth[..]);
    // Without target waypoints there are no target actions.
    assert_eq!(env(EnvConfig::default()).core().target_actions(), 0);
}
