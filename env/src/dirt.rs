//! Dirt models: where dirt gathers on a map. Levels are rounded to tenths
//! (the map format's resolution), so every generated map round-trips through
//! a map file exactly. The start cell is always clean, as in the format.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::map::GridMap;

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
}

impl DirtModel {
    pub fn name(self) -> &'static str {
        match self {
            Self::NearObstacles => "near-obstacles",
            Self::Clusters => "clusters",
            Self::Uniform => "uniform",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "near-obstacles" => Some(Self::NearObstacles),
            "clusters" => Some(Self::Clusters),
            "uniform" => Some(Self::Uniform),
            _ => None,
        }
    }

    /// Replaces the map's dirt with a draw from this model.
    pub fn apply<R: Rng + ?Sized>(self, map: &mut GridMap, rng: &mut R) {
        let free: Vec<_> = map.free_cells().collect();
        let mut levels = vec![0.0f32; map.len()];
        match self {
            Self::NearObstacles => {
                for &c in &free {
                    let orth = crate::action::COMPASS_MOVES
                        .iter()
                        .filter(|&&(dr, dc)| match map.offset(c, dr, dc) {
                            Some(nb) => map.is_obstacle(nb),
                            None => true,
                        })
                        .count();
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
        }
        let start = map.start();
        for &c in &free {
            let level = if c == start {
                0.0
            } else {
                quantise(levels[map.index(c)])
            };
            map.set_dirt(c, level);
        }
    }
}

/// Rounds to tenths in `[0, 1]`, keeping any dirt at least 0.1.
fn quantise(level: f32) -> f32 {
    if level <= 0.0 {
        return 0.0;
    }
    ((level * 10.0).round().clamp(1.0, 10.0)) / 10.0
}
