//! Observations: what the policy sees of the state `s_t = {l_t, M}`.
//!
//! Two channels and a position, as f32:
//! - **obstacle channel**: 1.0 for an obstacle (or off the map), 0.0 free;
//! - **sampled channel** (the dirt found so far by sampling): 0.0 for a cell
//!   nobody has sampled; `0.5 + 0.5 * score` for a sampled cell, where score
//!   is the audit score in `[0, 1]` of its first sample. A sampled clean cell
//!   reads 0.5 and a sampled dirty one more than 0.5, so the policy can tell a
//!   clean cell it already sampled from one it has not (a plain score channel
//!   would show both as 0);
//! - **position**: `col / (cols - 1)` then `row / (rows - 1)`, each in
//!   `[0, 1]` (0 on a map one cell wide).
//!
//! Layouts:
//! - `global`: obstacle channel of the whole map (row-major), sampled channel
//!   of the whole map, position. On the paper's 7x7 maps that is the paper's
//!   100 floats (49 + 49 + 2).
//! - `egocentric:k` (k odd): the same two channels in the k x k window
//!   centred on the robot (row-major, off-map reads as obstacle and not
//!   sampled), then the position: `2k^2 + 2` floats on a map of any size.
//!
//! Options of either layout (`EnvConfig`), in this order between the
//! channels and the position: the robots channel (`robots_channel`), the
//! target waypoints' features (`target_waypoints`, see `targets`), then
//! the region summary (`summary_regions = R`): the map cut into R x R
//! regions, and per region the share of its free cells sampled, then the
//! dirt found there (first-sample audit scores summed over its free cells,
//! divided by their count): `2R^2` floats that tell a windowed policy where
//! the unaudited and the dirty parts of the whole map are.

use serde::{Deserialize, Serialize};

use crate::error::EnvError;
use crate::map::{Cell, GridMap};

/// The sampled-channel value of a cell whose first sample scored `score`.
#[inline]
pub fn sampled_value(score: f32) -> f32 {
    0.5 + 0.5 * score
}

/// How observations are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(try_from = "String", into = "String")]
pub enum ObservationLayout {
    /// The paper's layout: whole-map channels and position.
    #[default]
    Global,
    /// A k x k window around the robot, k odd.
    Egocentric { k: usize },
}

impl std::fmt::Display for ObservationLayout {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Global => write!(f, "global"),
            Self::Egocentric { k } => write!(f, "egocentric:{k}"),
        }
    }
}

impl From<ObservationLayout> for String {
    fn from(l: ObservationLayout) -> Self {
        l.to_string()
    }
}

impl TryFrom<String> for ObservationLayout {
    type Error = EnvError;
    fn try_from(s: String) -> Result<Self, EnvError> {
        s.parse()
    }
}

impl std::str::FromStr for ObservationLayout {
    type Err = EnvError;
    fn from_str(s: &str) -> Result<Self, EnvError> {
        if s == "global" {
            return Ok(Self::Global);
        }
        if let Some(k) = s.strip_prefix("egocentric:") {
            let k: usize = k.parse().map_err(|_| {
                EnvError::config(
                    "observation",
                    format!("{s:?}: the window size after `egocentric:` must be a whole number"),
                )
            })?;
            if k == 0 || k.is_multiple_of(2) || k > 255 {
                return Err(EnvError::config(
                    "observation",
                    format!("{s:?}: the window size must be odd, 1 to 255"),
                ));
            }
            return Ok(Self::Egocentric { k });
        }
        Err(EnvError::config(
            "observation",
            format!("unknown layout {s:?}; expected global or egocentric:K (K odd)"),
        ))
    }
}

impl ObservationLayout {
    /// Cells one channel shows: the whole map, or the window.
    pub fn view_cells(self, rows: usize, cols: usize) -> usize {
        match self {
            Self::Global => rows * cols,
            Self::Egocentric { k } => k * k,
        }
    }

    /// Number of floats in one observation on a `rows x cols` map (without
    /// the optional robots channel: see `EnvConfig::obs_dim`).
    pub fn dim(self, rows: usize, cols: usize) -> usize {
        match self {
            Self::Global => 2 * rows * cols + 2,
            Self::Egocentric { k } => 2 * k * k + 2,
        }
    }
}

/// Writes observations of one map. Holds the map's obstacle channel ready to
/// copy, so a reset is a memcpy and a step touches only what changed.
#[derive(Debug, Clone)]
pub struct ObservationEncoder {
    layout: ObservationLayout,
    rows: usize,
    cols: usize,
    /// The map's obstacle channel (global layout) as f32.
    obstacle_f32: Vec<f32>,
    /// 1 / (cols - 1) and 1 / (rows - 1), or 0 on a one-cell side.
    pos_scale: (f32, f32),
    /// With the robots channel (other robots' cells).
    robots_channel: bool,
    /// The region summary: R x R regions (0: none), each region's free
    /// cells (row-major indices).
    regions: usize,
    region_cells: Vec<Vec<u32>>,
    /// The region of each cell (`usize::MAX` for obstacles).
    region_of: Vec<usize>,
    /// Floats reserved for the target waypoints' features (written by the
    /// env, see `targets`), between the robots channel and the summary.
    targets_len: usize,
}

impl ObservationEncoder {
    pub fn new(layout: ObservationLayout, map: &GridMap) -> Self {
        Self::with_robots_channel(layout, map, false)
    }

    /// An encoder whose observations carry the robots channel if asked.
    pub fn with_robots_channel(
        layout: ObservationLayout,
        map: &GridMap,
        robots_channel: bool,
    ) -> Self {
        let scale = |n: usize| if n > 1 { 1.0 / (n - 1) as f32 } else { 0.0 };
        Self {
            layout,
            rows: map.rows(),
            cols: map.cols(),
            obstacle_f32: map.obstacles().iter().map(|&o| o as u8 as f32).collect(),
            pos_scale: (scale(map.cols()), scale(map.rows())),
            robots_channel,
            regions: 0,
            region_cells: Vec::new(),
            region_of: Vec::new(),
            targets_len: 0,
        }
    }

    /// This encoder with `len` floats reserved for the target waypoints.
    pub fn with_targets(mut self, len: usize) -> Self {
        self.targets_len = len;
        self
    }

    /// Where the target waypoints' features sit in an observation.
    pub fn targets_range(&self) -> std::ops::Range<usize> {
        let end = self.dim() - 2 - self.summary_len();
        end - self.targets_len..end
    }

    /// This encoder with the region summary of `regions` x `regions`
    /// regions (0: none; see `EnvConfig::summary_regions`), cut as
    /// [`GridMap::region`] cuts.
    pub fn with_summary(mut self, map: &GridMap, regions: usize) -> Self {
        self.regions = regions;
        if regions == 0 {
            return self;
        }
        self.region_cells = vec![Vec::new(); regions * regions];
        self.region_of = vec![usize::MAX; map.len()];
        for c in map.free_cells() {
            let i = map.index(c);
            let r = map.region(c, regions);
            self.region_of[i] = r;
            self.region_cells[r].push(i as u32);
        }
        self
    }

    /// Floats of the region summary: two per region.
    fn summary_len(&self) -> usize {
        2 * self.regions * self.regions
    }

    /// Rewrites region `r`'s two summary values: the share of its free
    /// cells sampled, and the dirt found (the sum of first-sample audit
    /// scores over its free cells, divided by their count). Recomputed from
    /// the region's cells, so incremental and full writes agree exactly.
    fn write_region(&self, r: usize, sampled: &[f32], out: &mut [f32]) {
        let cells = &self.region_cells[r];
        let (mut done, mut dirt) = (0.0f32, 0.0f32);
        for &i in cells {
            let v = sampled[i as usize];
            if v > 0.0 {
                done += 1.0;
                dirt += 2.0 * v - 1.0;
            }
        }
        let n = cells.len().max(1) as f32;
        let rr = self.regions * self.regions;
        let base = out.len() - 2 - self.summary_len();
        out[base + r] = done / n;
        out[base + rr + r] = dirt / n;
    }

    /// Updates the summary after cell index `i` was first sampled.
    #[inline]
    fn write_summary_cell(&self, i: usize, sampled: &[f32], out: &mut [f32]) {
        if self.regions > 0 && self.region_of[i] != usize::MAX {
            self.write_region(self.region_of[i], sampled, out);
        }
    }

    pub fn layout(&self) -> ObservationLayout {
        self.layout
    }

    pub fn dim(&self) -> usize {
        let base = self.layout.dim(self.rows, self.cols) + self.summary_len() + self.targets_len;
        if self.robots_channel {
            base + self.layout.view_cells(self.rows, self.cols)
        } else {
            base
        }
    }

    /// Rewrites the robots channel (if any) of the observation of a robot
    /// at `pos`: 1 on the cells of `others` it shows, else 0.
    pub fn write_robots(&self, pos: Cell, others: &[Cell], out: &mut [f32]) {
        if !self.robots_channel {
            return;
        }
        let m = self.layout.view_cells(self.rows, self.cols);
        let ch = &mut out[2 * m..3 * m];
        ch.fill(0.0);
        for &c in others {
            match self.layout {
                ObservationLayout::Global => ch[c.row as usize * self.cols + c.col as usize] = 1.0,
                ObservationLayout::Egocentric { k } => {
                    let half = (k / 2) as isize;
                    let wr = c.row as isize - pos.row as isize + half;
                    let wc = c.col as isize - pos.col as isize + half;
                    if (0..k as isize).contains(&wr) && (0..k as isize).contains(&wc) {
                        ch[wr as usize * k + wc as usize] = 1.0;
                    }
                }
            }
        }
    }

    #[inline]
    fn write_position(&self, pos: Cell, out: &mut [f32]) {
        let n = out.len();
        out[n - 2] = pos.col as f32 * self.pos_scale.0;
        out[n - 1] = pos.row as f32 * self.pos_scale.1;
    }

    /// Writes the whole observation. `sampled` is the sampled channel of the
    /// whole map (row-major).
    pub fn write_full(&self, sampled: &[f32], pos: Cell, out: &mut [f32]) {
        debug_assert_eq!(out.len(), self.dim());
        match self.layout {
            ObservationLayout::Global => {
                let n = self.rows * self.cols;
                out[..n].copy_from_slice(&self.obstacle_f32);
                out[n..2 * n].copy_from_slice(sampled);
            }
            ObservationLayout::Egocentric { k } => self.write_window(k, sampled, pos, out),
        }
        for r in 0..self.regions * self.regions {
            self.write_region(r, sampled, out);
        }
        self.write_position(pos, out);
    }

    /// Updates `out`, which holds the observation before the step, after the
    /// robot moved from `from` to `to` and (if `sampled_cell` is given)
    /// sampled that cell. Writes only what changed.
    #[inline]
    pub fn update(
        &self,
        sampled: &[f32],
        from: Cell,
        to: Cell,
        sampled_cell: Option<Cell>,
        out: &mut [f32],
    ) {
        if let Some(c) = sampled_cell {
            self.write_summary_cell(c.row as usize * self.cols + c.col as usize, sampled, out);
        }
        match self.layout {
            ObservationLayout::Global => {
                if let Some(c) = sampled_cell {
                    let i = c.row as usize * self.cols + c.col as usize;
                    out[self.rows * self.cols + i] = sampled[i];
                }
                if from != to {
                    self.write_position(to, out);
                }
            }
            ObservationLayout::Egocentric { k } => {
                if from != to {
                    self.write_window(k, sampled, to, out);
                    self.write_position(to, out);
                } else if sampled_cell.is_some() {
                    // The sampled cell is the robot's own: the window's centre.
                    let centre = (k / 2) * k + k / 2;
                    let i = to.row as usize * self.cols + to.col as usize;
                    out[k * k + centre] = sampled[i];
                }
            }
        }
    }

    /// Updates `out` (the observation of a robot at `pos`) after `cell` was
    /// sampled by someone else: writes that cell's sampled value if the
    /// observation shows it.
    pub fn write_sampled_cell(&self, sampled: &[f32], pos: Cell, cell: Cell, out: &mut [f32]) {
        let i = cell.row as usize * self.cols + cell.col as usize;
        self.write_summary_cell(i, sampled, out);
        match self.layout {
            ObservationLayout::Global => out[self.rows * self.cols + i] = sampled[i],
            ObservationLayout::Egocentric { k } => {
                let half = (k / 2) as isize;
                let wr = cell.row as isize - pos.row as isize + half;
                let wc = cell.col as isize - pos.col as isize + half;
                if (0..k as isize).contains(&wr) && (0..k as isize).contains(&wc) {
                    out[k * k + wr as usize * k + wc as usize] = sampled[i];
                }
            }
        }
    }

    fn write_window(&self, k: usize, sampled: &[f32], pos: Cell, out: &mut [f32]) {
        let half = (k / 2) as isize;
        let (obs_ch, rest) = out.split_at_mut(k * k);
        let smp_ch = &mut rest[..k * k];
        for wr in 0..k {
            let r = pos.row as isize + wr as isize - half;
            let row_obs = &mut obs_ch[wr * k..(wr + 1) * k];
            let row_smp = &mut smp_ch[wr * k..(wr + 1) * k];
            if r < 0 || r >= self.rows as isize {
                row_obs.fill(1.0);
                row_smp.fill(0.0);
                continue;
            }
            // Columns of the window that fall on the map: [c0, c1).
            let left = pos.col as isize - half;
            let c0 = left.max(0) as usize;
            let c1 = ((left + k as isize) as usize).min(self.cols);
            let w0 = (c0 as isize - left) as usize;
            let w1 = w0 + c1.saturating_sub(c0);
            row_obs[..w0].fill(1.0);
            row_smp[..w0].fill(0.0);
            let base = r as usize * self.cols;
            row_obs[w0..w1].copy_from_slice(&self.obstacle_f32[base + c0..base + c1]);
            row_smp[w0..w1].copy_from_slice(&sampled[base + c0..base + c1]);
            row_obs[w1..].fill(1.0);
            row_smp[w1..].fill(0.0);
        }
    }
}
