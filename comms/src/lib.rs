//! auditrl-comms: the fleet protocol (DESIGN.md, "The fleet").
//!
//! - [`message`]: versioned messages (sample, pose), their compact encoding
//!   and the checks a receiver applies;
//! - [`sampled_set`]: the fleet's grow-only sampled set;
//! - [`link`]: the `FleetLink` trait; [`local_link`]: the in-process
//!   transport. The Zenoh transport comes with issue 5.

pub mod link;
pub mod local_link;
pub mod message;
pub mod sampled_set;

pub use link::{FleetLink, LinkError};
pub use local_link::{LocalHub, LocalLink};
pub use message::{Body, DropReason, Envelope, Pose, RobotId, Sample};
pub use sampled_set::{Inserted, SampledSet};
