//! auditrl-env: the simulated world of the paper (sections 4.1, 5 and 6).
//!
//! - [`map`]: the grid, its dirt and the map-file format; [`catalog`]:
//!   built-in maps, generator specs and files by name.
//! - [`dirt`], [`generate`]: dirt models and the seeded map generator;
//!   [`suite`]: held-out map suites.
//! - [`sensor`]: the audit sensor; [`action`], [`reward`], [`observation`]:
//!   the MDP's pieces; [`audit_env`]: one robot; [`fleet`]: several robots
//!   on one map; [`vec_env`]: a batch (of robots or of fleets);
//!   [`targets`]: target waypoints, rule-proposed cells a policy chooses among;
//!   [`estimate`]: each cell's chance of dirt from the samples so far.
//! - [`path`]: A* on the grid (the robot's global planner).
//! - [`ros_map`]: ROS map_server maps (YAML + PGM) reduced to the grid.
//! - [`trial`]: the trial table and metrics of Tables 3-6.

pub mod action;
pub mod audit_env;
pub mod catalog;
pub mod config;
pub mod digest;
pub mod dirt;
pub mod error;
pub mod estimate;
pub mod fleet;
pub mod generate;
pub mod level_replay;
pub mod map;
pub mod observation;
pub mod path;
pub mod reward;
pub mod ros_map;
pub mod sensor;
pub mod suite;
pub mod targets;
pub mod trial;
pub mod vec_env;

pub use action::{Action, ActionSet};
pub use audit_env::{AuditEnv, EnvCore, EnvSnapshot, StepInfo, Transition};
pub use catalog::{expand_list, expand_spec, load_map, load_map_framed, load_maps};
pub use config::EnvConfig;
pub use digest::Fnv1a;
pub use dirt::DirtModel;
pub use error::{EnvError, MapError};
pub use fleet::{fleet_starts, FleetEnv};
pub use generate::{GenSpec, Layout};
pub use map::{Cell, GridMap};
pub use observation::{sampled_value, ObservationLayout};
pub use reward::{EpisodeConfig, RewardConfig, RewardTerms};
pub use sensor::SensorConfig;
pub use trial::{Decision, Outcome, Trial, WaypointRecord};
pub use vec_env::VecEnv;
