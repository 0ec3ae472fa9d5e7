//! Heuristics: controllers that learn nothing, the rules every learned
//! figure stands beside.
//!
//! - `random`: uniform over the actions;
//! - `coverage`: the exhaustive audit, a sweep that samples every free
//!   cell: each time the nearest unsampled cell, of equally near ones the
//!   first in boustrophedon order (column by column, alternately south and
//!   north), so on an open floor it is the boustrophedon itself and in a
//!   maze it walks corridor by corridor;
//! - `wall-follow`: the same sweep over only the cells next to an obstacle
//!   or the map's edge (where the paper's dirt gathers), sampling each;
//! - `corner`: the same sweep over the cells with two or more obstacles
//!   or map edges among their 4 neighbours first (corners, dead ends,
//!   corridors), then over the other cells by a wall, then over the rest.
//!   Session 29: of every order of the target rules (`nearest`, `wall`,
//!   `corner`, `next-to-dirt`, `probe`; the first with a target taken each
//!   time) on training maps only, corners first found the most by a third
//!   of T_cov (see experiments/results/HISTORY.md, "Heuristics and
//!   territories");
//! - `adaptive[:S]`: probe, then expand. It samples one probe cell per
//!   S x S block of the map (the free cell nearest the block's centre),
//!   nearest first, and after every dirty find it first samples the
//!   unsampled cells around it (8-neighbours, nearest first), so it follows
//!   a patch of dirt to its edge; once every probe is taken it sweeps what
//!   is left. S = [`ADAPTIVE_SPACING`] by default, chosen on training maps
//!   only (see experiments/results/HISTORY.md, "Heuristics and territories");
//! - `bayes`: each time the unsampled cell with the most expected dirt per
//!   second of the way there and its sample, the chance of dirt counted
//!   from what the samples so far found by kind of cell (open floor, by a
//!   wall, in a corner) and next to dirty or clean finds
//!   ([`auditrl_env::estimate`]); with few samples the chances are flat
//!   and it takes the nearest cell, as a sweep does. Session 17; its one
//!   parameter (the pseudo-samples behind every share) chosen on training
//!   maps only.
//!
//! Until session 9 the sweeps went to the first unsampled cell in
//! boustrophedon order wherever it was, which in rooms and corridors sent
//! the robot back and forth across walls for every column: one coverage
//! robot took 2.4x the time it needs now to reach 90 % recall on 20x20
//! room maps and 2.2x on 16x16 corridor maps (validation seeds 100-103;
//! open floors 1.0-1.1x).
//!
//! In a fleet (`Heuristic::new` with robot r of n, or `Heuristic::in_split`
//! with a split computed once for every robot) every sweep starts with
//! the robot's own territory, region r of [`territories`]: connected
//! regions grown by path distance, of about equal sweep time counting the
//! walk from the start; once its territory is done a robot helps with what
//! is left anywhere, nearest first. (Measured, 4 coverage robots against
//! one, time to 90 % recall per map, with the sweeps above: regions 0.28x
//! median, 13 of 42 validation maps above 0.30x, 0.30x and 10 of 24 on
//! training maps; bands of rows, the split before: 0.30x, 19 of 42; 0.31x,
//! 13 of 24; territories that follow the robots (each cell to the robot
//! nearest it now) kept the robots in a pack: 0.31x, 12 of 24 of the
//! first validation maps against 10 of 24 with regions. Regions balanced
//! by a simulated sweep's time instead of an estimate, session 15: 0.28x,
//! 21 of 72 validation maps above 0.30x against 26 of 72; split again
//! among the robots where they stand every 5-50 steps: no better, 26-35
//! of 72.) A robot skips
//! every cell it knows to be sampled, so with a shared sampled set no
//! robot samples a cell another has. Paths ignore the other robots; a robot
//! in the way is waited for or, at random, stepped around (paths planned
//! around moving robots made two robots dodge each other forever in
//! corridors).
//!
//! The sweeps walk to their next target by a shortest path (BFS with the
//! env's own moves), so they respect the paper action set's missing west;
//! with it, a sweep can leave behind a cell it can no longer reach.

use auditrl_env::estimate::{BestRate, DirtEstimate};
use auditrl_env::targets::{found_dirty, neighbours8, probe_cells, sweep_key};
use auditrl_env::{AuditEnv, Cell, EnvCore, GridMap};
use rand::Rng;

use crate::error::{AgentError, Result};
use crate::territory::territories;

/// The heuristics by name (`adaptive` also as `adaptive:S`).
pub const BASELINES: &[&str] = &[
    "random",
    "coverage",
    "wall-follow",
    "corner",
    "adaptive",
    "bayes",
];

/// The adaptive heuristic's probe spacing (cells) unless one is named.
pub const ADAPTIVE_SPACING: u8 = 3;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Baseline {
    Random,
    Coverage,
    WallFollow,
    /// Corners first, then the cells by a wall, then the rest.
    Corner,
    /// Probe one cell per `spacing` x `spacing` block, expand around dirt.
    Adaptive {
        spacing: u8,
    },
    /// The cell with the most expected dirt per second of the way there.
    Bayes,
}

impl Baseline {
    pub fn by_name(name: &str) -> Result<Self> {
        let unknown = || {
            AgentError::config(
                "baseline",
                format!(
                    "unknown heuristic {name:?}; known: {} (adaptive:S for a probe spacing of S cells, 2 to 16)",
                    BASELINES.join(", ")
                ),
            )
        };
        match name {
            "random" => Ok(Self::Random),
            "coverage" => Ok(Self::Coverage),
            "wall-follow" => Ok(Self::WallFollow),
            "corner" => Ok(Self::Corner),
            "bayes" => Ok(Self::Bayes),
            "adaptive" => Ok(Self::Adaptive {
                spacing: ADAPTIVE_SPACING,
            }),
            other => match other.strip_prefix("adaptive:").map(str::parse::<u8>) {
                Some(Ok(spacing)) if (2..=16).contains(&spacing) => Ok(Self::Adaptive { spacing }),
                _ => Err(unknown()),
            },
        }
    }

    pub fn name(self) -> String {
        match self {
            Self::Random => "random".into(),
            Self::Coverage => "coverage".into(),
            Self::WallFollow => "wall-follow".into(),
            Self::Corner => "corner".into(),
            Self::Bayes => "bayes".into(),
            Self::Adaptive { spacing } if spacing == ADAPTIVE_SPACING => "adaptive".into(),
            Self::Adaptive { spacing } => format!("adaptive:{spacing}"),
        }
    }

    /// The next action of a lone robot in `env`.
    pub fn act<R: Rng + ?Sized>(self, env: &AuditEnv, rng: &mut R) -> usize {
        Heuristic::new(self, env.map(), 0, 1).act(env.core(), &[], rng)
    }
}

/// A heuristic for one robot of a fleet: its rule, territory and probes.
#[derive(Debug, Clone)]
pub struct Heuristic {
    kind: Baseline,
    /// Cells of this robot's territory (all free cells for a lone robot).
    territory: Vec<bool>,
    /// The adaptive heuristic's probe cells.
    probes: Vec<bool>,
}

impl Heuristic {
    /// The heuristic of robot `robot` of `robots` on `map`.
    pub fn new(kind: Baseline, map: &GridMap, robot: usize, robots: usize) -> Self {
        Self::in_split(kind, map, &territories(map, robots.max(1)), robot)
    }

    /// The heuristic of robot `robot` of a fleet whose split `owner`
    /// ([`territories`]) is computed once for every robot.
    pub fn in_split(kind: Baseline, map: &GridMap, owner: &[usize], robot: usize) -> Self {
        let territory = owner.iter().map(|&o| o == robot).collect();
        let probes = match kind {
            Baseline::Adaptive { spacing } => probe_cells(map, spacing as usize),
            _ => Vec::new(),
        };
        Self {
            kind,
            territory,
            probes,
        }
    }

    pub fn kind(&self) -> Baseline {
        self.kind
    }

    /// The next action in `core`, with other robots standing on `others`.
    pub fn act<R: Rng + ?Sized>(&self, core: &EnvCore, others: &[Cell], rng: &mut R) -> usize {
        if self.kind == Baseline::Random {
            let action = rng.random_range(0..core.num_actions());
            return give_way(action, core, others, rng);
        }
        let map = core.map();
        let open = |c: Cell| !core.is_sampled(c);
        let mine = |c: Cell| self.territory[map.index(c)];
        // Paths ignore the other robots (a path around them changes as they
        // move, and two robots can then dodge each other forever); a robot
        // in the way is handled when the move is made (`give_way`).
        let wall = |c: Cell| open(c) && map.walls_around(c) > 0;
        let corner = |c: Cell| open(c) && map.walls_around(c) > 1;
        let mut plan = Bfs::from(core);
        let target = match self.kind {
            Baseline::Random => unreachable!("answered above"),
            Baseline::Coverage => plan
                .nearest_in_sweep(|c| open(c) && mine(c))
                .or_else(|| plan.nearest(open)),
            Baseline::WallFollow => plan
                .nearest_in_sweep(|c| wall(c) && mine(c))
                .or_else(|| plan.nearest(wall)),
            Baseline::Corner => plan
                .nearest_in_sweep(|c| corner(c) && mine(c))
                .or_else(|| plan.nearest_in_sweep(|c| wall(c) && mine(c)))
                .or_else(|| plan.nearest_in_sweep(|c| open(c) && mine(c)))
                .or_else(|| plan.nearest(corner))
                .or_else(|| plan.nearest(wall))
                .or_else(|| plan.nearest(open)),
            Baseline::Adaptive { .. } => {
                let dirty =
                    |c: Cell| found_dirty(map, c, core.sampled_channel(), &core.config().sensor);
                let by_dirt = |c: Cell| open(c) && neighbours8(map, c).any(dirty);
                let probe = |c: Cell| open(c) && self.probes[map.index(c)];
                plan.nearest(by_dirt)
                    .or_else(|| plan.nearest_in_sweep(|c| probe(c) && mine(c)))
                    .or_else(|| plan.nearest(probe))
                    .or_else(|| plan.nearest_in_sweep(|c| open(c) && mine(c)))
                    .or_else(|| plan.nearest(open))
            }
            Baseline::Bayes => {
                let config = core.config();
                let estimate = DirtEstimate::new(map, core.sampled_channel(), &config.sensor);
                let rate = BestRate::for_robot(config, map.cell_size);
                plan.best_rate(|c| open(c) && mine(c), &estimate, rate)
                    .or_else(|| plan.best_rate(open, &estimate, rate))
            }
        };
        let action = match (target, self.kind) {
            (Some(t), _) => plan.action_to(t),
            (None, Baseline::WallFollow) => sidestep(core, others, wall, rng),
            (None, _) => sidestep(core, others, open, rng),
        };
        give_way(action, core, others, rng)
    }
}

/// A move into a cell another robot stands on is not made: the robot waits
/// (stays, without sampling) or, half the time, steps aside at random, so
/// two robots face to face in a corridor cannot block each other for long.
/// The heuristics' moves and a learned robot's target-waypoint paths go
/// through it (a path's planner, not the policy, gives way).
pub fn give_way<R: Rng + ?Sized>(
    action: usize,
    core: &EnvCore,
    others: &[Cell],
    rng: &mut R,
) -> usize {
    let map = core.map();
    let (dr, dc) = core.config().action_set.deltas()[action >> 1];
    let blocked = (dr, dc) != (0, 0)
        && map
            .offset(core.position(), dr, dc)
            .is_some_and(|n| others.contains(&n));
    if !blocked {
        return action;
    }
    if rng.random_bool(0.5) {
        0
    } else {
        sidestep(core, others, |_| true, rng)
    }
}

/// No target is reachable around the other robots. If one is left at all
/// (other robots block the way, e.g. two robots face to face in a
/// corridor), a random free move, so that a deadlock cannot last; else
/// stay idle: the work is done.
fn sidestep<R: Rng + ?Sized>(
    core: &EnvCore,
    others: &[Cell],
    wanted: impl Fn(Cell) -> bool,
    rng: &mut R,
) -> usize {
    let map = core.map();
    if !map.free_cells().any(&wanted) {
        return 0;
    }
    let pos = core.position();
    let moves: Vec<usize> = core
        .config()
        .action_set
        .deltas()
        .iter()
        .enumerate()
        .skip(1)
        .filter(|(_, &(dr, dc))| {
            map.offset(pos, dr, dc)
                .is_some_and(|n| !map.is_obstacle(n) && !others.contains(&n))
        })
        .map(|(p, _)| p)
        .collect();
    match moves.len() {
        0 => 0,
        k => 2 * moves[rng.random_range(0..k)],
    }
}

/// A breadth-first search from the robot with the env's own moves, around
/// obstacles: each reached cell's first move and order. It is lazy: a
/// query reaches out only as far as its answer lies, so a sweep whose
/// next cell is a move away does not search the whole map every step.
struct Bfs<'a> {
    map: &'a GridMap,
    pos: Cell,
    /// Cells in the order reached (nearest first), the robot's own first.
    order: Vec<Cell>,
    /// Each reached cell's number of moves from the robot, as in `order`.
    depth: Vec<u32>,
    /// The movement index of the first step towards each cell.
    first: Vec<usize>,
    /// Reached cells whose neighbours are not reached yet (`order`'s
    /// indices from here on).
    expanded: usize,
    deltas: &'static [(i32, i32)],
}

impl<'a> Bfs<'a> {
    fn from(core: &'a EnvCore) -> Self {
        let map = core.map().as_ref();
        let pos = core.position();
        let mut first = vec![usize::MAX; map.len()];
        first[map.index(pos)] = 0;
        Self {
            map,
            pos,
            order: vec![pos],
            depth: vec![0],
            first,
            expanded: 0,
            deltas: core.config().action_set.deltas(),
        }
    }

    /// Reaches the neighbours of the next reached cell; false once every
    /// reachable cell is reached.
    fn expand_one(&mut self) -> bool {
        let Some(&c) = self.order.get(self.expanded) else {
            return false;
        };
        let d = self.depth[self.expanded];
        self.expanded += 1;
        for (p, &(dr, dc)) in self.deltas.iter().enumerate().skip(1) {
            let Some(n) = self.map.offset(c, dr, dc) else {
                continue;
            };
            let i = self.map.index(n);
            if self.map.is_obstacle(n) || self.first[i] != usize::MAX {
                continue;
            }
            self.first[i] = if c == self.pos {
                p
            } else {
                self.first[self.map.index(c)]
            };
            self.order.push(n);
            self.depth.push(d + 1);
        }
        true
    }

    /// The index in `order` of the nearest reached cell that `wanted`,
    /// reaching further until one is found or none is left.
    fn find(&mut self, wanted: &impl Fn(Cell) -> bool) -> Option<usize> {
        let mut at = 0;
        loop {
            if let Some(k) = self.order[at..].iter().position(|&c| wanted(c)) {
                return Some(at + k);
            }
            at = self.order.len();
            if !self.expand_one() {
                return None;
            }
        }
    }

    /// The nearest reachable cell that `wanted` (the robot's own first).
    fn nearest(&mut self, wanted: impl Fn(Cell) -> bool) -> Option<Cell> {
        self.find(&wanted).map(|at| self.order[at])
    }

    /// Of the nearest reachable cells that `wanted`, the first in sweep
    /// order (module docs: why not the first in sweep order anywhere).
    fn nearest_in_sweep(&mut self, wanted: impl Fn(Cell) -> bool) -> Option<Cell> {
        let at = self.find(&wanted)?;
        let d = self.depth[at];
        // Every cell d moves away is reached once every cell d - 1 away
        // has been expanded.
        while self.depth.get(self.expanded).is_some_and(|&e| e < d) {
            self.expand_one();
        }
        self.order[at..]
            .iter()
            .zip(&self.depth[at..])
            .take_while(|&(_, &e)| e == d)
            .map(|(&c, _)| c)
            .filter(|&c| wanted(c))
            .min_by_key(|&c| sweep_key(c))
    }

    /// Of the reachable cells that `wanted`, the one with the most expected
    /// dirt per second of the way there and its sample (`best`: none
    /// offered yet); of equal ones the nearest.
    fn best_rate(
        &mut self,
        wanted: impl Fn(Cell) -> bool,
        estimate: &DirtEstimate,
        mut best: BestRate,
    ) -> Option<Cell> {
        while self.expand_one() {}
        for (&c, &d) in self.order.iter().zip(&self.depth) {
            if wanted(c) {
                best.offer(c, d, estimate.chance(c));
            }
        }
        best.best().map(|(c, _)| c)
    }

    /// Sample where the robot stands if `target` is here; else the first
    /// move towards it, sampling on arrival when that move reaches it.
    fn action_to(&self, target: Cell) -> usize {
        if target == self.pos {
            return 1; // stay + sample
        }
        let p = self.first[self.map.index(target)];
        let (dr, dc) = self.deltas[p];
        let arrives = self.map.offset(self.pos, dr, dc) == Some(target);
        2 * p + arrives as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use auditrl_env::{EnvConfig, GridMap};
    use rand::SeedableRng;
    use std::sync::Arc;

    /// An env on `map` with compass moves (with the paper's, no west, a
    /// sweep can strand itself in a dead end such as row 3, col 2 of the
    /// coverage map), `steps` steps and no reward cap.
    fn compass_env(map: Arc<GridMap>, steps: u32) -> AuditEnv {
        let mut c = EnvConfig {
            action_set: auditrl_env::ActionSet::Compass,
            ..EnvConfig::default()
        };
        c.episode.max_steps = steps;
        c.episode.max_reward = 1e9;
        AuditEnv::new(map, c).unwrap()
    }

    fn run(b: Baseline, map: &str, steps: u32) -> (AuditEnv, usize) {
        let mut env = compass_env(Arc::new(GridMap::parse("t", map).unwrap()), steps);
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

    /// The lazy search answers as a whole-map search would: of the
    /// wanted cells, the fewest moves away (then the first in sweep
    /// order), and a first move along a shortest path to it.
    #[test]
    fn the_lazy_search_finds_the_nearest_wanted_cell() {
        let spec = "gen:14x14:floor:rooms:seed=4";
        let map = Arc::new(
            auditrl_env::generate::GenSpec::parse(spec)
                .unwrap()
                .generate()
                .unwrap(),
        );
        let mut env = compass_env(map.clone(), 1000);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let deltas = auditrl_env::ActionSet::Compass.deltas();
        // Compass moves, as the territories' distances count them.
        let moves_from = |from: Cell| crate::territory::distances(&map, from);
        for step in 0..300 {
            let core = env.core();
            let dist = moves_from(core.position());
            let wanted = |c: Cell| !core.is_sampled(c) && (c.row + c.col + step).is_multiple_of(5);
            let expected = map
                .free_cells()
                .filter(|&c| wanted(c))
                .min_by_key(|&c| (dist[map.index(c)], sweep_key(c)));
            let mut plan = Bfs::from(core);
            let got = plan.nearest_in_sweep(wanted);
            assert_eq!(got, expected, "step {step}");
            let nearest = Bfs::from(core).nearest(wanted);
            assert_eq!(
                nearest.map(|c| dist[map.index(c)]),
                expected.map(|c| dist[map.index(c)])
            );
            if let Some(t) = got.filter(|&t| t != core.position()) {
                let (dr, dc) = deltas[plan.action_to(t) / 2];
                let next = map.offset(core.position(), dr, dc).unwrap();
                assert_eq!(
                    moves_from(next)[map.index(t)] + 1,
                    dist[map.index(t)],
                    "step {step}"
                );
            }
            let a = Baseline::Random.act(&env, &mut rng);
            env.step(a).unwrap();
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
    fn coverage_walks_a_maze_corridor_by_corridor() {
        // Three corridors joined at alternate ends. The first cell in sweep
        // order anywhere (column by column) would send the robot from one
        // corridor to the next and back for every column.
        let text = "###########\n#S........#\n#########.#\n#.........#\n#.#########\n#.........#\n###########\n";
        let (env, samples) = run(Baseline::Coverage, text, 40);
        let free = env.map().free_cells().count();
        assert_eq!(samples, free, "every cell within {} steps", 40);
        assert!(env.map().free_cells().all(|c| env.core().is_sampled(c)));
    }

    #[test]
    fn wall_follow_samples_only_cells_next_to_obstacles() {
        let text = "#######\n#S....#\n#.....#\n#.....#\n#.....#\n#######\n";
        let (env, _) = run(Baseline::WallFollow, text, 80);
        let map = env.map().clone();
        for c in map.free_cells() {
            assert_eq!(env.core().is_sampled(c), map.walls_around(c) > 0, "{c}");
        }
    }

    #[test]
    fn corner_samples_the_corners_then_the_walls_then_the_rest() {
        // A 4 x 5 room: 4 corners, 10 more cells by a wall, 6 inside.
        let text = "#######\n#S....#\n#.....#\n#.....#\n#.....#\n#######\n";
        let map = GridMap::parse("t", text).unwrap();
        let kind = |c: Cell| 2 - map.walls_around(c).min(2);
        // The kinds in the order sampled, read from the steps' samples.
        let mut env = compass_env(Arc::new(map.clone()), 200);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let mut kinds = Vec::new();
        while kinds.len() < map.free_cells().count() {
            let a = Baseline::Corner.act(&env, &mut rng);
            let before = env.position();
            env.step(a).unwrap();
            if a % 2 == 1 {
                // A sample is taken where the move ends.
                let at = if a == 1 { before } else { env.position() };
                kinds.push(kind(at));
            }
        }
        assert_eq!(kinds, [vec![0; 4], vec![1; 10], vec![2; 6]].concat());
        assert!(map.free_cells().all(|c| env.core().is_sampled(c)));
    }

    #[test]
    fn adaptive_follows_a_patch_of_dirt_and_then_covers_the_rest() {
        // A patch in the north-east corner of an open room (probes prefer
        // cells by walls): after the probe that finds it, the robot samples
        // the whole patch before the next probe.
        let text = "#########\n#S....99#\n#.....99#\n#.......#\n#.......#\n#########\n";
        let map = Arc::new(GridMap::parse("t", text).unwrap());
        let mut env = compass_env(map.clone(), 200);
        let b = Baseline::by_name("adaptive:3").unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let mut sampled = Vec::new();
        for _ in 0..200 {
            let a = b.act(&env, &mut rng);
            let t = env.step(a).unwrap();
            assert!(!t.info.collided);
            if t.info.score.is_some() {
                sampled.push((t.info.waypoint, t.info.truly_dirty));
            }
        }
        let first_dirty = sampled.iter().position(|s| s.1).expect("found the patch");
        assert!(first_dirty < 6, "found by a probe: {sampled:?}");
        // The rest of the patch is in the ring around the first find, taken
        // before any other probe.
        let ring = &sampled[first_dirty..first_dirty + 9];
        assert_eq!(ring.iter().filter(|s| s.1).count(), 4, "{sampled:?}");
        assert_eq!(sampled.len(), map.free_cells().count(), "then everything");
    }

    #[test]
    fn bayes_samples_every_free_cell_once_and_heads_where_the_likely_rule_points() {
        let text = "#######\n#S..3.#\n#.#...#\n#..#..#\n#######\n";
        let (env, samples) = run(Baseline::Bayes, text, 80);
        let map = env.map().clone();
        assert!(map.free_cells().all(|c| env.core().is_sampled(c)));
        assert_eq!(samples, map.free_cells().count());
        // On a room whose dirt so far lay by the walls, its first move is
        // the `likely` target's (the same estimate and rate).
        let map = Arc::new(
            GridMap::parse("t", "########\n#S.....#\n#......#\n#......#\n########\n").unwrap(),
        );
        let c = EnvConfig {
            action_set: auditrl_env::ActionSet::Compass,
            target_waypoints: true,
            target_likely: true,
            ..EnvConfig::default()
        };
        let mut core = EnvCore::new(map.clone(), c).unwrap();
        let mut obs = vec![0.0; core.obs_dim()];
        core.reset_into(Some(0), &mut obs);
        for (cell, score) in [
            ((1, 1), 0.0),
            ((2, 2), 0.0),
            ((2, 3), 0.0),
            ((1, 6), 0.9),
            ((3, 6), 0.8),
        ] {
            core.mark_sampled(Cell::new(cell.0, cell.1), score, &mut obs);
        }
        let likely = core.targets()[auditrl_env::targets::BASE_RULES].unwrap();
        assert!(map.walls_around(likely.cell) > 0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let h = Heuristic::new(Baseline::Bayes, &map, 0, 1);
        assert_eq!(h.act(&core, &[], &mut rng), likely.action());
    }

    #[test]
    fn fleet_territories_split_the_free_cells() {
        let map = GridMap::parse("t", "#######\n#S....#\n#.#...#\n#.....#\n#######\n").unwrap();
        let parts: Vec<Heuristic> = (0..3)
            .map(|r| Heuristic::new(Baseline::Coverage, &map, r, 3))
            .collect();
        for c in map.free_cells() {
            let owners = parts.iter().filter(|h| h.territory[map.index(c)]).count();
            assert_eq!(owners, 1, "{c}");
        }
        // Robot 0 holds the region nearest the start.
        assert!(parts[0].territory[map.index(map.start())]);
    }

    #[test]
    fn heuristic_names_round_trip_and_unknown_ones_list_the_known() {
        for name in [
            "random",
            "coverage",
            "wall-follow",
            "adaptive",
            "adaptive:5",
            "bayes",
        ] {
            assert_eq!(Baseline::by_name(name).unwrap().name(), name);
        }
        for bad in ["greedy", "adaptive:1", "adaptive:x"] {
            let e = Baseline::by_name(bad).unwrap_err().to_string();
            assert!(e.contains("coverage") && e.contains("adaptive"), "{e}");
        }
    }
}
