//! auditrl-comms: the fleet protocol (DESIGN.md, "The fleet").
//!
//! - [`message`]: versioned messages (sample, pose), their compact encoding
//!   and the checks a receiver applies;
//! - [`sampled_set`]: the fleet's grow-only sampled set.
//!
//! The transports (the `FleetLink` trait, Zenoh and in-process) come with
//! issue 5.

pub mod message;
pub mod sampled_set;

pub use message::{Body, DropReason, Envelope, Pose, RobotId, Sample};
pub use sampled_set::{Inserted, SampledSet};
