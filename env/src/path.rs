//! A* on the grid: the global planner that takes a robot from its cell to a
//! waypoint (the paper's robot plans with A* on its occupancy grid; an
//! emulated robot drives the path at its top speed).
//!
//! Moves are 8-connected (a diagonal may not cut an obstacle's corner: both
//! cells beside it must be free) or 4-connected; a step costs its length.
//! The heuristic (octile, or Manhattan for 4-connected) is exact on an empty
//! grid, so the path found is a shortest one. Ties are broken by insertion
//! order, so the same query gives the same path.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use crate::map::{Cell, GridMap};

#[derive(Debug, Clone, Copy, PartialEq)]
struct Open {
    f: f64,
    order: u64,
    index: usize,
}

impl Eq for Open {}

impl Ord for Open {
    fn cmp(&self, other: &Self) -> Ordering {
        // BinaryHeap is a max-heap: reverse for the smallest f, then the
        // earliest inserted.
        other
            .f
            .total_cmp(&self.f)
            .then_with(|| other.order.cmp(&self.order))
    }
}

impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

const STRAIGHT: [(i32, i32); 4] = [(-1, 0), (0, 1), (1, 0), (0, -1)];
const DIAGONAL: [(i32, i32); 4] = [(-1, 1), (1, 1), (1, -1), (-1, -1)];

fn heuristic(a: Cell, b: Cell, diagonal: bool) -> f64 {
    let dr = (a.row as f64 - b.row as f64).abs();
    let dc = (a.col as f64 - b.col as f64).abs();
    if diagonal {
        let (lo, hi) = if dr < dc { (dr, dc) } else { (dc, dr) };
        hi + (std::f64::consts::SQRT_2 - 1.0) * lo
    } else {
        dr + dc
    }
}

/// A shortest path of free cells from `from` to `to` (both included), or
/// None when `to` cannot be reached (or either is not a free cell).
pub fn astar(map: &GridMap, from: Cell, to: Cell, diagonal: bool) -> Option<Vec<Cell>> {
    let free = |c: Cell| map.contains(c) && !map.is_obstacle(c);
    if !free(from) || !free(to) {
        return None;
    }
    let n = map.len();
    let mut g = vec![f64::INFINITY; n];
    let mut parent = vec![usize::MAX; n];
    let mut closed = vec![false; n];
    let mut open = BinaryHeap::new();
    let start = map.index(from);
    g[start] = 0.0;
    let mut order = 0u64;
    open.push(Open {
        f: heuristic(from, to, diagonal),
        order,
        index: start,
    });
    let goal = map.index(to);
    while let Some(Open { index, .. }) = open.pop() {
        if closed[index] {
            continue;
        }
        if index == goal {
            return Some(trace_back(map, &parent, start, goal));
        }
        closed[index] = true;
        let c = map.cell_at(index);
        let diagonals: &[(i32, i32)] = if diagonal { &DIAGONAL } else { &[] };
        for &(dr, dc) in STRAIGHT.iter().chain(diagonals) {
            let Some((next, step)) = step_to(map, c, (dr, dc)) else {
                continue;
            };
            let j = map.index(next);
            let cost = g[index] + step;
            if cost < g[j] {
                g[j] = cost;
                parent[j] = index;
                order += 1;
                open.push(Open {
                    f: cost + heuristic(next, to, diagonal),
                    order,
                    index: j,
                });
            }
        }
    }
    None
}

/// The free cell one move `(dr, dc)` from `c` and the move's length,
/// or None: off the map, an obstacle, or a diagonal that cuts a corner.
#[inline]
fn step_to(map: &GridMap, c: Cell, (dr, dc): (i32, i32)) -> Option<(Cell, f64)> {
    let free = |c: Cell| !map.is_obstacle(c);
    let next = map.offset(c, dr, dc).filter(|&n| free(n))?;
    if dr == 0 || dc == 0 {
        return Some((next, 1.0));
    }
    let side_a = map.offset(c, dr, 0).is_some_and(free);
    let side_b = map.offset(c, 0, dc).is_some_and(free);
    (side_a && side_b).then_some((next, std::f64::consts::SQRT_2))
}

/// The path from `start` to `goal` (cell indices) by the search's parents.
fn trace_back(map: &GridMap, parent: &[usize], start: usize, goal: usize) -> Vec<Cell> {
    let mut path = vec![map.cell_at(goal)];
    let mut i = goal;
    while i != start {
        i = parent[i];
        path.push(map.cell_at(i));
    }
    path.reverse();
    path
}

/// A path's length in metres.
pub fn path_length_m(map: &GridMap, path: &[Cell]) -> f64 {
    path.windows(2)
        .map(|w| {
            let dr = w[0].row as f64 - w[1].row as f64;
            let dc = w[0].col as f64 - w[1].col as f64;
            (dr * dr + dc * dc).sqrt()
        })
        .sum::<f64>()
        * map.cell_size as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::catalog::load_map;

    fn map(text: &str) -> GridMap {
        GridMap::parse("test", text).unwrap()
    }

    #[test]
    fn straight_diagonal_and_around_a_wall() {
        let m = map("#######\n#S....#\n#.....#\n#.....#\n#######\n");
        let p = astar(&m, Cell::new(1, 1), Cell::new(1, 5), true).unwrap();
        assert_eq!(p.len(), 5);
        assert!((path_length_m(&m, &p) - 4.0).abs() < 1e-12);
        let p = astar(&m, Cell::new(1, 1), Cell::new(3, 3), true).unwrap();
        assert!((path_length_m(&m, &p) - 2.0 * std::f64::consts::SQRT_2).abs() < 1e-12);
        let p = astar(&m, Cell::new(1, 1), Cell::new(3, 3), false).unwrap();
        assert!((path_length_m(&m, &p) - 4.0).abs() < 1e-12);

        // A wall with a gap at the bottom.
        let m = map("#######\n#S.#..#\n#..#..#\n#.....#\n#######\n");
        let p = astar(&m, Cell::new(1, 1), Cell::new(1, 5), true).unwrap();
        assert!(p.iter().all(|&c| !m.is_obstacle(c)));
        assert!(p.windows(2).all(|w| {
            (w[0].row as i32 - w[1].row as i32).abs() <= 1
                && (w[0].col as i32 - w[1].col as i32).abs() <= 1
        }));
        // No corner is cut: the path passes below the wall's end.
        assert!(p.contains(&Cell::new(3, 3)));
    }

    #[test]
    fn blocked_or_off_map_ends_give_none() {
        // (Every free cell of a valid map is reachable, so a goal fails only
        // on an obstacle or off the map.)
        let m = map("#####\n#S#.#\n#...#\n#####\n");
        assert_eq!(astar(&m, Cell::new(1, 1), Cell::new(1, 2), true), None);
        assert_eq!(astar(&m, Cell::new(1, 1), Cell::new(9, 9), true), None);
        assert_eq!(astar(&m, Cell::new(0, 0), Cell::new(1, 1), true), None);
        assert_eq!(
            astar(&m, Cell::new(1, 1), Cell::new(1, 1), true),
            Some(vec![Cell::new(1, 1)])
        );
    }

    #[test]
    fn four_connected_paths_are_as_short_as_breadth_first_search() {
        for spec in ["paper-1", "paper-3", "gen:15x15:clusters:seed=4"] {
            let m = load_map(spec).unwrap();
            let from = m.start();
            // BFS distances over 4-connected free cells.
            let mut dist = vec![usize::MAX; m.len()];
            let mut queue = std::collections::VecDeque::from([from]);
            dist[m.index(from)] = 0;
            while let Some(c) = queue.pop_front() {
                for (dr, dc) in STRAIGHT {
                    if let Some(n) = m.offset(c, dr, dc) {
                        if !m.is_obstacle(n) && dist[m.index(n)] == usize::MAX {
                            dist[m.index(n)] = dist[m.index(c)] + 1;
                            queue.push_back(n);
                        }
                    }
                }
            }
            for to in m.free_cells() {
                let p = astar(&m, from, to, false);
                match dist[m.index(to)] {
                    usize::MAX => assert!(p.is_none()),
                    d => assert_eq!(p.unwrap().len() - 1, d, "{spec} to {to}"),
                }
            }
        }
    }
}
