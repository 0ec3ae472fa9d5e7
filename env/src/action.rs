//! Actions (the paper's Table 1): a move `p` to the next waypoint and a
//! sensor state `S`, encoded as one index `a = 2 * p + S`.
//!
//! The paper gives its moves in robot coordinates and every waypoint goal has
//! a fixed orientation, so the robot keeps its start heading, east: forward is
//! +x (east), left is +y (north), right is -y (south). There is no backward
//! move. The `compass` set adds west and names the moves by direction, for
//! larger maps.

use serde::{Deserialize, Serialize};

use crate::error::EnvError;

/// `(drow, dcol)` of the four compass moves N, E, S, W.
pub const COMPASS_MOVES: [(i32, i32); 4] = [(-1, 0), (0, 1), (1, 0), (0, -1)];

/// Which moves the robot has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ActionSet {
    /// Table 1: p in {stay, left, forward, right} x S in {idle, sample}: 8 actions.
    #[default]
    Paper,
    /// p in {stay, north, east, south, west} x S in {idle, sample}: 10 actions.
    Compass,
}

/// The moves of the paper set, as `(drow, dcol)` with the start heading east.
const PAPER_DELTAS: [(i32, i32); 4] = [(0, 0), (-1, 0), (0, 1), (1, 0)];
const PAPER_NAMES: [&str; 4] = ["stay", "left", "forward", "right"];
const COMPASS_DELTAS: [(i32, i32); 5] = [(0, 0), (-1, 0), (0, 1), (1, 0), (0, -1)];
const COMPASS_NAMES: [&str; 5] = ["stay", "north", "east", "south", "west"];

impl ActionSet {
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Compass => "compass",
        }
    }

    /// Number of moves `p`.
    pub fn num_moves(self) -> usize {
        self.deltas().len()
    }

    /// Number of actions, `2 * num_moves`.
    pub fn num_actions(self) -> usize {
        2 * self.num_moves()
    }

    /// `(drow, dcol)` of each move, indexed by `p`.
    pub fn deltas(self) -> &'static [(i32, i32)] {
        match self {
            Self::Paper => &PAPER_DELTAS,
            Self::Compass => &COMPASS_DELTAS,
        }
    }

    /// The non-stay moves, for reachability checks.
    pub fn moving_deltas(self) -> &'static [(i32, i32)] {
        &self.deltas()[1..]
    }

    pub fn move_name(self, p: usize) -> &'static str {
        match self {
            Self::Paper => PAPER_NAMES[p],
            Self::Compass => COMPASS_NAMES[p],
        }
    }

    /// Decodes an action index, or says why it is out of range.
    pub fn decode(self, action: usize) -> Result<Action, EnvError> {
        if action >= self.num_actions() {
            return Err(EnvError::ActionOutOfRange {
                action,
                set: self.name(),
                count: self.num_actions(),
            });
        }
        Ok(Action {
            movement: action / 2,
            sample: action % 2 == 1,
        })
    }

    /// Parses `paper` or `compass`.
    pub fn parse(s: &str) -> Result<Self, EnvError> {
        match s {
            "paper" => Ok(Self::Paper),
            "compass" => Ok(Self::Compass),
            other => Err(EnvError::config(
                "action_set",
                format!("unknown action set {other:?}; expected paper or compass"),
            )),
        }
    }
}

/// A decoded action: move index `p` and whether the sensor samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Action {
    pub movement: usize,
    pub sample: bool,
}

impl Action {
    /// The index `2 * p + S`.
    pub fn index(self) -> usize {
        2 * self.movement + self.sample as usize
    }
}
