//! auditrl-comms: the fleet protocol (README, "The fleet protocol").
//!
//! - [`message`]: versioned messages (sample, pose, set chunk), their
//!   compact encoding and the checks a receiver applies;
//! - [`sampled_set`]: the fleet's grow-only sampled set;
//! - [`keys`]: the Zenoh key expressions of a fleet;
//! - [`robot`]: the robot protocol of `deploy` / `sim-robot` (keys and
//!   JSON payloads under `auditrl/robot/<name>/`), carried by
//!   [`robot_link`];
//! - [`ros2`]: ROS 2 messages in CDR, as zenoh-bridge-ros2dds carries them;
//! - [`identity`] and [`fleet_tls`]: who a closed fleet's members are
//!   (user/password or TLS certificates) and what each may write;
//! - [`link`]: the `FleetLink` trait, with two transports of the same
//!   semantics: [`local_link`] (in-process, for training) and
//!   [`zenoh_link`] (Zenoh sessions, for fleet experiments and robots).

#[cfg(feature = "zenoh")]
pub mod fleet_tls;
pub mod identity;
pub mod keys;
pub mod link;
pub mod local_link;
pub mod message;
pub mod robot;
#[cfg(feature = "zenoh")]
pub mod robot_link;
pub mod ros2;
pub mod sampled_set;
#[cfg(feature = "zenoh")]
pub mod zenoh_link;

#[cfg(feature = "zenoh")]
pub use fleet_tls::FleetTls;
pub use keys::FleetKeys;
pub use link::{FleetLink, Heard, LinkError, Traffic};
pub use local_link::{LocalHub, LocalLink};
pub use message::{Body, DropReason, Envelope, Pose, RobotId, Sample, Validator};
pub use sampled_set::{Inserted, SampledSet};
#[cfg(feature = "zenoh")]
pub use zenoh_link::{ClosedFleet, ZenohLink, ZenohMode, ZenohOptions};
