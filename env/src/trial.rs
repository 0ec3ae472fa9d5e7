//! Trial metrics (section 6, Tables 3-6).
//!
//! Every waypoint the robot visits (one per step, including a stay or a
//! blocked move, since each step sends a waypoint goal) is one of:
//! - **Success**: sampled and dirty, or skipped and clean;
//! - **Type-I error**: sampled and clean (a false positive);
//! - **Type-II error**: skipped and dirty (a miss).
//!
//! A waypoint skipped on a cell already sampled in the trial is a Success
//! whatever its dirt: its score is known, and sampling it again would only
//! cost (R_unique = -1). Without this rule a robot that drives back over a
//! dirty cell it sampled would be charged a Type-II error for it.
//!
//! Decision accuracy (eq. 9) = successes / waypoints visited. Accuracy alone
//! rewards a robot that never samples and stands on a clean cell, so a trial
//! also reports **dirt recall** (share of the map's dirty cells that were
//! sampled at least once) and **sampling precision** (share of sample
//! actions, repeats included, taken on dirty cells), with the path length and
//! the time taken at the robot's top speed plus the time per sample.

use std::collections::BTreeSet;
use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::audit_env::StepInfo;
use crate::config::EnvConfig;
use crate::map::{Cell, GridMap};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Decision {
    Sample,
    NotSample,
}

impl Decision {
    pub fn label(self) -> &'static str {
        match self {
            Self::Sample => "Sample",
            Self::NotSample => "Not sample",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Outcome {
    Success,
    TypeI,
    TypeII,
}

impl Outcome {
    /// The result of a decision at a waypoint whose ground truth is known.
    pub fn classify(decision: Decision, truly_dirty: bool) -> Self {
        match (decision, truly_dirty) {
            (Decision::Sample, true) | (Decision::NotSample, false) => Self::Success,
            (Decision::Sample, false) => Self::TypeI,
            (Decision::NotSample, true) => Self::TypeII,
        }
    }
    pub fn label(self) -> &'static str {
        match self {
            Self::Success => "Success",
            Self::TypeI => "Type-I error",
            Self::TypeII => "Type-II error",
        }
    }
}

/// One row of a trial table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WaypointRecord {
    /// 0 for the first waypoint (the paper's `W_{i,0}`).
    pub index: usize,
    pub cell: Cell,
    /// Location in the map frame, metres (x east, y north).
    pub location: (f32, f32),
    pub decision: Decision,
    pub outcome: Outcome,
    /// The audit score, when sampled.
    pub score: Option<f32>,
    pub collided: bool,
}

/// The record of one trial (episode) and its metrics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    pub map: String,
    pub waypoints: Vec<WaypointRecord>,
    pub path_length_m: f64,
    pub total_reward: f64,
    /// Number of the map's free cells that are truly dirty.
    pub dirty_cells: usize,
    /// Distinct dirty cells sampled at least once.
    pub dirty_cells_sampled: usize,
    pub samples: usize,
    /// Sample actions on truly dirty cells (repeats included).
    pub dirty_samples: usize,
    pub max_speed: f64,
    pub seconds_per_sample: f64,
    /// Where the robot started, metres in the map frame.
    #[serde(default)]
    pub start_location: (f32, f32),
    #[serde(skip)]
    sampled_dirty: BTreeSet<Cell>,
    #[serde(skip)]
    sampled: BTreeSet<Cell>,
    #[serde(skip)]
    last: Option<(f32, f32)>,
    #[serde(skip)]
    rows: usize,
    #[serde(skip)]
    cell_size: f32,
}

impl Trial {
    /// Starts the record of a trial on `map` from its start cell.
    pub fn new(map: &GridMap, config: &EnvConfig) -> Self {
        Self::starting_at(map, config, map.start())
    }

    /// Starts the record of a trial on `map` from `start` (a robot of a
    /// fleet starts beside the map's start).
    pub fn starting_at(map: &GridMap, config: &EnvConfig, start: Cell) -> Self {
        Self {
            map: map.name.clone(),
            waypoints: Vec::new(),
            path_length_m: 0.0,
            total_reward: 0.0,
            dirty_cells: map.dirty_cells(config.sensor.dirty_threshold).count(),
            dirty_cells_sampled: 0,
            samples: 0,
            dirty_samples: 0,
            max_speed: config.max_speed as f64,
            seconds_per_sample: config.seconds_per_sample as f64,
            sampled_dirty: BTreeSet::new(),
            sampled: BTreeSet::new(),
            start_location: map.cell_centre(start),
            last: Some(map.cell_centre(start)),
            rows: map.rows(),
            cell_size: map.cell_size,
        }
    }

    /// Adds one step of the env.
    pub fn record(&mut self, info: &StepInfo) {
        let c = info.waypoint;
        let location = (
            (c.col as f32 + 0.5) * self.cell_size,
            ((self.rows - 1 - c.row as usize) as f32 + 0.5) * self.cell_size,
        );
        let decision = if info.action.sample {
            Decision::Sample
        } else {
            Decision::NotSample
        };
        self.push(
            c,
            location,
            decision,
            info.truly_dirty,
            info.score,
            info.collided,
        );
        self.total_reward += info.reward as f64;
    }

    /// Notes that `cell`'s score is known (another robot of the fleet
    /// sampled it): not sampling it there is then a Success, as for a cell
    /// this robot sampled itself.
    pub fn mark_known(&mut self, cell: Cell) {
        self.sampled.insert(cell);
    }

    /// Adds one waypoint whose location and ground truth come from elsewhere
    /// (a real robot's pose, a sensor reading).
    pub fn push(
        &mut self,
        cell: Cell,
        location: (f32, f32),
        decision: Decision,
        truly_dirty: bool,
        score: Option<f32>,
        collided: bool,
    ) {
        if let Some((x, y)) = self.last {
            let (dx, dy) = ((location.0 - x) as f64, (location.1 - y) as f64);
            self.path_length_m += (dx * dx + dy * dy).sqrt();
        }
        self.last = Some(location);
        let outcome = if decision == Decision::NotSample && self.sampled.contains(&cell) {
            Outcome::Success
        } else {
            Outcome::classify(decision, truly_dirty)
        };
        if decision == Decision::Sample {
            self.sampled.insert(cell);
            self.samples += 1;
            if truly_dirty {
                self.dirty_samples += 1;
                if self.sampled_dirty.insert(cell) {
                    self.dirty_cells_sampled += 1;
                }
            }
        }
        self.waypoints.push(WaypointRecord {
            index: self.waypoints.len(),
            cell,
            location,
            decision,
            outcome,
            score,
            collided,
        });
    }

    /// Adds a waypoint recorded elsewhere (another process's trial), its
    /// outcome as that trial judged it.
    pub fn push_record(&mut self, rec: &WaypointRecord, truly_dirty: bool) {
        let before = self.waypoints.len();
        self.push(
            rec.cell,
            rec.location,
            rec.decision,
            truly_dirty,
            rec.score,
            rec.collided,
        );
        let last = &mut self.waypoints[before];
        last.outcome = rec.outcome;
    }

    pub fn count(&self, outcome: Outcome) -> usize {
        self.waypoints
            .iter()
            .filter(|w| w.outcome == outcome)
            .count()
    }
    pub fn successes(&self) -> usize {
        self.count(Outcome::Success)
    }
    pub fn type_i_errors(&self) -> usize {
        self.count(Outcome::TypeI)
    }
    pub fn type_ii_errors(&self) -> usize {
        self.count(Outcome::TypeII)
    }
    pub fn collisions(&self) -> usize {
        self.waypoints.iter().filter(|w| w.collided).count()
    }

    /// Eq. (9): successes / waypoints visited; `None` with no waypoint.
    pub fn decision_accuracy(&self) -> Option<f64> {
        ratio(self.successes(), self.waypoints.len())
    }
    /// Share of the map's dirty cells sampled; `None` on a map with no dirt.
    pub fn recall(&self) -> Option<f64> {
        ratio(self.dirty_cells_sampled, self.dirty_cells)
    }
    /// Share of sample actions taken on dirty cells; `None` with no sample.
    pub fn precision(&self) -> Option<f64> {
        ratio(self.dirty_samples, self.samples)
    }
    /// Driving at the top speed plus the time per sample, seconds.
    pub fn time_taken_s(&self) -> f64 {
        self.path_length_m / self.max_speed + self.samples as f64 * self.seconds_per_sample
    }

    /// The trial table as Markdown, in the layout of the paper's Tables 3-6.
    pub fn to_markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "| Waypoint | Location on map (m) | Decision | Result |");
        let _ = writeln!(s, "|---|---|---|---|");
        for w in &self.waypoints {
            let _ = writeln!(
                s,
                "| W{} | ({:.2}, {:.2}) | {} | {}{} |",
                w.index,
                w.location.0,
                w.location.1,
                w.decision.label(),
                w.outcome.label(),
                if w.collided { " (collision)" } else { "" }
            );
        }
        let _ = writeln!(s, "| | | Total path length | {:.2} m |", self.path_length_m);
        let _ = writeln!(s, "| | | Total time taken | {:.0} s |", self.time_taken_s());
        let _ = writeln!(
            s,
            "| | | Accuracy of decision | {} |",
            percent(self.decision_accuracy())
        );
        let _ = writeln!(s, "| | | Dirt recall | {} |", percent(self.recall()));
        let _ = writeln!(
            s,
            "| | | Sampling precision | {} |",
            percent(self.precision())
        );
        s
    }

    /// The trial table as CSV, one row per waypoint.
    pub fn to_csv(&self) -> String {
        let mut s = String::from("waypoint,row,col,x_m,y_m,decision,result,score,collided\n");
        for w in &self.waypoints {
            let _ = writeln!(
                s,
                "{},{},{},{:.3},{:.3},{},{},{},{}",
                w.index,
                w.cell.row,
                w.cell.col,
                w.location.0,
                w.location.1,
                w.decision.label(),
                w.outcome.label(),
                w.score.map(|v| format!("{v:.3}")).unwrap_or_default(),
                w.collided
            );
        }
        s
    }

    /// A one-line summary of the metrics.
    pub fn summary_line(&self) -> String {
        format!(
            "{}: {} waypoints, {} samples, reward {:.1}, accuracy {}, Type-I {}, Type-II {}, \
             recall {}, precision {}, path {:.2} m, time {:.0} s",
            self.map,
            self.waypoints.len(),
            self.samples,
            self.total_reward,
            percent(self.decision_accuracy()),
            self.type_i_errors(),
            self.type_ii_errors(),
            percent(self.recall()),
            percent(self.precision()),
            self.path_length_m,
            self.time_taken_s()
        )
    }
}

fn ratio(num: usize, den: usize) -> Option<f64> {
    (den > 0).then(|| num as f64 / den as f64)
}

/// `73.3 %`, or `n/a`.
pub fn percent(v: Option<f64>) -> String {
    v.map(|v| format!("{:.1} %", 100.0 * v))
        .unwrap_or_else(|| "n/a".into())
}
