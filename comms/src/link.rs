//! The transport a fleet member talks through. `LocalLink` (in-process) and,
//! with issue 5, `ZenohLink` implement it with the same semantics: what a
//! member publishes reaches every other member of the fleet (not itself);
//! every payload goes through `message::encode` / `decode`, so a bad one is
//! dropped and counted by reason on the receiving side, never delivered.

use std::collections::BTreeMap;

use thiserror::Error;

use crate::message::{Body, DropReason, Pose, RobotId, Sample};

#[derive(Debug, Error, Clone, PartialEq)]
pub enum LinkError {
    #[error("robot {0} is already a member of this fleet")]
    DuplicateId(RobotId),
    #[error("the link is closed")]
    Closed,
}

pub trait FleetLink: Send {
    /// This member's id.
    fn robot(&self) -> RobotId;
    fn publish_sample(&mut self, sample: Sample) -> Result<(), LinkError>;
    fn publish_pose(&mut self, pose: Pose) -> Result<(), LinkError>;
    /// What other members sent since the last call, in arrival order,
    /// already validated.
    fn receive(&mut self) -> Vec<(RobotId, Body)>;
    /// The fleet's members now (this one included), sorted.
    fn members(&self) -> Vec<RobotId>;
    /// Payloads this member dropped, by reason.
    fn drops(&self) -> BTreeMap<DropReason, u64>;
}
