//! Dirt models: where dirt gathers on a map. Levels are rounded to tenths
//! (the map format's resolution), so every generated map round-trips through
//! a map file exactly. The start cell is always clean, as in the format.
//!
//! A dirt density `D` (`gen:...:dirt=D`) fixes the share of dirty free
//! cells: every model then ranks the free cells by how likely its structure
//! makes them dirty (a propensity, with random jitter) and makes the top
//! `round(D * free)` dirty, so a model keeps its shape at any density.
//! Without a density a model draws as it always has (old specs give the
//! same maps), except `floor`, whose default density is
//! [`FLOOR_DEFAULT_DENSITY`].

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::map::{Cell, GridMap};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum DirtModel {
    /// The paper's: dirt gathers along walls and around obstacles. A free
    /// cell with an obstacle (or the map's edge) among its 4 neighbours is
    /// dirty with probability 0.75, others with 0.05; levels grow with the
    /// number of such neighbours.
    #[default]
    NearObstacles,
    /// Stochastic blobs (the paper's future work asks for random dirt
    /// patterns): about one blob per 25 free cells, each a Gaussian bump of
    /// random peak (0.5-1) and radius (1-2.5 cells); levels below 0.15 are 0.
    Clusters,
    /// Every free cell is dirty with probability 0.3, at a level uniform in
    /// 0.1-1.
    Uniform,
    /// A real floor: mostly clean, dirt in corners (two or more walls
    /// around), along walls, and in a few spills (one small blob per 60 free
    /// cells, at least one); a little anywhere else. Always drawn at a
    /// density, [`FLOOR_DEFAULT_DENSITY`] unless one is given.
    Floor,
}

/// The share of dirty free cells of the `floor` model when no density is
/// given.
pub const FLOOR_DEFAULT_DENSITY: f32 = 0.15;

/// The dirt models by name.
pub const DIRT_MODELS: &[&str] = &["near-obstacles", "clusters", "uniform", "floor"];

impl DirtModel {
    pub fn name(self) -> &'static str {
        match self {
            Self::NearObstacles => "near-obstacles",
            Self::Clusters => "clusters",
            Self::Uniform => "uniform",
            Self::Floor => "floor",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "near-obstacles" => Some(Self::NearObstacles),
            "clusters" => Some(Self::Clusters),
            "uniform" => Some(Self::Uniform),
            "floor" => Some(Self::Floor),
            _ => None,
        }
    }

    /// Replaces the map's dirt with a draw from this model (at its own
    /// density).
    pub fn apply<R: Rng + ?Sized>(self, map: &mut GridMap, rng: &mut R) {
        self.apply_at(map, None, rng)
    }

    /// Replaces the map's dirt with a draw from this model; with
    /// `Some(density)` (in (0, 1]) that share of the free cells is dirty.
    pub fn apply_at<R: Rng + ?Sized>(self, map: &mut GridMap, density: Option<f32>, rng: &mut R) {
        let density = match self {
            Self::Floor => Some(density.unwrap_or(FLOOR_DEFAULT_DENSITY)),
            _ => density,
        };
        let levels = match density {
            Some(d) => self.levels_at_density(map, d, rng),
            None => self.levels(map, rng),
        };
        let start = map.start();
        for c in map.free_cells().collect::<Vec<_>>() {
            let level = if c == start {
                0.0
            } else {
                quantise(levels[map.index(c)])
            };
            map.set_dirt(c, level);
        }
    }

    /// The model's own draw (no density), as before densities existed.
    fn levels<R: Rng + ?Sized>(self, map: &GridMap, rng: &mut R) -> Vec<f32> {
        let free: Vec<_> = map.free_cells().collect();
        let mut levels = vec![0.0f32; map.len()];
        match self {
            Self::NearObstacles => {
                for &c in &free {
                    let orth = map.walls_around(c);
                    let p = if orth > 0 { 0.75 } else { 0.05 };
                    if rng.random::<f32>() < p {
                        levels[map.index(c)] = 0.15 + 0.2 * orth as f32 + 0.4 * rng.random::<f32>();
                    }
                }
            }
            Self::Clusters => {
                let blobs = (free.len() / 25).max(1);
                let centres: Vec<_> = (0..blobs)
                    .map(|_| {
                        let c = free[rng.random_range(0..free.len())];
                        let peak = 0.5 + 0.5 * rng.random::<f32>();
                        let radius = 1.0 + 1.5 * rng.random::<f32>();
                        (c, peak, radius)
                    })
                    .collect();
                for &c in &free {
                    let mut level = 0.0f32;
                    for &(centre, peak, radius) in &centres {
                        let dr = c.row as f32 - centre.row as f32;
                        let dc = c.col as f32 - centre.col as f32;
                        let d2 = dr * dr + dc * dc;
                        level = level.max(peak * (-d2 / (2.0 * radius * radius)).exp());
                    }
                    if level >= 0.15 {
                        levels[map.index(c)] = level;
                    }
                }
            }
            Self::Uniform => {
                for &c in &free {
                    if rng.random::<f32>() < 0.3 {
                        levels[map.index(c)] = 0.1 + 0.9 * rng.random::<f32>();
                    }
                }
            }
            Self::Floor => unreachable!("floor is always drawn at a density"),
        }
        levels
    }

    /// Levels with exactly `round(density * free)` dirty cells (the start
    /// excluded, it is always clean): the free cells with the highest
    /// propensity under this model, each at the level the model gives it.
    fn levels_at_density<R: Rng + ?Sized>(
        self,
        map: &GridMap,
        density: f32,
        rng: &mut R,
    ) -> Vec<f32> {
        let free: Vec<_> = map.free_cells().filter(|&c| c != map.start()).collect();
        // (propensity, level) per free cell.
        let scored: Vec<(f32, f32)> = match self {
            Self::NearObstacles => free
                .iter()
                .map(|&c| {
                    let walls = map.walls_around(c) as f32;
                    let u = rng.random::<f32>();
                    (walls + u, 0.15 + 0.2 * walls + 0.4 * u)
                })
                .collect(),
            Self::Clusters => {
                let blobs = blobs(&free, free.len() / 25, (0.5, 1.0), (1.0, 2.5), rng);
                free.iter()
                    .map(|&c| {
                        let b = bump(&blobs, c);
                        (b + 1e-3 * rng.random::<f32>(), b.max(0.1))
                    })
                    .collect()
            }
            Self::Uniform => free
                .iter()
                .map(|_| (rng.random::<f32>(), 0.1 + 0.9 * rng.random::<f32>()))
                .collect(),
            Self::Floor => {
                let spills = blobs(&free, free.len() / 60, (0.6, 1.0), (0.7, 1.5), rng);
                free.iter()
                    .map(|&c| {
                        let u = rng.random::<f32>();
                        let edge = match map.walls_around(c) {
                            0 => 0.25 * u * u * u,
                            1 => 0.3 + 0.5 * u,
                            _ => 0.6 + 0.4 * u,
                        };
                        let p = edge.max(bump(&spills, c));
                        (p, p.max(0.1))
                    })
                    .collect()
            }
        };
        let want = ((density * (free.len() + 1) as f32).round() as usize).min(free.len());
        let mut order: Vec<usize> = (0..free.len()).collect();
        // Highest propensity first; ties by cell order, so a draw is exact.
        order.sort_by(|&a, &b| scored[b].0.total_cmp(&scored[a].0).then(a.cmp(&b)));
        let mut levels = vec![0.0f32; map.len()];
        for &i in &order[..want] {
            levels[map.index(free[i])] = scored[i].1;
        }
        levels
    }
}

/// `count` (at least one) Gaussian blobs at random free cells, with peaks
/// and radii uniform in the given ranges.
fn blobs<R: Rng + ?Sized>(
    free: &[Cell],
    count: usize,
    (peak_lo, peak_hi): (f32, f32),
    (r_lo, r_hi): (f32, f32),
    rng: &mut R,
) -> Vec<(Cell, f32, f32)> {
    if free.is_empty() {
        return Vec::new();
    }
    (0..count.max(1))
        .map(|_| {
            let c = free[rng.random_range(0..free.len())];
            let peak = peak_lo + (peak_hi - peak_lo) * rng.random::<f32>();
            let radius = r_lo + (r_hi - r_lo) * rng.random::<f32>();
            (c, peak, radius)
        })
        .collect()
}

/// The highest of the blobs' Gaussian bumps at `c`.
fn bump(blobs: &[(Cell, f32, f32)], c: Cell) -> f32 {
    blobs
        .iter()
        .map(|&(centre, peak, radius)| {
            let dr = c.row as f32 - centre.row as f32;
            let dc = c.col as f32 - centre.col as f32;
            peak * (-(dr * dr + dc * dc) / (2.0 * radius * radius)).exp()
        })
        .fold(0.0, f32::max)
}

/// Rounds to tenths in `[0, 1]`, keeping any dirt at least 0.1.
fn quantise(level: f32) -> f32 {
    if level <= 0.0 {
        return 0.0;
    }
    ((level * 10.0).round().clamp(1.0, 10.0)) / 10.0
}
