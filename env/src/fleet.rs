//! Several audit robots on one map (the paper's future work: multi-agent
//! dirt exploration).
//!
//! A fleet's robots share one sampled set: each robot's observation (its
//! sampled channel) and its R_unique count a cell sampled by *any* robot as
//! sampled, so sampling a cell another robot sampled is a repeat. A robot may
//! not move into a cell another robot stands on: that is a collision (the
//! robot stays, R_collision). Robots step in lockstep, in id order within a
//! step (robot 1 sees where robot 0 moved); samples are shared at the end of
//! the step (two robots never stand on one cell, so no two samples of a step
//! are of the same cell).
//!
//! The observation is the single robot's, so a policy trained alone runs in
//! a fleet and the reverse; other robots' positions are in it only with the
//! robots channel (`EnvConfig::robots_channel`), else they show only through
//! collisions and the shared sampled set.
//!
//! Episode: the fleet's, not each robot's. It terminates when the robots'
//! rewards sum to `max_reward` per robot, and is truncated after
//! `max_steps`; every robot's transition carries the same flags, and all
//! robots reset together, robot 0 on the map's start and the others on the
//! free cells nearest to it (breadth first, deterministic).
//!
//! [`FleetEnv`] is one fleet with a Gym-style API; for training, a
//! `VecEnv::new_fleet` batch steps many fleets at once.

use std::collections::VecDeque;
use std::sync::Arc;

use crate::audit_env::StepInfo;
use crate::config::EnvConfig;
use crate::error::EnvError;
use crate::map::{Cell, GridMap};
use crate::vec_env::VecEnv;

/// Where `n` robots of a fleet start: the map's start, then the free cells
/// nearest to it by 4-connected breadth-first search (N, E, S, W order).
pub fn fleet_starts(map: &GridMap, n: usize) -> Result<Vec<Cell>, EnvError> {
    let mut seen = vec![false; map.len()];
    let mut queue = VecDeque::from([map.start()]);
    seen[map.index(map.start())] = true;
    let mut out = Vec::with_capacity(n);
    while let Some(c) = queue.pop_front() {
        if out.len() == n {
            break;
        }
        out.push(c);
        for (dr, dc) in [(-1, 0), (0, 1), (1, 0), (0, -1)] {
            if let Some(next) = map.offset(c, dr, dc) {
                let i = map.index(next);
                if !seen[i] && !map.is_obstacle(next) {
                    seen[i] = true;
                    queue.push_back(next);
                }
            }
        }
    }
    if out.len() < n {
        return Err(EnvError::config(
            "robots",
            format!(
                "{n} robots do not fit on map {}: it has {} free cells reachable from the start",
                map.name,
                out.len()
            ),
        ));
    }
    Ok(out)
}

/// One fleet of robots on one map.
#[derive(Debug, Clone)]
pub struct FleetEnv {
    inner: VecEnv,
}

/// What one lockstep gave each robot.
#[derive(Debug, Clone, Copy)]
pub struct FleetStep<'a> {
    /// `robots x obs_dim`, row-major: each robot's next observation.
    pub observations: &'a [f32],
    pub infos: &'a [Option<StepInfo>],
}

impl FleetEnv {
    pub fn new(map: Arc<GridMap>, robots: usize, config: EnvConfig) -> Result<Self, EnvError> {
        Ok(Self {
            inner: VecEnv::new_fleet(&[map], 1, robots, config)?,
        })
    }

    pub fn robots(&self) -> usize {
        self.inner.robots()
    }

    pub fn obs_dim(&self) -> usize {
        self.inner.obs_dim()
    }

    pub fn num_actions(&self) -> usize {
        self.inner.num_actions()
    }

    /// Starts an episode; robot `r`'s sensor noise is seeded from `(seed, r)`.
    pub fn reset(&mut self, seed: u64) -> &[f32] {
        self.inner.reset(seed);
        self.inner.observations()
    }

    /// One lockstep with one action per robot. When the episode ends, the
    /// returned observations are already the next episode's.
    pub fn step(&mut self, actions: &[usize]) -> Result<FleetStep<'_>, EnvError> {
        self.inner.step(actions)?;
        Ok(FleetStep {
            observations: self.inner.observations(),
            infos: self.inner.infos(),
        })
    }

    /// Each robot's cell.
    pub fn positions(&self) -> Vec<Cell> {
        self.inner.envs().iter().map(|e| e.position()).collect()
    }

    pub fn vec_env(&self) -> &VecEnv {
        &self.inner
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::action::ActionSet;
    use crate::catalog::load_map;

    fn compass() -> EnvConfig {
        EnvConfig {
            action_set: ActionSet::Compass,
            ..EnvConfig::default()
        }
    }

    /// Compass action: movement m (0 stay, then N, NE, E, SE, S, SW, W, NW?)
    /// is looked up by name so the test does not depend on the order.
    fn act(set: ActionSet, dr: i32, dc: i32, sample: bool) -> usize {
        let m = set
            .deltas()
            .iter()
            .position(|&d| d == (dr, dc))
            .expect("move in the set");
        2 * m + sample as usize
    }

    /// `n` pseudo-random actions (an LCG, so tests need no RNG crate).
    fn random_actions(x: &mut u64, n: usize, num_actions: usize) -> Vec<usize> {
        (0..n)
            .map(|_| {
                *x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                (*x >> 33) as usize % num_actions
            })
            .collect()
    }

    #[test]
    fn starts_are_the_start_and_its_nearest_free_cells() {
        let map = load_map("paper-1").unwrap();
        let s = fleet_starts(&map, 3).unwrap();
        assert_eq!(s[0], map.start());
        assert!(s.iter().all(|&c| !map.is_obstacle(c)));
        let unique: std::collections::BTreeSet<_> = s.iter().collect();
        assert_eq!(unique.len(), 3);
        assert!(fleet_starts(&map, 1000).is_err());
    }

    #[test]
    fn robots_share_samples_and_block_each_other() {
        let map = Arc::new(load_map("paper-1").unwrap());
        let cfg = compass();
        let set = cfg.action_set;
        let mut fleet = FleetEnv::new(map.clone(), 2, cfg).unwrap();
        let d = fleet.obs_dim();
        fleet.reset(0);
        let [p0, p1] = [fleet.positions()[0], fleet.positions()[1]];
        // Robot 0 samples where it stands; robot 1 stays.
        let stay = act(set, 0, 0, false);
        let step = fleet.step(&[act(set, 0, 0, true), stay]).unwrap();
        let i0 = step.infos[0].unwrap();
        assert!(i0.unique && i0.score.is_some());
        // Robot 1's observation now shows p0 as sampled (global layout:
        // the sampled channel follows the obstacle channel).
        let n = map.len();
        let idx = map.index(p0);
        assert!(step.observations[d + n + idx] > 0.0);
        // Robot 1 moves onto robot 0: a collision, it stays.
        let (dr, dc) = (p0.row as i32 - p1.row as i32, p0.col as i32 - p1.col as i32);
        let step = fleet.step(&[stay, act(set, dr, dc, false)]).unwrap();
        let i1 = step.infos[1].unwrap();
        assert!(i1.collided);
        assert_eq!(i1.waypoint, p1);
        // Robot 0 leaves; robot 1 steps onto p0 and samples it: a repeat.
        let away = map
            .offset(p0, 1, 0)
            .filter(|c| !map.is_obstacle(*c) && *c != p1)
            .map(|_| act(set, 1, 0, false))
            .unwrap_or_else(|| act(set, 0, 1, false));
        fleet.step(&[away, stay]).unwrap();
        assert_ne!(fleet.positions()[0], p0);
        let step = fleet.step(&[stay, act(set, dr, dc, true)]).unwrap();
        let i1 = step.infos[1].unwrap();
        assert_eq!(i1.waypoint, p0);
        assert!(
            !i1.unique,
            "a cell robot 0 sampled is not unique for robot 1"
        );
        assert!(i1.reward < 0.0);
    }

    #[test]
    fn the_fleet_episode_ends_for_all_robots_together() {
        let map = Arc::new(load_map("paper-2").unwrap());
        let mut cfg = compass();
        cfg.episode.max_steps = 5;
        let mut fleet = FleetEnv::new(map, 3, cfg).unwrap();
        fleet.reset(1);
        let stay = act(cfg.action_set, 0, 0, false);
        for k in 1..=5 {
            let step = fleet.step(&[stay; 3]).unwrap();
            for info in step.infos {
                assert_eq!(info.unwrap().truncated, k == 5);
            }
        }
        // Reset together: steps start again.
        let step = fleet.step(&[stay; 3]).unwrap();
        assert_eq!(step.infos[0].unwrap().step, 1);
    }

    #[test]
    fn with_end_when_all_sampled_the_fleet_ends_once_its_robots_sampled_every_cell() {
        let map = Arc::new(GridMap::parse("corridor", "S...\n").unwrap());
        let mut cfg = compass();
        cfg.episode = crate::EpisodeConfig {
            end_when_all_sampled: true,
            ..crate::EpisodeConfig::unlimited()
        };
        let mut fleet = FleetEnv::new(map, 2, cfg).unwrap();
        fleet.reset(1);
        let set = cfg.action_set;
        let (stay, here, east) = (
            act(set, 0, 0, false),
            act(set, 0, 0, true),
            act(set, 0, 1, true),
        );
        // Robots on cells 0 and 1 sample them, robot 1 goes on east: the
        // fleet's fourth cell ends the episode for both robots at once.
        for (k, actions) in [[here, here], [stay, east], [stay, east]]
            .iter()
            .enumerate()
        {
            let step = fleet.step(actions).unwrap();
            for info in step.infos {
                let info = info.unwrap();
                assert_eq!(info.terminated, k == 2, "step {k}");
                assert!(!info.truncated);
            }
        }
    }

    #[test]
    fn a_fleet_batch_is_deterministic_and_one_robot_fleets_are_plain_envs() {
        let maps = [Arc::new(load_map("paper-3").unwrap())];
        let cfg = compass();
        let mut a = VecEnv::new_fleet(&maps, 2, 3, cfg).unwrap();
        let mut b = VecEnv::new_fleet(&maps, 2, 3, cfg).unwrap();
        let mut single = VecEnv::new(&maps, 4, cfg).unwrap();
        let mut one = VecEnv::new_fleet(&maps, 4, 1, cfg).unwrap();
        a.reset(5);
        b.reset(5);
        single.reset(5);
        one.reset(5);
        let mut x = 7u64;
        for _ in 0..500 {
            let acts = random_actions(&mut x, 6, a.num_actions());
            a.step(&acts).unwrap();
            b.step(&acts).unwrap();
            single.step(&acts[..4]).unwrap();
            one.step(&acts[..4]).unwrap();
            assert_eq!(a.observations(), b.observations());
            assert_eq!(a.rewards(), b.rewards());
            assert_eq!(single.observations(), one.observations());
            assert_eq!(single.rewards(), one.rewards());
        }
    }

    #[test]
    fn the_robots_channel_shows_where_the_others_stand() {
        let map = Arc::new(load_map("paper-1").unwrap());
        for (layout, k) in [("global", 0usize), ("egocentric:5", 5)] {
            let cfg = EnvConfig {
                observation: layout.parse().unwrap(),
                robots_channel: true,
                ..compass()
            };
            let mut fleet = FleetEnv::new(map.clone(), 3, cfg).unwrap();
            let d = fleet.obs_dim();
            let view = if k == 0 { map.len() } else { k * k };
            assert_eq!(d, 3 * view + 2);
            let mut x = 3u64;
            fleet.reset(0);
            for _ in 0..200 {
                let acts = random_actions(&mut x, 3, fleet.num_actions());
                let obs = fleet.step(&acts).unwrap().observations.to_vec();
                let pos = fleet.positions();
                for r in 0..3 {
                    let ch = &obs[r * d + 2 * view..r * d + 3 * view];
                    let marked: Vec<usize> = (0..view).filter(|&i| ch[i] == 1.0).collect();
                    let mut want: Vec<usize> = (0..3)
                        .filter(|&q| q != r)
                        .filter_map(|q| {
                            let (c, me) = (pos[q], pos[r]);
                            if k == 0 {
                                return Some(map.index(c));
                            }
                            let h = (k / 2) as i32;
                            let wr = c.row as i32 - me.row as i32 + h;
                            let wc = c.col as i32 - me.col as i32 + h;
                            ((0..k as i32).contains(&wr) && (0..k as i32).contains(&wc))
                                .then(|| wr as usize * k + wc as usize)
                        })
                        .collect();
                    want.sort_unstable();
                    assert_eq!(marked, want, "{layout}, robot {r}");
                }
            }
        }
    }

    #[test]
    fn a_fleet_episode_ends_on_observations_of_where_the_others_stand_now() {
        // The same fleet twice, one truncated after 5 steps: its final
        // observations (what a truncation bootstrap reads) equal the
        // unlimited one's live observations after that step.
        let maps = [Arc::new(load_map("paper-1").unwrap())];
        let mut cfg = EnvConfig {
            robots_channel: true,
            ..compass()
        };
        cfg.episode.max_reward = f32::MAX;
        cfg.episode.max_steps = 5;
        let mut short = VecEnv::new_fleet(&maps, 1, 3, cfg).unwrap();
        cfg.episode.max_steps = 1000;
        let mut long = VecEnv::new_fleet(&maps, 1, 3, cfg).unwrap();
        short.reset(4);
        long.reset(4);
        let mut x = 11u64;
        for _ in 0..5 {
            let acts = random_actions(&mut x, 3, short.num_actions());
            short.step(&acts).unwrap();
            long.step(&acts).unwrap();
        }
        assert!(short.truncated().iter().all(|&t| t));
        assert_eq!(short.final_observations(), long.observations());
    }

    #[test]
    fn shared_samples_update_egocentric_observations_exactly() {
        let maps = [Arc::new(load_map("gen:12x12:clusters:seed=3").unwrap())];
        let cfg = EnvConfig {
            observation: "egocentric:5".parse().unwrap(),
            ..compass()
        };
        let mut v = VecEnv::new_fleet(&maps, 1, 4, cfg).unwrap();
        v.reset(2);
        let d = v.obs_dim();
        let mut x = 11u64;
        for _ in 0..400 {
            let acts = random_actions(&mut x, 4, v.num_actions());
            v.step(&acts).unwrap();
            // Each robot's incrementally updated row equals a full rewrite
            // of its state.
            for (r, env) in v.envs().iter().enumerate() {
                let mut fresh = env.clone();
                let mut row = vec![0.0; d];
                fresh.restore(&env.snapshot(), &mut row).unwrap();
                assert_eq!(&v.observations()[r * d..(r + 1) * d], &row[..]);
            }
        }
    }

    /// Whether every target of `env` is in `mine`, or `mine` has no
    /// unsampled cell left (then its targets are anywhere).
    fn targets_keep_to(env: &crate::audit_env::EnvCore, mine: &[bool]) -> bool {
        let map = env.map();
        let done = map
            .free_cells()
            .all(|c| !mine[map.index(c)] || env.is_sampled(c));
        done || env
            .targets()
            .iter()
            .flatten()
            .all(|t| mine[map.index(t.cell)])
    }

    #[test]
    fn fleet_robots_keep_to_their_territories_across_resets_and_restores() {
        let text = "##########\n#S.......#\n#........#\n#........#\n##########\n";
        let maps = [
            Arc::new(GridMap::parse("a", text).unwrap()),
            Arc::new(GridMap::parse("b", &text.replace("S.", ".S")).unwrap()),
        ];
        let cfg = EnvConfig {
            target_waypoints: true,
            mask_actions: true,
            episode: crate::EpisodeConfig {
                max_steps: 7,
                ..crate::EpisodeConfig::unlimited()
            },
            ..compass()
        };
        // Robot 0 owns the west half, robot 1 the east.
        let owner: Vec<usize> = (0..maps[0].len())
            .map(|i| usize::from(i % maps[0].cols() >= maps[0].cols() / 2))
            .collect();
        let mine = |r: usize| owner.iter().map(|&o| o == r).collect::<Vec<_>>();
        // One fleet on two maps: it switches map at every reset.
        let mut v = VecEnv::new_fleet(&maps, 1, 2, cfg).unwrap();
        v.reset(3);
        v.set_territories(&[owner.clone(), owner.clone()]).unwrap();
        let mut x = 5u64;
        let mut resets = 0;
        for step in 0..60 {
            for (r, env) in v.envs().iter().enumerate() {
                assert!(targets_keep_to(env, &mine(r)), "robot {r}, step {step}");
            }
            if step == 30 {
                // A restored batch keeps to the territories too, exactly.
                let mut w = VecEnv::new_fleet(&maps, 1, 2, cfg).unwrap();
                w.set_territories(&[owner.clone(), owner.clone()]).unwrap();
                w.restore(&v.snapshot()).unwrap();
                assert_eq!(w.observations(), v.observations());
            }
            let acts = random_actions(&mut x, 2, v.num_actions());
            v.step(&acts).unwrap();
            resets += usize::from(v.truncated()[0]);
        }
        assert!(resets >= 5, "the episodes ended and reset: {resets}");
        // Without the split the west robot's nearest target can be east.
        let mut free = VecEnv::new_fleet(&maps, 1, 2, cfg).unwrap();
        free.reset(3);
        assert_ne!(free.observations(), {
            let mut kept = VecEnv::new_fleet(&maps, 1, 2, cfg).unwrap();
            kept.reset(3);
            kept.set_territories(&[owner.clone(), owner.clone()])
                .unwrap();
            kept.observations().to_vec()
        });
    }

    #[test]
    fn territories_that_do_not_fit_are_refused_by_name() {
        let maps = [Arc::new(load_map("paper-1").unwrap())];
        let owner = vec![0; maps[0].len()];
        let cfg = EnvConfig {
            target_waypoints: true,
            ..compass()
        };
        let err = |v: &mut VecEnv, o: &[Vec<usize>]| v.set_territories(o).unwrap_err().to_string();
        let mut lone = VecEnv::new_fleet(&maps, 2, 1, cfg).unwrap();
        assert!(err(&mut lone, std::slice::from_ref(&owner)).contains("territories"));
        let mut plain = VecEnv::new_fleet(&maps, 1, 2, compass()).unwrap();
        assert!(err(&mut plain, std::slice::from_ref(&owner)).contains("target waypoints"));
        let mut v = VecEnv::new_fleet(&maps, 1, 2, cfg).unwrap();
        assert!(err(&mut v, &[owner.clone(), owner.clone()]).contains("2 splits for 1 maps"));
        assert!(err(&mut v, &[vec![0; 3]]).contains("its split 3"));
        v.set_territories(&[owner]).unwrap();
    }

    #[test]
    fn robots_passing_through_each_other_never_sample_one_cell_twice() {
        let maps = [Arc::new(load_map("paper-1").unwrap())];
        let cfg = compass();
        let set = cfg.action_set;
        let mut v = VecEnv::new_fleet(&maps, 1, 2, cfg).unwrap();
        v.set_pass_through(true);
        v.reset(0);
        let [p0, p1] = [v.envs()[0].position(), v.envs()[1].position()];
        let (dr, dc) = (p0.row as i32 - p1.row as i32, p0.col as i32 - p1.col as i32);
        // Robot 0 samples where it stands; robot 1 moves onto it and
        // samples the same cell in the same step.
        v.step(&[act(set, 0, 0, true), act(set, dr, dc, true)])
            .unwrap();
        let [i0, i1] = [v.infos()[0].unwrap(), v.infos()[1].unwrap()];
        assert!(i0.unique && !i0.collided);
        assert!(!i1.collided, "robots pass through each other");
        assert_eq!(v.envs()[1].position(), p0);
        assert!(!i1.unique, "robot 0's sample is shared at once");
        // Blocking (the default) keeps robot 1 where it was.
        let mut b = VecEnv::new_fleet(&maps, 1, 2, cfg).unwrap();
        b.reset(0);
        b.step(&[act(set, 0, 0, true), act(set, dr, dc, true)])
            .unwrap();
        assert!(b.infos()[1].unwrap().collided);
        assert_eq!(b.envs()[1].position(), p1);
    }
}
