//! The grid map: free and obstacle cells, a dirt level per free cell, and the
//! robot's start. Also the plain-text map format (README, "Map files").
//!
//! Coordinates: a cell is `(row, col)`, row 0 at the top (north), column 0 at
//! the left (west). The metric map frame has x east and y north, its origin at
//! the south-west corner of the grid, so a cell's centre is at
//! `x = (col + 0.5) * cell_size`, `y = (rows - 1 - row + 0.5) * cell_size`.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::MapError;

/// One grid cell, `(row, col)`; row 0 is north, column 0 is west.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Cell {
    pub row: u16,
    pub col: u16,
}

impl Cell {
    pub const fn new(row: u16, col: u16) -> Self {
        Self { row, col }
    }
}

impl std::fmt::Display for Cell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "(row {}, col {})", self.row, self.col)
    }
}

/// A grid of free and obstacle cells with a dirt level in `[0, 1]` on every
/// free cell (obstacles hold 0) and the robot's start cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GridMap {
    /// A short name for reports: the built-in name, generator spec or file stem.
    pub name: String,
    rows: u16,
    cols: u16,
    /// Side of one square cell in metres (the paper's cells are 1 m x 1 m).
    pub cell_size: f32,
    /// Row-major, `true` = obstacle.
    obstacle: Vec<bool>,
    /// Row-major dirt level in `[0, 1]`; 0 on obstacles.
    dirt: Vec<f32>,
    start: Cell,
}

/// The largest side a map may have (the cell type is `u16`).
pub const MAX_SIDE: usize = 4096;

impl GridMap {
    /// Builds and validates a map. `obstacle` and `dirt` are row-major.
    pub fn new(
        name: impl Into<String>,
        rows: usize,
        cols: usize,
        obstacle: Vec<bool>,
        dirt: Vec<f32>,
        start: Cell,
    ) -> Result<Self, MapError> {
        let name = name.into();
        if rows == 0 || cols == 0 || rows > MAX_SIDE || cols > MAX_SIDE {
            return Err(MapError::invalid(
                &name,
                format!("a map must be 1 to {MAX_SIDE} cells a side, got {rows} x {cols}"),
            ));
        }
        if obstacle.len() != rows * cols || dirt.len() != rows * cols {
            return Err(MapError::invalid(
                &name,
                format!(
                    "{} obstacle and {} dirt values for a {rows} x {cols} grid",
                    obstacle.len(),
                    dirt.len()
                ),
            ));
        }
        let map = Self {
            name,
            rows: rows as u16,
            cols: cols as u16,
            cell_size: 1.0,
            obstacle,
            dirt,
            start,
        };
        map.validate()?;
        Ok(map)
    }

    /// Checks the invariants every map must hold: a free start inside the
    /// grid, dirt levels in `[0, 1]` (0 on obstacles), and every free cell
    /// reachable from the start by moves to the four neighbours.
    pub fn validate(&self) -> Result<(), MapError> {
        let err = |m: String| Err(MapError::invalid(&self.name, m));
        if !(self.cell_size.is_finite() && self.cell_size > 0.0) {
            return err(format!(
                "cell size must be positive, got {}",
                self.cell_size
            ));
        }
        if self.free_cells().next().is_none() {
            return err("the map has no free cell".into());
        }
        if !self.contains(self.start) {
            return err(format!("the start {} is outside the map", self.start));
        }
        if self.is_obstacle(self.start) {
            return err(format!("the start {} is on an obstacle", self.start));
        }
        for cell in self.cells() {
            let d = self.dirt(cell);
            if !(0.0..=1.0).contains(&d) {
                return err(format!("dirt level {d} at {cell} is outside [0, 1]"));
            }
            if self.is_obstacle(cell) && d != 0.0 {
                return err(format!("obstacle {cell} carries dirt {d}"));
            }
        }
        let reach = self.reachable_from(self.start, &crate::action::COMPASS_MOVES);
        if let Some(cell) = self.free_cells().find(|&c| !reach[self.index(c)]) {
            return err(format!(
                "free cell {cell} cannot be reached from the start {}",
                self.start
            ));
        }
        Ok(())
    }

    pub fn rows(&self) -> usize {
        self.rows as usize
    }
    pub fn cols(&self) -> usize {
        self.cols as usize
    }
    pub fn len(&self) -> usize {
        self.obstacle.len()
    }
    pub fn is_empty(&self) -> bool {
        self.obstacle.is_empty()
    }
    pub fn start(&self) -> Cell {
        self.start
    }
    /// The region of `cell` when the map is cut into `regions` x
    /// `regions` (row-major): region (i, j) holds the cells with
    /// `row * R / rows = i` and `col * R / cols = j`. The region summary
    /// and the `fresh` target rule cut the map alike.
    pub fn region(&self, cell: Cell, regions: usize) -> usize {
        (cell.row as usize * regions / self.rows()) * regions
            + cell.col as usize * regions / self.cols()
    }

    /// Row-major index of a cell inside the map.
    #[inline]
    pub fn index(&self, cell: Cell) -> usize {
        cell.row as usize * self.cols as usize + cell.col as usize
    }
    #[inline]
    pub fn cell_at(&self, index: usize) -> Cell {
        Cell::new((index / self.cols()) as u16, (index % self.cols()) as u16)
    }
    #[inline]
    pub fn contains(&self, cell: Cell) -> bool {
        cell.row < self.rows && cell.col < self.cols
    }
    /// The neighbour `(drow, dcol)` away, or `None` off the map.
    #[inline]
    pub fn offset(&self, cell: Cell, drow: i32, dcol: i32) -> Option<Cell> {
        let r = cell.row as i32 + drow;
        let c = cell.col as i32 + dcol;
        (r >= 0 && c >= 0 && r < self.rows as i32 && c < self.cols as i32)
            .then(|| Cell::new(r as u16, c as u16))
    }
    #[inline]
    pub fn is_obstacle(&self, cell: Cell) -> bool {
        self.obstacle[self.index(cell)]
    }
    #[inline]
    pub fn dirt(&self, cell: Cell) -> f32 {
        self.dirt[self.index(cell)]
    }
    pub fn obstacles(&self) -> &[bool] {
        &self.obstacle
    }
    pub fn dirt_levels(&self) -> &[f32] {
        &self.dirt
    }
    pub fn cells(&self) -> impl Iterator<Item = Cell> + '_ {
        (0..self.len()).map(|i| self.cell_at(i))
    }
    pub fn free_cells(&self) -> impl Iterator<Item = Cell> + '_ {
        self.cells().filter(|&c| !self.is_obstacle(c))
    }
    /// Free cells whose dirt level is above `threshold` (the sensor's dirty
    /// threshold): the ground truth that recall is measured against.
    pub fn dirty_cells(&self, threshold: f32) -> impl Iterator<Item = Cell> + '_ {
        self.free_cells().filter(move |&c| self.dirt(c) > threshold)
    }

    /// Centre of a cell in the metric map frame (x east, y north), metres.
    pub fn cell_centre(&self, cell: Cell) -> (f32, f32) {
        let x = (cell.col as f32 + 0.5) * self.cell_size;
        let y = ((self.rows - 1 - cell.row) as f32 + 0.5) * self.cell_size;
        (x, y)
    }

    /// Which free cells can be reached from `from` using only `moves`
    /// (`(drow, dcol)` steps between free cells), row-major.
    pub fn reachable_from(&self, from: Cell, moves: &[(i32, i32)]) -> Vec<bool> {
        let mut seen = vec![false; self.len()];
        if !self.contains(from) || self.is_obstacle(from) {
            return seen;
        }
        let mut queue = VecDeque::from([from]);
        seen[self.index(from)] = true;
        while let Some(cell) = queue.pop_front() {
            for &(dr, dc) in moves {
                if let Some(next) = self.offset(cell, dr, dc) {
                    let i = self.index(next);
                    if !seen[i] && !self.obstacle[i] {
                        seen[i] = true;
                        queue.push_back(next);
                    }
                }
            }
        }
        seen
    }

    /// Parses the plain-text map format. `source` names the file (or
    /// built-in) in error messages.
    pub fn parse(source: &str, text: &str) -> Result<Self, MapError> {
        let rows = content_rows(text);
        let Some(&(first_line, first_row)) = rows.first() else {
            return Err(MapError::parse(source, 1, 1, "the map has no rows"));
        };
        let width = first_row.chars().count();
        let height = rows.len();
        if width > MAX_SIDE || height > MAX_SIDE {
            return Err(MapError::invalid(
                source,
                format!("a map must be at most {MAX_SIDE} cells a side, got {height} x {width}"),
            ));
        }
        let mut obstacle = Vec::with_capacity(width * height);
        let mut dirt = Vec::with_capacity(width * height);
        let mut start = None;
        for (r, &(line_no, line)) in rows.iter().enumerate() {
            let n = line.chars().count();
            if n != width {
                let message =
                    format!("row has {n} cells but the first row (line {first_line}) has {width}");
                return Err(MapError::parse(source, line_no, n.min(width) + 1, message));
            }
            for (c, ch) in line.chars().enumerate() {
                let at = |message: String| MapError::parse(source, line_no, c + 1, message);
                if ch == 'S' {
                    if let Some(prev) = start {
                        return Err(at(format!("a second start 'S'; the first is at {prev}")));
                    }
                    start = Some(Cell::new(r as u16, c as u16));
                }
                let (obs, level) = symbol(ch).ok_or_else(|| {
                    at(format!(
                        "unknown character {ch:?}; expected one of # . 1-9 * S"
                    ))
                })?;
                obstacle.push(obs);
                dirt.push(level);
            }
        }
        let start = start
            .ok_or_else(|| MapError::parse(source, first_line, 1, "the map has no start 'S'"))?;
        Self::new(map_name(source), height, width, obstacle, dirt, start)
    }

    /// Reads a map file.
    pub fn load(path: &Path) -> Result<Self, MapError> {
        let text = std::fs::read_to_string(path).map_err(|e| MapError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::parse(&path.display().to_string(), &text)
    }

    /// Writes the map in the plain-text format. Dirt levels are rounded to
    /// the format's tenths; the start cell is written as `S` (the format's
    /// start is clean, so a start with dirt is written as clean).
    pub fn to_text(&self) -> String {
        let mut out = String::with_capacity(self.len() + self.rows() + 64);
        let _ = writeln!(out, "; {}", self.name);
        for r in 0..self.rows() {
            for c in 0..self.cols() {
                let cell = Cell::new(r as u16, c as u16);
                out.push(self.cell_char(cell));
            }
            out.push('\n');
        }
        out
    }

    /// The map-format character of one cell.
    pub fn cell_char(&self, cell: Cell) -> char {
        if cell == self.start {
            return 'S';
        }
        if self.is_obstacle(cell) {
            return '#';
        }
        match (self.dirt(cell) * 10.0).round() as u32 {
            0 => '.',
            d @ 1..=9 => (b'0' + d as u8) as char,
            _ => '*',
        }
    }

    /// Sets a cell's dirt level (used by dirt models). The caller keeps it in
    /// `[0, 1]` and off obstacles; `validate` checks.
    pub(crate) fn set_dirt(&mut self, cell: Cell, level: f32) {
        let i = self.index(cell);
        self.dirt[i] = level;
    }

    /// Number of obstacle neighbours of a cell among its 8 neighbours, with
    /// off-map counted as obstacle (the "near walls and obstacles" measure).
    /// How many of a cell's 4 neighbours are obstacles or off the map (2 or
    /// more: a corner or a dead end; 0: open floor).
    pub fn walls_around(&self, cell: Cell) -> usize {
        crate::action::COMPASS_MOVES
            .iter()
            .filter(|&&(dr, dc)| {
                self.offset(cell, dr, dc)
                    .is_none_or(|n| self.is_obstacle(n))
            })
            .count()
    }

    pub fn obstacle_neighbours(&self, cell: Cell) -> usize {
        let mut n = 0;
        for dr in -1..=1 {
            for dc in -1..=1 {
                if (dr, dc) == (0, 0) {
                    continue;
                }
                match self.offset(cell, dr, dc) {
                    Some(nb) if !self.is_obstacle(nb) => {}
                    _ => n += 1,
                }
            }
        }
        n
    }
}

/// The map's rows with their 1-based line numbers: comment lines (`;`)
/// and blank lines left out, trailing spaces trimmed.
fn content_rows(text: &str) -> Vec<(usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, line)| (i + 1, line.trim_end()))
        .filter(|(_, line)| !line.trim_start().starts_with(';') && !line.trim().is_empty())
        .collect()
}

/// A map character's (obstacle, dirt level); the start `S` is clean floor.
fn symbol(ch: char) -> Option<(bool, f32)> {
    match ch {
        '#' => Some((true, 0.0)),
        '.' | 'S' => Some((false, 0.0)),
        '1'..='9' => Some((false, (ch as u8 - b'0') as f32 / 10.0)),
        '*' => Some((false, 1.0)),
        _ => None,
    }
}

/// The report name of a map loaded from `source` (its file stem).
fn map_name(source: &str) -> String {
    Path::new(source)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| source.to_string())
}
