//! Territories for a fleet of heuristic robots: the free cells split into
//! `n` connected regions of about equal work, by path distance.
//!
//! Regions are grown from `n` seeds by shortest paths around obstacles
//! (a geodesic Voronoi split), with a per-region head start that is tuned
//! until each region's sweep time is about the same: the time a coverage
//! sweep from the fleet's start takes to sample every cell of the region
//! (walk there, each time to the nearest cell left, as `coverage` sweeps),
//! simulated. A region can end up empty (in a long corridor, a robot's walk
//! to the far end would outlast the others' work): its robot then helps
//! wherever cells are left. Bands of rows, the split before, cut a maze's
//! corridors into pieces far apart by path, so a robot walked the whole
//! maze between the pieces of its own band. Until session 15 the work was
//! estimated (cells x 2.25 moves plus the walk to the region's nearest
//! cell), which misses a sweep's back-tracking out of dead ends and rooms
//! (measured in experiments/results/HISTORY.md, "Territories balanced by
//! sweep time").

use std::collections::VecDeque;

use auditrl_env::targets::sweep_key;
use auditrl_env::{Cell, GridMap};

/// The four compass moves the heuristics drive with.
const MOVES: [(i32, i32); 4] = [(-1, 0), (0, 1), (1, 0), (0, -1)];

/// Rounds of head-start tuning; regions settle within a few dozen.
const BALANCE_ROUNDS: usize = 60;

/// A sample's time in moves: 5 s over a move's 4 s (a 1 m cell at
/// 0.25 m/s).
const SAMPLE_MOVES: f64 = 5.0 / 4.0;

/// Moves from `from` to every cell (`u32::MAX` where it cannot go).
pub(crate) fn distances(map: &GridMap, from: Cell) -> Vec<u32> {
    let mut dist = vec![u32::MAX; map.len()];
    if map.is_obstacle(from) {
        return dist;
    }
    dist[map.index(from)] = 0;
    let mut queue = VecDeque::from([from]);
    while let Some(c) = queue.pop_front() {
        let d = dist[map.index(c)];
        for (dr, dc) in MOVES {
            let Some(n) = map.offset(c, dr, dc) else {
                continue;
            };
            let i = map.index(n);
            if !map.is_obstacle(n) && dist[i] == u32::MAX {
                dist[i] = d + 1;
                queue.push_back(n);
            }
        }
    }
    dist
}

/// The owner (0..n) of every free cell reachable from the map's start;
/// `usize::MAX` elsewhere (a lone robot owns every free cell).
/// Deterministic: every robot computes the same.
pub fn territories(map: &GridMap, n: usize) -> Vec<usize> {
    let mut owner = vec![usize::MAX; map.len()];
    let lone = |mut owner: Vec<usize>| {
        // A lone robot owns every free cell, wherever it starts.
        for c in map.free_cells() {
            owner[map.index(c)] = 0;
        }
        owner
    };
    if n <= 1 {
        // No search: `Baseline::act` asks for this at every step.
        return lone(owner);
    }
    let from_start = distances(map, map.start());
    let cells: Vec<usize> = (0..map.len())
        .filter(|&i| from_start[i] != u32::MAX)
        .collect();
    if cells.len() < n {
        return lone(owner);
    }
    let dist = spread_seeds(map, &cells, &from_start, n);
    let mut sweep = Sweep::new(map);
    let mut head = vec![0.0f64; n];
    // The head starts of the round whose slowest region was fastest: a
    // simulated sweep's time is not monotone in the head starts, so the
    // last round need not be the best.
    let mut best = (f64::INFINITY, head.clone());
    for round in 0..BALANCE_ROUNDS {
        assign(&cells, &dist, &head, &mut owner);
        let cost: Vec<f64> = (0..n).map(|k| sweep.time(&cells, &owner, k)).collect();
        let worst = cost.iter().copied().fold(0.0, f64::max);
        if worst < best.0 {
            best = (worst, head.clone());
        }
        let mean = cost.iter().sum::<f64>() / n as f64;
        // A costly region starts later (its cells look farther), a cheap
        // one earlier: 20 moves per 100 % over the mean at first, shrinking
        // so that the split settles.
        let step = 20.0 / (1.0 + round as f64 / 10.0);
        for k in 0..n {
            head[k] += step * (cost[k] - mean) / mean.max(1.0);
        }
    }
    assign(&cells, &dist, &best.1, &mut owner);
    order_by_walk(&cells, &mut owner, &from_start, n);
    owner
}

/// Seeds far apart by path: the cell farthest from the start, then each
/// next one farthest from every seed so far (ties: lowest index). Returns
/// each seed's moves to every cell, the regions' growth order.
fn spread_seeds(map: &GridMap, cells: &[usize], from_start: &[u32], n: usize) -> Vec<Vec<u32>> {
    let mut nearest: Vec<u32> = from_start.to_vec();
    let mut dist = Vec::with_capacity(n);
    for _ in 0..n {
        let &s = cells
            .iter()
            .max_by_key(|&&i| (nearest[i], std::cmp::Reverse(i)))
            .expect("cells is not empty");
        let d = distances(map, map.cell_at(s));
        for &i in cells {
            nearest[i] = nearest[i].min(d[i]);
        }
        dist.push(d);
    }
    dist
}

fn assign(cells: &[usize], dist: &[Vec<u32>], head: &[f64], owner: &mut [usize]) {
    for &i in cells {
        owner[i] = (0..dist.len())
            .min_by(|&a, &b| {
                let da = dist[a][i] as f64 + head[a];
                let db = dist[b][i] as f64 + head[b];
                da.total_cmp(&db)
            })
            .expect("n > 0");
    }
}

/// Each region's walk from the start: the moves to its nearest cell
/// (`u32::MAX` for an empty region).
fn region_walks(cells: &[usize], owner: &[usize], from_start: &[u32], n: usize) -> Vec<u32> {
    let mut walk = vec![u32::MAX; n];
    for &i in cells {
        walk[owner[i]] = walk[owner[i]].min(from_start[i]);
    }
    walk
}

/// A coverage sweep simulated on one map, with its search's buffers.
struct Sweep<'a> {
    map: &'a GridMap,
    /// Cells of the region not yet swept.
    left: Vec<bool>,
    /// The search generation that reached each cell (0: none yet).
    seen: Vec<u32>,
    generation: u32,
    queue: VecDeque<(Cell, u32)>,
}

impl<'a> Sweep<'a> {
    fn new(map: &'a GridMap) -> Self {
        Self {
            map,
            left: vec![false; map.len()],
            seen: vec![0; map.len()],
            generation: 0,
            queue: VecDeque::new(),
        }
    }

    /// Region `k`'s sweep time in moves: from the map's start, each time to
    /// the nearest cell left (ties: the first in sweep order), a sample
    /// there.
    fn time(&mut self, cells: &[usize], owner: &[usize], k: usize) -> f64 {
        let mut count = 0usize;
        for &i in cells {
            self.left[i] = owner[i] == k;
            count += self.left[i] as usize;
        }
        let (mut pos, mut time) = (self.map.start(), 0.0);
        while count > 0 {
            let Some((next, moves)) = self.nearest_left(pos) else {
                break;
            };
            time += moves as f64 + SAMPLE_MOVES;
            self.left[self.map.index(next)] = false;
            count -= 1;
            pos = next;
        }
        time
    }

    /// The nearest cell left from `from` and its moves (breadth-first,
    /// stopping at the first layer that holds one).
    fn nearest_left(&mut self, from: Cell) -> Option<(Cell, u32)> {
        let map = self.map;
        if self.generation == u32::MAX {
            self.seen.fill(0);
            self.generation = 0;
        }
        self.generation += 1;
        self.queue.clear();
        self.queue.push_back((from, 0));
        self.seen[map.index(from)] = self.generation;
        let mut found: Option<(Cell, u32)> = None;
        while let Some((c, d)) = self.queue.pop_front() {
            if found.is_some_and(|(_, fd)| d > fd) {
                break;
            }
            if self.left[map.index(c)] {
                found = match found {
                    Some((f, fd)) if sweep_key(f) <= sweep_key(c) => Some((f, fd)),
                    _ => Some((c, d)),
                };
                continue;
            }
            for (dr, dc) in MOVES {
                let Some(n) = map.offset(c, dr, dc) else {
                    continue;
                };
                let j = map.index(n);
                if !map.is_obstacle(n) && self.seen[j] != self.generation {
                    self.seen[j] = self.generation;
                    self.queue.push_back((n, d + 1));
                }
            }
        }
        found
    }
}

/// Renumbers the regions by their walk from the start (region 0 nearest),
/// so robot r's region does not depend on the order seeds were found in.
fn order_by_walk(cells: &[usize], owner: &mut [usize], from_start: &[u32], n: usize) {
    let mut walk: Vec<(u32, usize)> = region_walks(cells, owner, from_start, n)
        .into_iter()
        .zip(0..n)
        .collect();
    walk.sort_unstable();
    let mut rank = vec![0; n];
    for (r, &(_, k)) in walk.iter().enumerate() {
        rank[k] = r;
    }
    for &i in cells {
        owner[i] = rank[owner[i]];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three corridors joined at alternate ends, like a maze's.
    const COMB: &str = "###########\n#S........#\n#########.#\n#.........#\n#.#########\n#.........#\n###########\n";

    fn connected(map: &GridMap, owner: &[usize], k: usize) -> bool {
        let cells: Vec<usize> = (0..map.len()).filter(|&i| owner[i] == k).collect();
        if cells.is_empty() {
            return true;
        }
        let mut seen = vec![false; map.len()];
        let mut queue = VecDeque::from([cells[0]]);
        seen[cells[0]] = true;
        let mut reached = 1;
        while let Some(i) = queue.pop_front() {
            for (dr, dc) in MOVES {
                if let Some(n) = map.offset(map.cell_at(i), dr, dc) {
                    let j = map.index(n);
                    if owner[j] == k && !seen[j] {
                        seen[j] = true;
                        reached += 1;
                        queue.push_back(j);
                    }
                }
            }
        }
        reached == cells.len()
    }

    #[test]
    fn every_free_cell_has_one_owner_and_regions_are_connected_in_a_maze() {
        let map = GridMap::parse("comb", COMB).unwrap();
        for n in 1..=4 {
            let owner = territories(&map, n);
            for c in map.cells() {
                let o = owner[map.index(c)];
                assert_eq!(o == usize::MAX, map.is_obstacle(c), "{c} with {n}");
                assert!(o == usize::MAX || o < n);
            }
            // A region can be empty: in a long corridor the 4th robot's
            // walk to the far end would outlast the others' work.
            for k in 0..n {
                assert!(connected(&map, &owner, k), "region {k} of {n} is cut");
            }
            assert!(
                owner.contains(&(n - 1)) || n > 2,
                "two robots share a corridor"
            );
            assert_eq!(owner, territories(&map, n), "deterministic");
        }
    }

    #[test]
    fn regions_of_an_open_room_share_the_work_and_the_nearest_is_robot_0s() {
        let mut text = String::from("############\n#S.........#\n");
        for _ in 0..9 {
            text.push_str("#..........#\n");
        }
        text.push_str("############\n");
        let map = GridMap::parse("room", &text).unwrap();
        let owner = territories(&map, 4);
        let size = |k| owner.iter().filter(|&&o| o == k).count();
        let sizes: Vec<usize> = (0..4).map(size).collect();
        assert_eq!(sizes.iter().sum::<usize>(), 100);
        // A farther region is smaller by its walk from the start, never by
        // more than a walk across the room.
        assert!(sizes.iter().all(|&s| (15..=35).contains(&s)), "{sizes:?}");
        assert_eq!(owner[map.index(map.start())], 0, "{sizes:?}");
        // The slowest region's simulated sweep is near the mean (a sweep's
        // time is a step function of the split: 4 regions of 25 cells do not
        // tile a 10 x 10 room into equal sweeps).
        let cells: Vec<usize> = map.free_cells().map(|c| map.index(c)).collect();
        let mut sweep = Sweep::new(&map);
        let times: Vec<f64> = (0..4).map(|k| sweep.time(&cells, &owner, k)).collect();
        let mean = times.iter().sum::<f64>() / 4.0;
        assert!(times.iter().all(|&t| t < 1.15 * mean), "{times:?}");
    }

    #[test]
    fn a_sweep_pays_for_walking_back_out_of_a_dead_end() {
        // From S the sweep goes south first (column 1 before column 2), then
        // back through S to the east: moves 0 + 1 + 2 + 1, four samples.
        let map = GridMap::parse("dead end", "#####\n#S..#\n#.###\n#####\n").unwrap();
        let cells: Vec<usize> = map.free_cells().map(|c| map.index(c)).collect();
        let owner = vec![0; map.len()];
        let time = Sweep::new(&map).time(&cells, &owner, 0);
        assert!((time - (4.0 + 4.0 * SAMPLE_MOVES)).abs() < 1e-9, "{time}");
        // Another region's cells are not swept.
        let mut split = owner.clone();
        split[map.index(Cell::new(1, 3))] = 1;
        assert!((Sweep::new(&map).time(&cells, &split, 1) - (2.0 + SAMPLE_MOVES)).abs() < 1e-9);
    }
}
