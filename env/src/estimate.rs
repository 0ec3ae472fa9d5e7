//! What the samples so far say of an unsampled cell's chance of dirt (not
//! in the paper): counts, no learning. Used by the `bayes` heuristic and by
//! the `likely` target rule (`EnvConfig::target_likely`).
//!
//! A cell's chance is the yield of cells of its kind so far (open floor, by
//! one wall, in a corner: obstacles or the edge among its 4 neighbours),
//! times how much more or less often cells were found dirty next to a dirty
//! find, or next to clean finds only, than cells overall (1 for a cell with
//! no sampled 8-neighbour). Every share starts from [`DirtEstimate::WEIGHT`]
//! pseudo-samples at the overall yield, which itself starts from as many at
//! [`DirtEstimate::PRIOR`]: with few samples the estimate is flat and a
//! robot goes to the nearest cell, as a sweep does; as the counts grow it
//! goes where the dirt of this map has been.
//!
//! The weight was chosen on training maps only (seeds 0-7 of the held-out
//! suite's six generated families, one `bayes` robot, recall at a third of
//! T_cov, IQM): 4: 38.0 %, 6: 41.3 %, 8: 42.3 %, 12: 40.0 %, 16: 43.0 %
//! (mean 43.3 % against 43.5 % for 8), 32: 39.6 %; coverage 35.4 %.

use crate::config::EnvConfig;
use crate::map::{Cell, GridMap};
use crate::sensor::SensorConfig;
use crate::targets::{found_dirty, neighbours8};

/// Counts of dirty finds over samples.
type Counts = (f32, f32);

/// The counts behind every cell's chance, gathered once per state.
#[derive(Debug, Clone)]
pub struct DirtEstimate<'a> {
    map: &'a GridMap,
    sampled: &'a [f32],
    sensor: &'a SensorConfig,
    /// Per kind of cell (0, 1, 2+ obstacles among its 4 neighbours).
    kind: [Counts; 3],
    /// Cells with a sampled 8-neighbour: none of those dirty, some dirty.
    next_to: [Counts; 2],
    /// The share of samples found dirty (with the prior).
    overall: f32,
}

impl<'a> DirtEstimate<'a> {
    /// The chance of dirt a map is given before its first sample.
    pub const PRIOR: f32 = 0.15;
    /// Pseudo-samples behind every share (module docs: how it was chosen).
    pub const WEIGHT: f32 = 8.0;

    /// The counts of the robot's knowledge: `sampled` is the sampled
    /// channel (0 = not sampled), read dirty by `sensor`.
    pub fn new(map: &'a GridMap, sampled: &'a [f32], sensor: &'a SensorConfig) -> Self {
        let counts = Self {
            map,
            sampled,
            sensor,
            kind: [(0.0, 0.0); 3],
            next_to: [(0.0, 0.0); 2],
            overall: Self::PRIOR,
        };
        let (mut kind, mut next_to, mut total) = ([(0.0, 0.0); 3], [(0.0, 0.0); 2], (0.0, 0.0));
        for c in map.free_cells().filter(|&c| counts.is_sampled(c)) {
            let d = counts.is_dirty(c) as u8 as f32;
            add(&mut kind[map.walls_around(c).min(2)], d);
            add(&mut total, d);
            if let Some(g) = counts.next_to_class(c) {
                add(&mut next_to[g], d);
            }
        }
        Self {
            kind,
            next_to,
            overall: (total.0 + Self::WEIGHT * Self::PRIOR) / (total.1 + Self::WEIGHT),
            ..counts
        }
    }

    /// The estimated chance that `c` is dirty, in [0, 1].
    pub fn chance(&self, c: Cell) -> f32 {
        let by_kind = self.share(self.kind[self.map.walls_around(c).min(2)]);
        let lift = self
            .next_to_class(c)
            .map_or(1.0, |g| self.share(self.next_to[g]) / self.overall);
        (by_kind * lift).min(1.0)
    }

    fn share(&self, (dirty, samples): Counts) -> f32 {
        (dirty + Self::WEIGHT * self.overall) / (samples + Self::WEIGHT)
    }

    /// 1 if a sampled 8-neighbour of `c` was found dirty, 0 if some were
    /// sampled and none dirty, none if none was sampled.
    fn next_to_class(&self, c: Cell) -> Option<usize> {
        let mut class = None;
        for n in neighbours8(self.map, c) {
            if self.is_dirty(n) {
                return Some(1);
            }
            if self.is_sampled(n) {
                class = Some(0);
            }
        }
        class
    }

    fn is_sampled(&self, c: Cell) -> bool {
        self.sampled[self.map.index(c)] > 0.0
    }

    fn is_dirty(&self, c: Cell) -> bool {
        found_dirty(self.map, c, self.sampled, self.sensor)
    }
}

fn add(counts: &mut Counts, dirty: f32) {
    counts.0 += dirty;
    counts.1 += 1.0;
}

/// Of cells reached in `moves`, the one with the most expected dirt per
/// second of the way there and its sample: `chance / (moves x move_seconds
/// + sample_seconds)`. Fed cells nearest first, it keeps the nearest of
///   equal ones.
#[derive(Debug, Clone, Copy)]
pub struct BestRate {
    move_seconds: f32,
    sample_seconds: f32,
    best: Option<(f32, Cell, u32)>,
}

impl BestRate {
    /// None offered yet, for a robot whose moves take `move_seconds` each
    /// and samples `sample_seconds`.
    pub fn new(move_seconds: f32, sample_seconds: f32) -> Self {
        Self {
            move_seconds,
            sample_seconds,
            best: None,
        }
    }

    /// With the motion model of `config` on a map of `cell_size` metres:
    /// a one-cell move's time and the sample's.
    pub fn for_robot(config: &EnvConfig, cell_size: f32) -> Self {
        Self::new(
            config.step_seconds(1.0, cell_size, false),
            config.seconds_per_sample,
        )
    }

    /// Expected dirt per second of a cell `moves` away with `chance`.
    pub fn rate(&self, moves: u32, chance: f32) -> f32 {
        chance / (moves as f32 * self.move_seconds + self.sample_seconds)
    }

    pub fn offer(&mut self, c: Cell, moves: u32, chance: f32) {
        let rate = self.rate(moves, chance);
        if self.best.is_none_or(|(r, _, _)| rate > r) {
            self.best = Some((rate, c, moves));
        }
    }

    /// The best cell and its moves away.
    pub fn best(&self) -> Option<(Cell, u32)> {
        self.best.map(|(_, c, m)| (c, m))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::sampled_value;

    #[test]
    fn a_cell_next_to_a_dirty_find_is_likelier_than_one_next_to_clean_finds() {
        // Open 5x5: dirt found at (2, 2), clean at (0, 0) and (0, 1).
        let map = GridMap::parse("t", "S....\n.....\n.....\n.....\n.....\n").unwrap();
        let sensor = SensorConfig::default();
        let mut sampled = vec![0.0; map.len()];
        let mut mark = |r, c, score| sampled[map.index(Cell::new(r, c))] = sampled_value(score);
        mark(2, 2, 0.9);
        mark(2, 3, 0.8);
        mark(0, 0, 0.0);
        mark(0, 1, 0.0);
        let e = DirtEstimate::new(&map, &sampled, &sensor);
        let next_to_dirt = e.chance(Cell::new(1, 2));
        let next_to_clean = e.chance(Cell::new(1, 0));
        let far = e.chance(Cell::new(4, 0));
        assert!(
            next_to_dirt > far && far > next_to_clean,
            "{next_to_dirt} {far} {next_to_clean}"
        );
        assert!((0.0..=1.0).contains(&next_to_dirt));
    }

    #[test]
    fn before_any_sample_every_cell_has_the_prior_and_the_nearest_wins() {
        let map = GridMap::parse("t", "S...\n....\n").unwrap();
        let sampled = vec![0.0; map.len()];
        let sensor = SensorConfig::default();
        let e = DirtEstimate::new(&map, &sampled, &sensor);
        assert!(map
            .free_cells()
            .all(|c| (e.chance(c) - DirtEstimate::PRIOR).abs() < 1e-6));
        let mut best = BestRate::new(4.0, 5.0);
        best.offer(Cell::new(0, 1), 1, e.chance(Cell::new(0, 1)));
        best.offer(Cell::new(1, 0), 1, e.chance(Cell::new(1, 0)));
        best.offer(Cell::new(1, 1), 2, e.chance(Cell::new(1, 1)));
        assert_eq!(best.best(), Some((Cell::new(0, 1), 1)));
    }
}
