//! Target waypoints (not in the paper; `EnvConfig::target_waypoints`):
//! simple rules each propose the cell worth sampling next by their own
//! measure, and the policy chooses among them.
//!
//! A policy that picks one move at a time must learn to walk as well as
//! where to sample; on a 20x20 map that costs it most of its training.
//! With target waypoints it picks *which* cell to sample next, and the walk
//! there is a shortest path: action `2 * moves + k` takes the first move
//! towards rule k's target (sampling on arrival, or at once if the robot
//! stands on it). Each rule proposes the nearest unsampled free cell it
//! wants, of equally near ones the first in sweep order (column by column,
//! alternately south and north, as the `coverage` heuristic):
//!
//! - `nearest`: any cell (the `coverage` heuristic's choice);
//! - `wall`: a cell with an obstacle or the map's edge among its 4
//!   neighbours (`wall-follow`'s);
//! - `corner`: one with two or more (corners, dead ends, corridors);
//! - `next-to-dirt`: an 8-neighbour of a cell sampled dirty (`adaptive`
//!   following a patch of dirt);
//! - `probe`: one of the `adaptive` heuristic's probe cells, one per 3 x 3
//!   block ([`probe_cells`]);
//! - `likely` (with `EnvConfig::target_likely` only): not the nearest but
//!   the cell with the most expected dirt per second of the way there, by
//!   the samples so far ([`crate::estimate`]; the `bayes` heuristic's);
//! - `fresh` (with `EnvConfig::target_fresh` only): a cell of a region
//!   where nothing is sampled yet (the map cut into [`FRESH_REGIONS`] x
//!   [`FRESH_REGIONS`]), so the policy can leave a part of the map that
//!   has yielded nothing for one it has not tried.
//!
//! The rules in use take the actions in this order, `likely` and `fresh`
//! only when switched on: a [`Targets`] array holds them from index 0 on,
//! with `fresh` right after `likely` or, without it, after `probe`.
//!
//! In a fleet each robot's rules keep to its own territory until it is
//! done ([`TargetFinder::set_territory`]).
//!
//! The observation gets [`TARGET_FEATURES`] floats per rule (see
//! [`write_features`]), so the policy sees how far each target is and what
//! lies around it (with `EnvConfig::target_chance` also its estimated
//! chance of dirt). The moves of the action set stay actions too; with
//! `mask_actions` they are masked out while any target exists, so a
//! masked policy only chooses targets (and stays once the map is done).

use std::collections::VecDeque;

use crate::config::EnvConfig;
use crate::estimate::{BestRate, DirtEstimate};
use crate::map::{Cell, GridMap};
use crate::sensor::SensorConfig;

/// The rules, in action order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetRule {
    Nearest,
    Wall,
    Corner,
    NextToDirt,
    Probe,
    Likely,
    Fresh,
}

impl TargetRule {
    pub const ALL: [Self; TARGET_RULES] = [
        Self::Nearest,
        Self::Wall,
        Self::Corner,
        Self::NextToDirt,
        Self::Probe,
        Self::Likely,
        Self::Fresh,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::Nearest => "nearest",
            Self::Wall => "wall",
            Self::Corner => "corner",
            Self::NextToDirt => "next-to-dirt",
            Self::Probe => "probe",
            Self::Likely => "likely",
            Self::Fresh => "fresh",
        }
    }
}

/// Number of rules (target actions) at most; without
/// `EnvConfig::target_likely` and `EnvConfig::target_fresh` the first
/// [`BASE_RULES`].
pub const TARGET_RULES: usize = 7;
/// The rules every target-waypoint env has (all but `likely` and `fresh`).
pub const BASE_RULES: usize = 5;
/// Observation floats per rule.
pub const TARGET_FEATURES: usize = 7;
/// Observation floats after the rules' with `EnvConfig::target_yields`:
/// what each kind of cell has yielded so far (open floor, by a wall, in a
/// corner: the share sampled, and the share of those sampled found dirty).
pub const YIELD_FEATURES: usize = 6;
/// Observation floats after the yields' with
/// `EnvConfig::target_clustering` (see [`write_clustering`]).
pub const CLUSTER_FEATURES: usize = 4;
/// Regions a side of the `fresh` rule's split of the map.
pub const FRESH_REGIONS: usize = 4;
/// The probe spacing of the `probe` rule (the adaptive heuristic's default).
pub const PROBE_SPACING: usize = 3;

/// One rule's target: the cell, its distance in moves and the movement
/// index of the first move towards it (0 when the robot stands on it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Target {
    pub cell: Cell,
    pub moves: u32,
    pub first_move: usize,
}

impl Target {
    /// The action (`2 * p + S`) that goes towards this target and samples
    /// on arrival.
    pub fn action(&self) -> usize {
        if self.moves == 0 {
            1
        } else {
            2 * self.first_move + (self.moves == 1) as usize
        }
    }
}

/// Each rule's target, or none when no cell is left that it wants.
pub type Targets = [Option<Target>; TARGET_RULES];

/// Finds the targets on one map: what the rules need of the map, computed
/// once, what they need of the samples, kept up to date cell by cell
/// ([`Tally`]), and the search's buffers.
#[derive(Debug, Clone)]
pub struct TargetFinder {
    /// Per cell, obstacles or map edges among its 4 neighbours.
    walls: Vec<u8>,
    /// Free cells of each kind: 0, 1, 2+ obstacles among the 4 neighbours.
    kind_cells: [u32; 3],
    probes: Vec<bool>,
    yields: bool,
    territory: Option<Vec<bool>>,
    /// With the `likely` rule: its rate, none offered yet (the robot's
    /// timings).
    likely: Option<BestRate>,
    /// With the `fresh` rule: each cell's region.
    fresh: Option<Vec<u8>>,
    tally: Tally,
    first: Vec<u8>,
    queue: VecDeque<(Cell, u32)>,
}

/// What the rules need of the sampled channel, counted once and then
/// brought up to date by the cells that changed since the last search: a
/// robot samples one cell a step, and a pass over the whole map for each
/// count was most of a step's time.
///
/// A cell is *open* when it is free and its sampled value is 0; it counts
/// as sampled (for its neighbours and the yields) when the value is above 0.
#[derive(Debug, Clone, Default)]
struct Tally {
    /// The sampled channel these counts are of (each value's bits); empty:
    /// to be counted again from nothing (a new territory).
    seen: Vec<u32>,
    /// Per cell, its 8 neighbours found dirty.
    dirty_near: Vec<u8>,
    /// Per cell, its 8 neighbours sampled.
    sampled_near: Vec<u8>,
    /// Per base rule, the open cells it wants: anywhere, in the territory.
    wanted: [[u32; BASE_RULES]; 2],
    /// Per kind of free cell (as `TargetFinder::kind_cells`): sampled, and
    /// found dirty.
    done: [u32; 3],
    dirty: [u32; 3],
    /// With `fresh`, per region: its cells sampled, and its open cells
    /// anywhere and in the territory.
    region_sampled: Vec<u32>,
    region_open: [Vec<u32>; 2],
}

/// Adds one to `x`, or takes one away.
fn bump<T: From<u8> + std::ops::AddAssign + std::ops::SubAssign>(x: &mut T, add: bool) {
    if add {
        *x += T::from(1);
    } else {
        *x -= T::from(1);
    }
}

/// Sentinel of `TargetFinder::first`: not reached yet.
const UNSEEN: u8 = u8::MAX;

impl TargetFinder {
    /// The finder on `map`; with `yields`, of equally near `next-to-dirt`
    /// cells the one with the most dirt found around it is taken (see
    /// `EnvConfig::target_yields`).
    pub fn new(map: &GridMap, yields: bool) -> Self {
        let walls: Vec<u8> = map.cells().map(|c| map.walls_around(c) as u8).collect();
        let mut kind_cells = [0; 3];
        for c in map.free_cells() {
            kind_cells[walls[map.index(c)].min(2) as usize] += 1;
        }
        Self {
            yields,
            walls,
            kind_cells,
            probes: probe_cells(map, PROBE_SPACING),
            territory: None,
            likely: None,
            fresh: None,
            tally: Tally::default(),
            first: vec![UNSEEN; map.len()],
            queue: VecDeque::new(),
        }
    }

    /// The finder with the `likely` rule too, weighing cells by `rate`
    /// (none offered yet: [`BestRate::for_robot`]).
    pub fn with_likely(mut self, rate: BestRate) -> Self {
        self.likely = Some(rate);
        self
    }

    /// The finder with the `fresh` rule too (after `likely` if any).
    pub fn with_fresh(mut self, map: &GridMap) -> Self {
        let r = FRESH_REGIONS;
        self.fresh = Some(map.cells().map(|c| map.region(c, r) as u8).collect());
        self.tally.seen.clear();
        self
    }

    /// The rules that want the nearest cell of some kind, each with the
    /// index it takes in [`Targets`]: the base rules, then `fresh` if on
    /// (a fixed array and its length: no allocation per search).
    fn nearest_kinds(&self) -> ([(usize, TargetRule); BASE_RULES + 1], usize) {
        let mut kinds = [(0, TargetRule::Nearest); BASE_RULES + 1];
        for (k, &rule) in TargetRule::ALL[..BASE_RULES].iter().enumerate() {
            kinds[k] = (k, rule);
        }
        if self.fresh.is_none() {
            return (kinds, BASE_RULES);
        }
        let at = BASE_RULES + self.likely.is_some() as usize;
        kinds[BASE_RULES] = (at, TargetRule::Fresh);
        (kinds, BASE_RULES + 1)
    }

    /// Keeps every rule to `territory` (a cell mask; a fleet's split of the
    /// map) while any cell of it is unsampled (a rule that wants none of
    /// them proposes nothing meanwhile), then lets them go anywhere: robots
    /// of a fleet work apart, as the heuristics' fleets do. `None`: the
    /// whole map (a lone robot).
    pub fn set_territory(&mut self, territory: Option<Vec<bool>>) {
        self.territory = territory;
        self.tally.seen.clear();
    }

    /// The targets of a robot on `pos` (breadth-first with the moves
    /// `deltas`, index 0 the stay), given the sampled channel.
    pub fn find(
        &mut self,
        map: &GridMap,
        pos: Cell,
        sampled: &[f32],
        sensor: &SensorConfig,
        deltas: &[(i32, i32)],
    ) -> Targets {
        // Per rule, the best target in the territory and anywhere.
        let mut mine: Targets = [None; TARGET_RULES];
        let mut any: Targets = [None; TARGET_RULES];
        self.catch_up(map, sampled, sensor);
        let mut likely = self.likely.map(|rate| Likely {
            estimate: DirtEstimate::new(map, sampled, sensor),
            in_territory: rate,
            anywhere: rate,
        });
        let (kinds, n) = self.nearest_kinds();
        let kinds = &kinds[..n];
        // The targets returned: the territory's while it has cells left.
        let (left_mine, left_any) = self.wanted_left(kinds);
        let in_mine = left_mine[0];
        let left = if in_mine { left_mine } else { left_any };
        self.first.fill(UNSEEN);
        self.queue.clear();
        self.first[map.index(pos)] = 0;
        self.queue.push_back((pos, 0));
        while let Some((c, d)) = self.queue.pop_front() {
            // Every rule has a target nearer than this layer or wants no
            // cell left (`likely` weighs every cell: it searches the whole
            // map).
            let best = if in_mine { &mine } else { &any };
            if likely.is_none() && all_found(kinds, &left, best, d) {
                break;
            }
            let i = map.index(c);
            if sampled[i] == 0.0 {
                let target = Target {
                    cell: c,
                    moves: d,
                    first_move: self.first[i] as usize,
                };
                let in_territory = within(&self.territory, i);
                if let Some(likely) = likely.as_mut() {
                    likely.offer(c, d, in_territory);
                }
                self.offer(map, kinds, target, in_territory, [&mut mine, &mut any]);
            }
            self.reach_from(map, pos, (c, d), deltas);
        }
        if let Some(likely) = &likely {
            mine[BASE_RULES] = self.as_target(map, &likely.in_territory);
            any[BASE_RULES] = self.as_target(map, &likely.anywhere);
        }
        // `nearest` wants every cell: none of it means the territory is
        // done.
        if mine[0].is_some() {
            mine
        } else {
            any
        }
    }

    /// The target of `likely`'s best rate, with the search's first move.
    fn as_target(&self, map: &GridMap, best: &BestRate) -> Option<Target> {
        best.best().map(|(cell, moves)| Target {
            cell,
            moves,
            first_move: self.first[map.index(cell)] as usize,
        })
    }

    /// Queues the cells one move from `c` (`d` moves from `pos`) that the
    /// search has not reached yet, each with the first move towards it.
    #[inline]
    fn reach_from(&mut self, map: &GridMap, pos: Cell, (c, d): (Cell, u32), deltas: &[(i32, i32)]) {
        let i = map.index(c);
        for (p, &(dr, dc)) in deltas.iter().enumerate().skip(1) {
            let Some(n) = map.offset(c, dr, dc) else {
                continue;
            };
            let j = map.index(n);
            if map.is_obstacle(n) || self.first[j] != UNSEEN {
                continue;
            }
            self.first[j] = if c == pos { p as u8 } else { self.first[i] };
            self.queue.push_back((n, d + 1));
        }
    }

    /// Offers an open cell the search reached to each rule of `kinds`: it
    /// becomes the rule's target in the territory (if it lies there) and
    /// anywhere where the rule wants it and it is nearer than the target
    /// so far, or as near and first by the rule's tie key.
    #[inline]
    fn offer(
        &self,
        map: &GridMap,
        kinds: &[(usize, TargetRule)],
        target: Target,
        in_territory: bool,
        [mine, any]: [&mut Targets; 2],
    ) {
        let (c, i) = (target.cell, map.index(target.cell));
        for &(k, rule) in kinds {
            let better = |b: &Option<Target>| match b {
                None => true,
                Some(t) => {
                    t.moves == target.moves
                        && self.tie_key(rule, map, c) < self.tie_key(rule, map, t.cell)
                }
            };
            let (m, a) = (better(&mine[k]) && in_territory, better(&any[k]));
            if (m || a) && self.wants(rule, i) {
                if m {
                    mine[k] = Some(target);
                }
                if a {
                    any[k] = Some(target);
                }
            }
        }
    }

    /// Per rule of `kinds`, whether an open cell it wants is left in the
    /// territory, then anywhere: without one, the search would go on to
    /// the last cell it can reach looking for it.
    fn wanted_left(
        &self,
        kinds: &[(usize, TargetRule)],
    ) -> ([bool; BASE_RULES + 1], [bool; BASE_RULES + 1]) {
        let t = &self.tally;
        let (mut mine, mut any) = ([false; BASE_RULES + 1], [false; BASE_RULES + 1]);
        for (j, &(_, rule)) in kinds.iter().enumerate() {
            let left = |w: usize| match rule {
                // A region with nothing sampled and an open cell.
                TargetRule::Fresh => (t.region_sampled.iter().zip(&t.region_open[w]))
                    .any(|(&done, &open)| done == 0 && open > 0),
                _ => t.wanted[w][rule as usize] > 0,
            };
            (any[j], mine[j]) = (left(0), left(1));
        }
        (mine, any)
    }

    /// Brings the tally up to date with `sampled`: the cells whose value
    /// changed since the last search, or every cell after a new territory.
    fn catch_up(&mut self, map: &GridMap, sampled: &[f32], sensor: &SensorConfig) {
        if self.tally.seen.len() != sampled.len() {
            self.count_from_nothing(map);
        }
        // Whole chunks compared first, with no branch per cell: most steps
        // change one cell or none (668 -> 609 ns a step in `bench env`).
        const CHUNK: usize = 32;
        for start in (0..sampled.len()).step_by(CHUNK) {
            let end = (start + CHUNK).min(sampled.len());
            let (seen, now) = (&self.tally.seen[start..end], &sampled[start..end]);
            let differ = seen
                .iter()
                .zip(now)
                .fold(0, |d, (&b, v)| d | (b ^ v.to_bits()));
            if differ == 0 {
                continue;
            }
            for (i, &v) in (start..end).zip(now) {
                if self.tally.seen[i] != v.to_bits() {
                    self.recount(map, i, v, sensor);
                }
            }
        }
    }

    /// The tally of a map with nothing sampled: every free cell open.
    fn count_from_nothing(&mut self, map: &GridMap) {
        let regions = self
            .fresh
            .as_ref()
            .map_or(0, |_| FRESH_REGIONS * FRESH_REGIONS);
        self.tally = Tally {
            seen: vec![0; map.len()],
            dirty_near: vec![0; map.len()],
            sampled_near: vec![0; map.len()],
            region_sampled: vec![0; regions],
            region_open: [vec![0; regions], vec![0; regions]],
            ..Tally::default()
        };
        for (i, &obstacle) in map.obstacles().iter().enumerate() {
            if !obstacle {
                self.count_open(i, true);
            }
        }
    }

    /// Cell `i` now holds `v`: its old value's part of the tally out, the
    /// new one's in.
    fn recount(&mut self, map: &GridMap, i: usize, v: f32, sensor: &SensorConfig) {
        let old = f32::from_bits(self.tally.seen[i]);
        self.count_value(map, i, old, sensor, false);
        self.tally.seen[i] = v.to_bits();
        self.count_value(map, i, v, sensor, true);
    }

    /// Adds (or takes away) what cell `i` holding the sampled value `v`
    /// gives the tally.
    fn count_value(&mut self, map: &GridMap, i: usize, v: f32, sensor: &SensorConfig, add: bool) {
        let free = !map.obstacles()[i];
        if v == 0.0 {
            if free {
                self.count_open(i, add);
            }
            return;
        }
        if v <= 0.0 {
            return; // neither open nor sampled (no sample value is below 0)
        }
        let dirty = reads_dirty(v, sensor);
        let t = &mut self.tally;
        if free {
            let kind = self.walls[i].min(2) as usize;
            bump(&mut t.done[kind], add);
            if dirty {
                bump(&mut t.dirty[kind], add);
            }
        }
        if let Some(region_of) = &self.fresh {
            bump(&mut t.region_sampled[region_of[i] as usize], add);
        }
        for n in neighbours8(map, map.cell_at(i)) {
            let j = map.index(n);
            bump(&mut t.sampled_near[j], add);
            if !dirty {
                continue;
            }
            let wanted_before = t.dirty_near[j] > 0;
            bump(&mut t.dirty_near[j], add);
            // An open neighbour is now next to dirt, or no longer.
            let open = !map.obstacles()[j] && f32::from_bits(t.seen[j]) == 0.0;
            if open && wanted_before != (t.dirty_near[j] > 0) {
                let in_territory = within(&self.territory, j);
                let rule = TargetRule::NextToDirt as usize;
                bump(&mut t.wanted[0][rule], add);
                if in_territory {
                    bump(&mut t.wanted[1][rule], add);
                }
            }
        }
    }

    /// Adds (or takes away) the open cell `i`: the rules that want it and,
    /// with `fresh`, its region's open cells.
    fn count_open(&mut self, i: usize, add: bool) {
        let in_territory = within(&self.territory, i);
        for (k, &rule) in TargetRule::ALL[..BASE_RULES].iter().enumerate() {
            if self.wants(rule, i) {
                bump(&mut self.tally.wanted[0][k], add);
                if in_territory {
                    bump(&mut self.tally.wanted[1][k], add);
                }
            }
        }
        if let Some(region_of) = &self.fresh {
            let r = region_of[i] as usize;
            bump(&mut self.tally.region_open[0][r], add);
            if in_territory {
                bump(&mut self.tally.region_open[1][r], add);
            }
        }
    }

    /// Of equally near targets the one with the smallest key: with
    /// `yields`, for `next-to-dirt` the cell with the most dirty finds
    /// around it; then (every rule) the first in sweep order.
    fn tie_key(&self, rule: TargetRule, map: &GridMap, c: Cell) -> (usize, (u16, i32)) {
        let around = match rule {
            TargetRule::NextToDirt if self.yields => self.tally.dirty_near[map.index(c)] as usize,
            _ => 0,
        };
        (8 - around, sweep_key(c))
    }

    /// Per kind of free cell (0, 1, 2+ obstacles among its 4 neighbours):
    /// the share sampled, then the share of the sampled found dirty, at the
    /// last search.
    fn write_yields(&self, out: &mut [f32]) {
        let t = &self.tally;
        for k in 0..3 {
            out[k] = t.done[k] as f32 / (self.kind_cells[k] as f32).max(1.0);
            out[3 + k] = t.dirty[k] as f32 / (t.done[k] as f32).max(1.0);
        }
    }

    /// Whether `rule` wants the cell of index `i` (an unsampled free cell).
    fn wants(&self, rule: TargetRule, i: usize) -> bool {
        match rule {
            TargetRule::Nearest => true,
            TargetRule::Wall => self.walls[i] >= 1,
            TargetRule::Corner => self.walls[i] >= 2,
            TargetRule::NextToDirt => self.tally.dirty_near[i] > 0,
            TargetRule::Probe => self.probes[i],
            TargetRule::Fresh => self
                .fresh
                .as_ref()
                .is_some_and(|region_of| self.tally.region_sampled[region_of[i] as usize] == 0),
            // Weighed apart: the best rate, not the nearest it wants.
            TargetRule::Likely => false,
        }
    }
}

/// Whether the search can stop at a layer `d` moves away: every rule of
/// `kinds` has a target nearer (in `best`) or wants no cell `left`.
fn all_found(
    kinds: &[(usize, TargetRule)],
    left: &[bool; BASE_RULES + 1],
    best: &Targets,
    d: u32,
) -> bool {
    (kinds.iter().zip(left)).all(|(&(k, _), &left)| !left || best[k].is_some_and(|t| t.moves < d))
}

/// Writes the features of the `config.target_rules()` rules' targets (found
/// by `finder`) into
/// `out`: [`TARGET_FEATURES`] floats each, then with
/// `config.target_chance` one float each (and with `config.target_rate`
/// one more each), then with `config.target_yields` the
/// [`YIELD_FEATURES`] and with `config.target_clustering` the
/// [`CLUSTER_FEATURES`]. A rule's features: present (1, else all 0),
/// moves away / (rows + cols), the row and column offset / rows and /
/// cols, obstacles among its 4 neighbours / 4, and of its 8 neighbours the
/// share sampled dirty and the share sampled; its chance is the estimated
/// chance of dirt of its cell ([`DirtEstimate::chance`], 0 if none); its
/// rate the expected dirt per second of the way there and its sample
/// ([`BestRate::rate`]) over the best of the targets' (0 if none).
/// `finder`'s last search must have been of `sampled`: the neighbour
/// counts and yields are its tally's.
pub fn write_features(
    finder: &TargetFinder,
    targets: &Targets,
    config: &EnvConfig,
    map: &GridMap,
    pos: Cell,
    sampled: &[f32],
    out: &mut [f32],
) {
    debug_assert!(finder
        .tally
        .seen
        .iter()
        .zip(sampled)
        .all(|(&b, v)| b == v.to_bits()));
    let (rules, sensor) = (config.target_rules(), &config.sensor);
    let (rows, cols) = (map.rows() as f32, map.cols() as f32);
    let (per_rule, rest) = out.split_at_mut(rules * TARGET_FEATURES);
    let (estimated, yields) = rest.split_at_mut(config.estimate_features() * rules);
    if config.target_yields {
        let (yields, clustering) = yields.split_at_mut(YIELD_FEATURES);
        finder.write_yields(yields);
        if config.target_clustering {
            write_clustering(map, sampled, sensor, clustering);
        }
    }
    if config.target_chance {
        let (chances, rates) = estimated.split_at_mut(rules);
        let estimate = DirtEstimate::new(map, sampled, sensor);
        for (t, f) in targets[..rules].iter().zip(chances.iter_mut()) {
            *f = t.map_or(0.0, |t| estimate.chance(t.cell));
        }
        if config.target_rate {
            let timing = BestRate::for_robot(config, map.cell_size);
            for ((t, &chance), f) in targets[..rules]
                .iter()
                .zip(chances.iter())
                .zip(rates.iter_mut())
            {
                *f = t.map_or(0.0, |t| timing.rate(t.moves, chance));
            }
            let best = rates.iter().copied().fold(0.0, f32::max);
            if best > 0.0 {
                rates.iter_mut().for_each(|r| *r /= best);
            }
        }
    }
    for (t, f) in targets[..rules]
        .iter()
        .zip(per_rule.chunks_exact_mut(TARGET_FEATURES))
    {
        let Some(t) = t else {
            f.fill(0.0);
            continue;
        };
        let (i, tally) = (map.index(t.cell), &finder.tally);
        f[0] = 1.0;
        f[1] = t.moves as f32 / (rows + cols);
        f[2] = (t.cell.row as f32 - pos.row as f32) / rows;
        f[3] = (t.cell.col as f32 - pos.col as f32) / cols;
        f[4] = finder.walls[i] as f32 / 4.0;
        f[5] = tally.dirty_near[i] as f32 / 8.0;
        f[6] = tally.sampled_near[i] as f32 / 8.0;
    }
}

/// Whether dirt found tells of dirt next to it. Of the sampled cells, two
/// groups: those with a cell found dirty among their 8 neighbours, and
/// those with sampled neighbours all found clean. Per group the share
/// found dirty, then how sure that share is, n / (n + 5) for the group's n
/// cells (0 when there are none). Uniformly strewn dirt gives both shares
/// alike; blobs give the first far above the second.
pub fn write_clustering(map: &GridMap, sampled: &[f32], sensor: &SensorConfig, out: &mut [f32]) {
    // [next to a dirty find, next to clean finds only]: cells, dirty.
    let mut cells = [0.0f32; 2];
    let mut dirty = [0.0f32; 2];
    for c in map.free_cells() {
        if sampled[map.index(c)] == 0.0 {
            continue;
        }
        // One pass over the neighbours: any sampled, any found dirty.
        let (mut near_sample, mut near_dirt) = (false, false);
        for n in neighbours8(map, c) {
            near_sample |= sampled[map.index(n)] > 0.0;
            near_dirt |= found_dirty(map, n, sampled, sensor);
        }
        let group = match (near_dirt, near_sample) {
            (true, _) => 0,
            (false, true) => 1,
            (false, false) => continue,
        };
        cells[group] += 1.0;
        dirty[group] += found_dirty(map, c, sampled, sensor) as u8 as f32;
    }
    for g in 0..2 {
        out[g] = dirty[g] / cells[g].max(1.0);
        out[2 + g] = cells[g] / (cells[g] + 5.0);
    }
}

/// The cell was sampled and its first sample read dirty.
pub fn found_dirty(map: &GridMap, c: Cell, sampled: &[f32], sensor: &SensorConfig) -> bool {
    reads_dirty(sampled[map.index(c)], sensor)
}

/// A sampled-channel value `v` is a sample that read dirty (0: none).
fn reads_dirty(v: f32, sensor: &SensorConfig) -> bool {
    v > 0.0 && sensor.is_dirty(2.0 * v - 1.0)
}

/// The `likely` rule during one search: the dirt estimate, and the best
/// rate in the territory and anywhere.
struct Likely<'a> {
    estimate: DirtEstimate<'a>,
    in_territory: BestRate,
    anywhere: BestRate,
}

impl Likely<'_> {
    /// Weighs the unsampled cell `c`, `d` moves away.
    #[inline]
    fn offer(&mut self, c: Cell, d: u32, in_territory: bool) {
        let chance = self.estimate.chance(c);
        if in_territory {
            self.in_territory.offer(c, d, chance);
        }
        self.anywhere.offer(c, d, chance);
    }
}

/// Whether cell `i` lies in `territory` (none: the whole map).
fn within(territory: &Option<Vec<bool>>, i: usize) -> bool {
    territory.as_ref().is_none_or(|t| t[i])
}

/// The 8 neighbours of `c` on the map.
pub fn neighbours8(map: &GridMap, c: Cell) -> impl Iterator<Item = Cell> + '_ {
    (-1..=1)
        .flat_map(|dr| (-1..=1).map(move |dc| (dr, dc)))
        .filter(|&d| d != (0, 0))
        .filter_map(move |(dr, dc)| map.offset(c, dr, dc))
}

/// Sweep order: by column west to east, even columns north to south, odd
/// columns south to north (the boustrophedon).
pub fn sweep_key(c: Cell) -> (u16, i32) {
    let row = c.row as i32;
    (c.col, if c.col.is_multiple_of(2) { row } else { -row })
}

/// One probe per `s` x `s` block: the block's free cell with the fewest
/// obstacles around it, of those the nearest its centre (ties: the first in
/// row-major order); blocks with no free cell have none.
pub fn probe_cells(map: &GridMap, s: usize) -> Vec<bool> {
    let mut probes = vec![false; map.len()];
    // Blocks start inside the outer wall (row and column 0 are a wall on
    // every generated map).
    for br in (1..map.rows()).step_by(s) {
        for bc in (1..map.cols()).step_by(s) {
            let centre = (
                br as f32 + (s as f32 - 1.0) / 2.0,
                bc as f32 + (s as f32 - 1.0) / 2.0,
            );
            let best = (br..(br + s).min(map.rows()))
                .flat_map(|r| {
                    (bc..(bc + s).min(map.cols())).map(move |c| Cell::new(r as u16, c as u16))
                })
                .filter(|&c| !map.is_obstacle(c))
                .min_by(|a, b| {
                    let d = |c: &Cell| {
                        (c.row as f32 - centre.0).powi(2) + (c.col as f32 - centre.1).powi(2)
                    };
                    map.walls_around(*b)
                        .cmp(&map.walls_around(*a))
                        .then(d(a).total_cmp(&d(b)))
                });
            if let Some(c) = best {
                probes[map.index(c)] = true;
            }
        }
    }
    probes
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::action::ActionSet;
    use crate::generate::GenSpec;

    fn find(text: &str, pos: Cell, sampled_dirty: &[(Cell, f32)]) -> (GridMap, Targets) {
        let map = GridMap::parse("t", text).unwrap();
        let mut sampled = vec![0.0; map.len()];
        for &(c, score) in sampled_dirty {
            sampled[map.index(c)] = crate::sampled_value(score);
        }
        let mut f = TargetFinder::new(&map, false);
        let t = f.find(
            &map,
            pos,
            &sampled,
            &SensorConfig::default(),
            ActionSet::Compass.deltas(),
        );
        (map, t)
    }

    #[test]
    fn each_rule_proposes_its_nearest_unsampled_cell() {
        let text = "#######\n#S....#\n#.....#\n#.....#\n#######\n";
        let at = Cell::new(2, 3);
        let (_, t) = find(text, at, &[(Cell::new(2, 3), 0.0), (Cell::new(2, 4), 0.9)]);
        let cell = |k: usize| t[k].map(|t| t.cell);
        // One move away and unsampled: (1, 3), (3, 3), (2, 2). Sweep order
        // takes column 2 first, and column 3 (odd) from the south.
        assert_eq!(cell(0), Some(Cell::new(2, 2)));
        assert_eq!(t[0].unwrap().moves, 1);
        assert_eq!(cell(1), Some(Cell::new(3, 3)));
        // The four corners are 3 moves away; column 1 first, from the south.
        assert_eq!(cell(2), Some(Cell::new(3, 1)));
        assert_eq!(t[2].unwrap().moves, 3);
        // Next to the dirty find at (2, 4): (1, 3) and (3, 3) at one move.
        assert_eq!(cell(3), Some(Cell::new(3, 3)));
        assert!(t[4].is_some());
    }

    #[test]
    fn a_target_is_reached_by_a_shortest_path_and_sampled_on_arrival() {
        // A wall between the robot and the one cell left.
        let text = "#####\n#S#.#\n#...#\n#####\n";
        let done: Vec<_> = [(1, 1), (2, 1), (2, 2), (2, 3)]
            .map(|(r, c)| (Cell::new(r, c), 0.0))
            .to_vec();
        let (_, t) = find(text, Cell::new(1, 1), &done);
        let left = t[0].unwrap();
        assert_eq!((left.cell, left.moves), (Cell::new(1, 3), 4));
        // First move south (compass index 3), no sample yet.
        assert_eq!(left.action(), 2 * 3);
        // One move south of it: north and sample on arrival.
        let (_, t) = find(text, Cell::new(2, 3), &done);
        assert_eq!(t[0].unwrap().action(), 2 + 1);
        // Standing on it: stay and sample.
        let (_, t) = find(text, Cell::new(1, 3), &done);
        assert_eq!(t[0].unwrap().action(), 1);
    }

    #[test]
    fn rules_with_nothing_left_propose_nothing() {
        let text = "####\n#S.#\n####\n";
        let (_, t) = find(
            text,
            Cell::new(1, 1),
            &[(Cell::new(1, 1), 0.0), (Cell::new(1, 2), 0.0)],
        );
        assert!(t.iter().all(Option::is_none));
        let (_, t) = find(text, Cell::new(1, 1), &[(Cell::new(1, 1), 0.0)]);
        // Only (1, 2) is left: a corner; no dirt found, so no next-to-dirt.
        assert!(t[0].is_some() && t[1].is_some() && t[2].is_some());
        assert!(t[3].is_none());
    }

    /// Moves from `from` to every cell by `deltas` (index 0 the stay).
    fn moves_from(map: &GridMap, from: Cell, deltas: &[(i32, i32)]) -> Vec<Option<u32>> {
        let mut dist = vec![None; map.len()];
        dist[map.index(from)] = Some(0);
        let mut queue = VecDeque::from([from]);
        while let Some(c) = queue.pop_front() {
            let d = dist[map.index(c)].unwrap();
            for &(dr, dc) in &deltas[1..] {
                if let Some(n) = map.offset(c, dr, dc).filter(|&n| !map.is_obstacle(n)) {
                    if dist[map.index(n)].is_none() {
                        dist[map.index(n)] = Some(d + 1);
                        queue.push_back(n);
                    }
                }
            }
        }
        dist
    }

    /// The rules' targets by their definition, with nothing saved: every
    /// reachable unsampled cell a rule wants, the nearest by moves, ties
    /// by the rule's key; the territory's while it has any left.
    fn reference(
        map: &GridMap,
        pos: Cell,
        sampled: &[f32],
        yields: bool,
        fresh: bool,
        territory: Option<&[bool]>,
    ) -> Vec<Option<(Cell, u32)>> {
        let sensor = SensorConfig::default();
        let dist = moves_from(map, pos, ActionSet::Compass.deltas());
        let dirty_around = |c: Cell| {
            neighbours8(map, c)
                .filter(|&n| found_dirty(map, n, sampled, &sensor))
                .count()
        };
        let probes = probe_cells(map, PROBE_SPACING);
        let tried = |c: Cell| {
            map.free_cells().any(|n| {
                map.region(n, FRESH_REGIONS) == map.region(c, FRESH_REGIONS)
                    && sampled[map.index(n)] > 0.0
            })
        };
        let wants = |rule: TargetRule, c: Cell| match rule {
            TargetRule::Nearest => true,
            TargetRule::Wall => map.walls_around(c) >= 1,
            TargetRule::Corner => map.walls_around(c) >= 2,
            TargetRule::NextToDirt => dirty_around(c) > 0,
            TargetRule::Probe => probes[map.index(c)],
            TargetRule::Fresh => !tried(c),
            TargetRule::Likely => unreachable!(),
        };
        let open: Vec<Cell> = map
            .free_cells()
            .filter(|&c| sampled[map.index(c)] == 0.0 && dist[map.index(c)].is_some())
            .collect();
        let mine: Vec<Cell> = open
            .iter()
            .copied()
            .filter(|&c| territory.is_none_or(|t| t[map.index(c)]))
            .collect();
        let cells = if mine.is_empty() { open } else { mine };
        let mut rules: Vec<TargetRule> = TargetRule::ALL[..BASE_RULES].to_vec();
        if fresh {
            rules.push(TargetRule::Fresh);
        }
        rules
            .iter()
            .map(|&rule| {
                let key = |c: Cell| {
                    let around = if rule == TargetRule::NextToDirt && yields {
                        dirty_around(c)
                    } else {
                        0
                    };
                    (dist[map.index(c)].unwrap(), 8 - around, sweep_key(c))
                };
                cells
                    .iter()
                    .copied()
                    .filter(|&c| wants(rule, c))
                    .min_by_key(|&c| key(c))
                    .map(|c| (c, dist[map.index(c)].unwrap()))
            })
            .collect()
    }

    #[test]
    fn targets_are_the_nearest_wanted_cells_by_their_definition() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let specs = [
            "gen:12x12:floor:open:seed=1",
            "gen:16x16:clusters:rooms:seed=2",
            "gen:14x14:near-obstacles:corridors:seed=3",
        ];
        let deltas = ActionSet::Compass.deltas();
        for spec in specs {
            let map = GenSpec::parse(spec).unwrap().generate().unwrap();
            let free: Vec<Cell> = map.free_cells().collect();
            for case in 0..60 {
                let (yields, fresh) = (case % 2 == 0, case % 3 == 0);
                let share = rng.random_range(0.0..1.0);
                let mut sampled = vec![0.0; map.len()];
                for &c in &free {
                    if rng.random_bool(share) {
                        sampled[map.index(c)] =
                            crate::sampled_value(if rng.random_bool(0.3) { 0.9 } else { -0.9 });
                    }
                }
                let territory: Option<Vec<bool>> = (case % 4 == 1).then(|| {
                    let band = rng.random_range(0..map.rows() as u16);
                    map.cells().map(|c| c.row <= band).collect()
                });
                let pos = free[rng.random_range(0..free.len())];
                let mut finder = TargetFinder::new(&map, yields);
                if fresh {
                    finder = finder.with_fresh(&map);
                }
                finder.set_territory(territory.clone());
                let t = finder.find(&map, pos, &sampled, &SensorConfig::default(), deltas);
                let expected = reference(&map, pos, &sampled, yields, fresh, territory.as_deref());
                let rules = BASE_RULES + fresh as usize;
                let got: Vec<_> = t[..rules]
                    .iter()
                    .map(|t| t.map(|t| (t.cell, t.moves)))
                    .collect();
                assert_eq!(got, expected, "{spec}, case {case}, robot on {pos}");
                // Each first move is a step along a shortest path.
                for t in t[..rules].iter().flatten().filter(|t| t.moves > 0) {
                    let (dr, dc) = deltas[t.first_move];
                    let next = map.offset(pos, dr, dc).unwrap();
                    let from_next = moves_from(&map, next, deltas)[map.index(t.cell)];
                    assert_eq!(from_next, Some(t.moves - 1), "{spec}, case {case}");
                }
                assert!(t[rules..].iter().all(Option::is_none));
            }
        }
    }

    /// The features a target's neighbours and the yields give, by their
    /// definition: counted from `sampled` with nothing saved.
    fn features_by_definition(map: &GridMap, sampled: &[f32], targets: &Targets) -> Vec<f32> {
        let sensor = SensorConfig::default();
        let mut out = Vec::new();
        for t in targets[..BASE_RULES].iter().flatten() {
            let near = |f: &dyn Fn(Cell) -> bool| {
                neighbours8(map, t.cell).filter(|&n| f(n)).count() as f32 / 8.0
            };
            out.push(near(&|n| found_dirty(map, n, sampled, &sensor)));
            out.push(near(&|n| sampled[map.index(n)] > 0.0));
        }
        let (mut cells, mut done, mut dirty) = ([0.0f32; 3], [0.0f32; 3], [0.0f32; 3]);
        for c in map.free_cells() {
            let k = map.walls_around(c).min(2);
            cells[k] += 1.0;
            if sampled[map.index(c)] > 0.0 {
                done[k] += 1.0;
                dirty[k] += found_dirty(map, c, sampled, &sensor) as u8 as f32;
            }
        }
        out.extend((0..3).map(|k| done[k] / cells[k].max(1.0)));
        out.extend((0..3).map(|k| dirty[k] / done[k].max(1.0)));
        out
    }

    #[test]
    fn one_finder_kept_through_a_mission_finds_what_a_fresh_one_would() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let map = GenSpec::parse("gen:14x14:clusters:rooms:seed=4")
            .unwrap()
            .generate()
            .unwrap();
        let free: Vec<Cell> = map.free_cells().collect();
        let deltas = ActionSet::Compass.deltas();
        let config = EnvConfig {
            target_waypoints: true,
            target_yields: true,
            ..EnvConfig::default()
        };
        let sensor = SensorConfig::default();
        for fresh in [false, true] {
            let mut kept = TargetFinder::new(&map, true);
            if fresh {
                kept = kept.with_fresh(&map);
            }
            let mut sampled = vec![0.0; map.len()];
            for step in 0..400 {
                match step {
                    // A fleet's split, then the whole map again.
                    100 => kept.set_territory(Some(map.cells().map(|c| c.col < 7).collect())),
                    250 => kept.set_territory(None),
                    // A new episode: nothing sampled.
                    200 => sampled.fill(0.0),
                    _ => {}
                }
                // One to three cells sampled a step (a fleet's shared ones
                // too), now and then one sampled before read again.
                for _ in 0..rng.random_range(1..=3) {
                    let c = free[rng.random_range(0..free.len())];
                    let score = if rng.random_bool(0.3) { 0.9 } else { -0.9 };
                    sampled[map.index(c)] = crate::sampled_value(score);
                }
                let pos = free[rng.random_range(0..free.len())];
                let mut new = kept.clone();
                new.tally.seen.clear();
                let got = kept.find(&map, pos, &sampled, &sensor, deltas);
                let want = new.find(&map, pos, &sampled, &sensor, deltas);
                assert_eq!(got, want, "step {step}, fresh {fresh}");
                let mut obs = vec![0.0; config.targets_len()];
                write_features(&kept, &got, &config, &map, pos, &sampled, &mut obs);
                let per_rule = obs[..BASE_RULES * TARGET_FEATURES].chunks(TARGET_FEATURES);
                let mut features: Vec<f32> = per_rule
                    .filter(|f| f[0] == 1.0)
                    .flat_map(|f| [f[5], f[6]])
                    .collect();
                features.extend(&obs[BASE_RULES * TARGET_FEATURES..]);
                assert_eq!(
                    features,
                    features_by_definition(&map, &sampled, &got),
                    "step {step}"
                );
            }
        }
    }
}
