//! A seeded generator of new maps of any size: outer walls, a layout (open,
//! rooms or corridors), random obstacles and a dirt model. The free space is
//! always connected and reachable from the start (north-west corner, facing
//! east) by the four compass moves. Same spec, same map.
//!
//! Spec: `gen:WxH[:DIRT][:LAYOUT][:seed=N][:obstacles=P][:dirt=D][:dirt-seed=M]`, e.g.
//! `gen:20x20:clusters:seed=7` or `gen:10x10:rooms:floor:dirt=0.1:seed=3`.
//! W is the number of columns, H of rows; DIRT is `near-obstacles`
//! (default), `clusters`, `uniform` or `floor`; LAYOUT is `open` (default),
//! `rooms` or `corridors`; P is the share of interior cells given to random
//! obstacles (default 0.1 for open and rooms, 0 for corridors); D in (0, 1]
//! the share of free cells that are dirty (default: the model's own, see
//! `dirt.rs`); M, when given, draws the dirt from its own seed on the
//! layout of seed N, so that what a map's one draw of dirt does to a figure
//! can be told from what its layout does.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::dirt::DirtModel;
use crate::error::MapError;
use crate::map::{Cell, GridMap};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// One room inside the outer walls.
    #[default]
    Open,
    /// Rooms split by walls with doors (recursive division).
    Rooms,
    /// A maze of one-cell corridors with a few loops.
    Corridors,
}

impl Layout {
    pub fn name(self) -> &'static str {
        match self {
            Self::Open => "open",
            Self::Rooms => "rooms",
            Self::Corridors => "corridors",
        }
    }
}

/// A parsed generator spec.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GenSpec {
    pub rows: usize,
    pub cols: usize,
    pub dirt: DirtModel,
    pub layout: Layout,
    pub seed: u64,
    pub obstacles: f32,
    /// Share of dirty free cells; `None`: the dirt model's own.
    #[serde(default)]
    pub density: Option<f32>,
    /// The dirt's own seed; `None`: drawn on from the layout's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dirt_seed: Option<u64>,
}

impl GenSpec {
    pub fn new(rows: usize, cols: usize, dirt: DirtModel, layout: Layout, seed: u64) -> Self {
        Self {
            rows,
            cols,
            dirt,
            layout,
            seed,
            obstacles: default_obstacles(layout),
            density: None,
            dirt_seed: None,
        }
    }

    /// The canonical spec string, which `parse` reads back.
    pub fn spec(&self) -> String {
        let mut s = format!(
            "gen:{}x{}:{}:{}:seed={}",
            self.cols,
            self.rows,
            self.dirt.name(),
            self.layout.name(),
            self.seed
        );
        if self.obstacles != default_obstacles(self.layout) {
            s.push_str(&format!(":obstacles={}", self.obstacles));
        }
        if let Some(d) = self.density {
            s.push_str(&format!(":dirt={d}"));
        }
        if let Some(m) = self.dirt_seed {
            s.push_str(&format!(":dirt-seed={m}"));
        }
        s
    }

    /// What the floor plan depends on: size, layout, seed and obstacles.
    /// The layout is drawn before the dirt, so the dirt model, its density
    /// and its own seed change only the dirt; two specs equal here name one
    /// floor plan (tested).
    pub fn floor_plan(&self) -> (usize, usize, Layout, u64, u32) {
        let obstacles = self.obstacles.to_bits();
        (self.rows, self.cols, self.layout, self.seed, obstacles)
    }

    /// Parses `gen:WxH[:...]`.
    pub fn parse(spec: &str) -> Result<Self, MapError> {
        let err = |m: String| MapError::spec(spec, m);
        let rest = spec
            .strip_prefix("gen:")
            .ok_or_else(|| err("a generator spec starts with `gen:`".into()))?;
        let mut parts = rest.split(':');
        let (w, h) = parse_size(spec, parts.next().unwrap_or_default())?;
        let (mut dirt, mut layout, mut seed, mut obstacles) = (None, None, 0u64, None);
        let (mut density, mut dirt_seed) = (None, None);
        for part in parts {
            if let Some(v) = part.strip_prefix("dirt-seed=") {
                let m = v.parse();
                dirt_seed =
                    Some(m.map_err(|_| err(format!("dirt-seed {v:?} is not a whole number")))?);
            } else if let Some(v) = part.strip_prefix("dirt=") {
                density = Some(parse_density(spec, v)?);
            } else if let Some(v) = part.strip_prefix("seed=") {
                seed = v
                    .parse()
                    .map_err(|_| err(format!("seed {v:?} is not a whole number")))?;
            } else if let Some(v) = part.strip_prefix("obstacles=") {
                obstacles = Some(parse_obstacles(spec, v)?);
            } else if let Some(d) = DirtModel::parse(part) {
                dirt = Some(d);
            } else {
                layout = Some(parse_layout(spec, part)?);
            }
        }
        let layout = layout.unwrap_or_default();
        Ok(Self {
            rows: h,
            cols: w,
            dirt: dirt.unwrap_or_default(),
            layout,
            seed,
            obstacles: obstacles.unwrap_or_else(|| default_obstacles(layout)),
            density,
            dirt_seed,
        })
    }

    /// Generates the map.
    pub fn generate(&self) -> Result<GridMap, MapError> {
        let (rows, cols) = (self.rows, self.cols);
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut wall = vec![false; rows * cols];
        // Cells random obstacles must not take: the start, its east
        // neighbour, and doors.
        let mut keep = vec![false; rows * cols];
        for r in 0..rows {
            for c in 0..cols {
                wall[r * cols + c] = r == 0 || c == 0 || r == rows - 1 || c == cols - 1;
            }
        }
        let start = Cell::new(1, 1);
        match self.layout {
            Layout::Open => {}
            Layout::Rooms => divide(
                &mut wall,
                &mut keep,
                cols,
                (1, 1, rows - 2, cols - 2),
                &mut rng,
            ),
            Layout::Corridors => maze(&mut wall, rows, cols, &mut rng),
        }
        keep[cols + 1] = true;
        if cols > 3 {
            keep[cols + 2] = true;
        }
        wall[cols + 1] = false;
        // Free cells the layout cut off (a door closed by a later wall)
        // become obstacles.
        let reach = flood(&wall, rows, cols, cols + 1);
        for (w, r) in wall.iter_mut().zip(&reach) {
            *w |= !r;
        }
        if self.obstacles > 0.0 {
            // Random obstacles, each kept only if the free space stays
            // connected, so no obstacle closes a door or a corridor.
            let mut interior: Vec<usize> =
                (0..rows * cols).filter(|&i| !wall[i] && !keep[i]).collect();
            interior.shuffle(&mut rng);
            let target = (self.obstacles * ((rows - 2) * (cols - 2)) as f32).round() as usize;
            let mut free = wall.iter().filter(|&&w| !w).count();
            let mut placed = 0;
            for i in interior {
                if placed == target {
                    break;
                }
                wall[i] = true;
                let reached = flood(&wall, rows, cols, cols + 1)
                    .iter()
                    .filter(|&&r| r)
                    .count();
                if reached == free - 1 {
                    free -= 1;
                    placed += 1;
                } else {
                    wall[i] = false;
                }
            }
        }
        let mut map = GridMap::new(self.spec(), rows, cols, wall, vec![0.0; rows * cols], start)?;
        if let Some(m) = self.dirt_seed {
            rng = ChaCha8Rng::seed_from_u64(m);
        }
        self.dirt.apply_at(&mut map, self.density, &mut rng);
        map.validate()?;
        Ok(map)
    }
}

/// Which cells a 4-connected walk over free cells reaches from `from`.
fn flood(wall: &[bool], rows: usize, cols: usize, from: usize) -> Vec<bool> {
    let mut seen = vec![false; wall.len()];
    let mut stack = vec![from];
    seen[from] = true;
    while let Some(i) = stack.pop() {
        let (r, c) = (i / cols, i % cols);
        let mut visit = |j: usize| {
            if !wall[j] && !seen[j] {
                seen[j] = true;
                stack.push(j);
            }
        };
        if r > 0 {
            visit(i - cols);
        }
        if r + 1 < rows {
            visit(i + cols);
        }
        if c > 0 {
            visit(i - 1);
        }
        if c + 1 < cols {
            visit(i + 1);
        }
    }
    seen
}

fn default_obstacles(layout: Layout) -> f32 {
    match layout {
        Layout::Corridors => 0.0,
        _ => 0.1,
    }
}

/// Recursive division of the interior box `(r0, c0, r1, c1)` (inclusive)
/// into rooms: a wall across the longer side with a one-cell door, while a
/// room is at least 5 cells on that side.
fn divide(
    wall: &mut [bool],
    keep: &mut [bool],
    cols: usize,
    (r0, c0, r1, c1): (usize, usize, usize, usize),
    rng: &mut ChaCha8Rng,
) {
    let (h, w) = (r1 + 1 - r0, c1 + 1 - c0);
    if h.max(w) < 7 {
        return;
    }
    if h >= w {
        // A horizontal wall on row r, leaving at least 3 rows either side.
        let r = rng.random_range(r0 + 3..=r1 - 3);
        let door = rng.random_range(c0..=c1);
        for c in c0..=c1 {
            if c != door {
                wall[r * cols + c] = true;
            }
        }
        // Walls that meet a door of an enclosing wall leave it open.
        for c in [c0.wrapping_sub(1), c1 + 1] {
            if c < cols && keep[r * cols + c] {
                wall[r * cols + c.clamp(c0, c1)] = false;
            }
        }
        keep[r * cols + door] = true;
        divide(wall, keep, cols, (r0, c0, r - 1, c1), rng);
        divide(wall, keep, cols, (r + 1, c0, r1, c1), rng);
    } else {
        let c = rng.random_range(c0 + 3..=c1 - 3);
        let door = rng.random_range(r0..=r1);
        for r in r0..=r1 {
            if r != door {
                wall[r * cols + c] = true;
            }
        }
        for r in [r0.wrapping_sub(1), r1 + 1] {
            if r < wall.len() / cols && keep[r * cols + c] {
                wall[r.clamp(r0, r1) * cols + c] = false;
            }
        }
        keep[door * cols + c] = true;
        divide(wall, keep, cols, (r0, c0, r1, c - 1), rng);
        divide(wall, keep, cols, (r0, c + 1, r1, c1), rng);
    }
}

/// A maze of one-cell corridors: nodes at odd (row, col), carved by a
/// randomised depth-first search, then about one wall in ten between
/// neighbouring corridors knocked out to make loops.
fn maze(wall: &mut [bool], rows: usize, cols: usize, rng: &mut ChaCha8Rng) {
    wall.fill(true);
    let node = |r: usize, c: usize| r * cols + c;
    let mut stack = vec![(1usize, 1usize)];
    wall[node(1, 1)] = false;
    while let Some(&(r, c)) = stack.last() {
        let mut next: Vec<(usize, usize, usize, usize)> = Vec::with_capacity(4);
        if r >= 3 && wall[node(r - 2, c)] {
            next.push((r - 2, c, r - 1, c));
        }
        if r + 2 < rows - 1 && wall[node(r + 2, c)] {
            next.push((r + 2, c, r + 1, c));
        }
        if c >= 3 && wall[node(r, c - 2)] {
            next.push((r, c - 2, r, c - 1));
        }
        if c + 2 < cols - 1 && wall[node(r, c + 2)] {
            next.push((r, c + 2, r, c + 1));
        }
        if next.is_empty() {
            stack.pop();
            continue;
        }
        let (nr, nc, wr, wc) = next[rng.random_range(0..next.len())];
        wall[node(wr, wc)] = false;
        wall[node(nr, nc)] = false;
        stack.push((nr, nc));
    }
    for r in 1..rows - 1 {
        for c in 1..cols - 1 {
            let i = node(r, c);
            if !wall[i] {
                continue;
            }
            let ns = !wall[node(r - 1, c)] && !wall[node(r + 1, c)];
            let ew = !wall[node(r, c - 1)] && !wall[node(r, c + 1)];
            if (ns || ew) && rng.random::<f32>() < 0.1 {
                wall[i] = false;
            }
        }
    }
}

/// `WxH`, each side 3 to `MAX_SIDE`.
fn parse_size(spec: &str, size: &str) -> Result<(usize, usize), MapError> {
    let (w, h) = size
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse::<usize>().ok()?, h.parse::<usize>().ok()?)))
        .ok_or_else(|| MapError::spec(spec, format!("size {size:?} is not WxH, e.g. 20x20")))?;
    let side = 3..=crate::map::MAX_SIDE;
    if !side.contains(&w) || !side.contains(&h) {
        let message = format!(
            "size {w}x{h}: each side must be 3 to {}",
            crate::map::MAX_SIDE
        );
        return Err(MapError::spec(spec, message));
    }
    Ok((w, h))
}

/// `dirt=D`: the share of free cells that are dirty, in (0, 1].
fn parse_density(spec: &str, v: &str) -> Result<f32, MapError> {
    let d = parse_number(spec, "dirt density", v)?;
    if !(d > 0.0 && d <= 1.0) {
        let message =
            format!("dirt density {v} must be in (0, 1]: the share of free cells that are dirty");
        return Err(MapError::spec(spec, message));
    }
    Ok(d)
}

/// `obstacles=P`: the share of random obstacles, in [0, 0.5].
fn parse_obstacles(spec: &str, v: &str) -> Result<f32, MapError> {
    let p = parse_number(spec, "obstacles", v)?;
    if !(0.0..=0.5).contains(&p) {
        return Err(MapError::spec(
            spec,
            format!("obstacles {p} must be in [0, 0.5]"),
        ));
    }
    Ok(p)
}

fn parse_number(spec: &str, what: &str, v: &str) -> Result<f32, MapError> {
    v.parse()
        .map_err(|_| MapError::spec(spec, format!("{what} {v:?} is not a number")))
}

/// `open`, `rooms` or `corridors`, the one part left when nothing else
/// matched.
fn parse_layout(spec: &str, part: &str) -> Result<Layout, MapError> {
    match part {
        "open" => Ok(Layout::Open),
        "rooms" => Ok(Layout::Rooms),
        "corridors" => Ok(Layout::Corridors),
        other => Err(MapError::spec(
            spec,
            format!(
                "unknown part {other:?}; expected a dirt model (near-obstacles, clusters, \
                 uniform, floor), a layout (open, rooms, corridors), seed=N, obstacles=P, dirt=D or dirt-seed=M"
            ),
        )),
    }
}
