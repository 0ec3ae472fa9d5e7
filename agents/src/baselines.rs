//! Baseline policies that learn nothing, for context in evaluations and
//! sweeps:
//!
//! - `random`: uniform over the actions;
//! - `coverage`: the exhaustive audit, a boustrophedon sweep (column by
//!   column, alternately south and north) that samples every free cell;
//! - `wall-follow`: the same sweep over only the cells next to an obstacle
//!   or the map's edge (where the paper's dirt gathers), sampling each.
//!
//! The sweeps walk to their next target by a shortest path (BFS with the
//! env's own moves), so they respect the paper action set's missing west;
//! with it, a sweep can leave behind a cell it can no longer reach.

use std::collections::VecDeque;

use auditrl_env::action::COMPASS_MOVES;
use auditrl_env::{AuditEnv, Cell, GridMap};
use rand::Rng;

use crate::error::{AgentError, Result};

/// The baselines by name.
pub const BASELINES: &[&str] = &["random", "coverage", "wall-follow"];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Baseline {
    Random,
    Coverage,
    WallFollow,
}

impl Baseline {
    pub fn by_name(name: &str) -> Result<Self> {
        match name {
            "random" => Ok(Self::Random),
            "coverage" => Ok(Self::Coverage),
            "wall-follow" => Ok(Self::WallFollow),
            other => Err(AgentError::config(
                "baseline",
                format!(
                    "unknown baseline {other:?}; known: {}",
                    BASELINES.join(", ")
                ),
            )),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Random => "random",
            Self::Coverage => "coverage",
            Self::WallFollow => "wall-follow",
        }
    }

    /// The next action in `env`.
    pub fn act<R: Rng + ?Sized>(self, env: &AuditEnv, rng: &mut R) -> usize {
        match self {
            Self::Random => rng.random_range(0..env.num_actions()),
            Self::Coverage => sweep_action(env, |_, _| true),
            Self::WallFollow => sweep_action(env, next_to_obstacle),
        }
    }
}

fn next_to_obstacle(map: &GridMap, c: Cell) -> bool {
    COMPASS_MOVES
        .iter()
        .any(|&(dr, dc)| match map.offset(c, dr, dc) {
            Some(n) => map.is_obstacle(n),
            None => true,
        })
}

/// Sweep order: by column west to east, even columns north to south, odd
/// columns south to north.
fn sweep_key(c: Cell) -> (u16, i32) {
    let row = c.row as i32;
    (c.col, if c.col.is_multiple_of(2) { row } else { -row })
}

/// Sample here if this is an unsampled target; else step towards the first
/// unsampled, reachable target in sweep order; else stay.
fn sweep_action(env: &AuditEnv, is_target: impl Fn(&GridMap, Cell) -> bool) -> usize {
    let map = env.map();
    let core = env.core();
    let pos = env.position();
    let set = env.config().action_set;
    let wanted = |c: Cell| is_target(map, c) && !core.is_sampled(c);
    if wanted(pos) {
        return 1; // stay + sample
    }
    // BFS from the robot with the env's moves, remembering each cell's first move.
    let deltas = set.deltas();
    let mut first = vec![usize::MAX; map.len()];
    let mut queue = VecDeque::new();
    first[map.index(pos)] = 0;
    queue.push_back(pos);
    let mut reached = Vec::new();
    while let Some(c) = queue.pop_front() {
        for (p, &(dr, dc)) in deltas.iter().enumerate().skip(1) {
            if let Some(n) = map.offset(c, dr, dc) {
                let i = map.index(n);
                if !map.is_obstacle(n) && first[i] == usize::MAX && n != pos {
                    first[i] = if c == pos { p } else { first[map.index(c)] };
                    queue.push_back(n);
                    if wanted(n) {
                        reached.push(n);
                    }
                }
            }
        }
    }
    match reached.into_iter().min_by_key(|&c| sweep_key(c)) {
        Some(target) => 2 * first[map.index(target)],
        None => 0, // nothing left: stay idle
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use auditrl_env::{EnvConfig, GridMap};
    use rand::SeedableRng;
    use std::sync::Arc;

    fn run(b: Baseline, map: &str, steps: u32) -> (AuditEnv, usize) {
        let map = Arc::new(GridMap::parse("t", map).unwrap());
        // Compass moves: with the paper's (no west) a sweep can strand
        // itself in a dead end such as row 3, col 2 of the coverage map.
        let mut c = EnvConfig {
            action_set: auditrl_env::ActionSet::Compass,
            ..EnvConfig::default()
        };
        c.episode.max_steps = steps;
        c.episode.max_reward = 1e9;
        let mut env = AuditEnv::new(map, c).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let mut samples = 0;
        loop {
            let a = b.act(&env, &mut rng);
            samples += a % 2;
            let t = env.step(a).unwrap();
            assert!(!t.info.collided, "{b:?} collided");
            if t.truncated || t.terminated {
                return (env, samples);
            }
        }
    }

    #[test]
    fn coverage_samples_every_free_cell_once() {
        let text = "#######\n#S..3.#\n#.#...#\n#..#..#\n#######\n";
        let (env, samples) = run(Baseline::Coverage, text, 60);
        let map = env.map().clone();
        let missed: Vec<_> = map
            .free_cells()
            .filter(|&c| !env.core().is_sampled(c))
            .collect();
        assert!(missed.is_empty(), "missed {missed:?} at {}", env.position());
        assert_eq!(samples, map.free_cells().count());
    }

    #[test]
    fn wall_follow_samples_only_cells_next_to_obstacles() {
        let text = "#######\n#S....#\n#.....#\n#.....#\n#.....#\n#######\n";
        let (env, _) = run(Baseline::WallFollow, text, 80);
        let map = env.map().clone();
        for c in map.free_cells() {
            assert_eq!(env.core().is_sampled(c), next_to_obstacle(&map, c), "{c}");
        }
    }
}
