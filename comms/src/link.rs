//! The transport a fleet member talks through. [`LocalLink`] (in-process)
//! and [`ZenohLink`] implement it with the same semantics:
//!
//! - what a member publishes reaches every other member (not itself);
//! - every member keeps the fleet's [`SampledSet`]: its own samples and
//!   everything it heard, and it recovers what it missed (at join, after a
//!   restart, or when a sequence gap shows a lost message) from the other
//!   members' sets;
//! - every payload goes through `message::decode`, so a bad one is dropped
//!   and counted by reason (and logged once per reason at warn level),
//!   never delivered.
//!
//! [`LocalLink`]: crate::LocalLink
//! [`ZenohLink`]: crate::ZenohLink

use std::collections::{BTreeMap, BTreeSet};

use auditrl_env::Cell;
use thiserror::Error;

use crate::message::{
    decode, encode, Body, DropReason, Envelope, Pose, RobotId, Sample, Validator, PROTOCOL_VERSION,
    SET_CHUNK,
};
use crate::sampled_set::{Inserted, SampledSet};

#[derive(Debug, Error, Clone, PartialEq)]
pub enum LinkError {
    #[error("robot {0} is already a member of this fleet")]
    DuplicateId(RobotId),
    #[error("the link is closed")]
    Closed,
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("zenoh configuration: {0}")]
    Config(String),
    #[error("fleet certificates: {0}")]
    Certificates(String),
}

/// Something a member heard from the fleet.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Heard {
    /// A sample new to this member (live, or recovered from a `set`).
    Sample {
        robot: RobotId,
        sample: Sample,
    },
    Pose {
        robot: RobotId,
        pose: Pose,
    },
}

/// What a member sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Traffic {
    /// Puts (samples and poses) and `set` replies sent.
    pub messages: u64,
    /// Their payload bytes (Zenoh's own framing not included).
    pub payload_bytes: u64,
    /// `set` queries answered (an answer may be no reply at all, when the
    /// asker holds everything this member does).
    pub queries_answered: u64,
}

/// Mission seconds after which an unchanged pose is sent again. A robot
/// that stays put (e.g. a heuristic with nothing left in its territory)
/// would otherwise send one a second that tells nothing new, flooding an
/// 8-robot mission. The heartbeat still carries the sample count (a
/// receiver that lost the last samples asks for them) and the cell to a
/// member that joined since.
pub const POSE_HEARTBEAT: f64 = 10.0;

pub trait FleetLink: Send {
    /// This member's id.
    fn robot(&self) -> RobotId;
    /// Records a sample this robot took in the fleet's set and publishes
    /// it; returns it with the epoch and sequence number the link gave it.
    fn publish_sample(&mut self, cell: Cell, score: f32, time: f64) -> Result<Sample, LinkError>;
    /// Publishes this robot's pose (cell and metric x, y, yaw), unless it
    /// says nothing new: a pose equal to the last one sent (time aside) goes
    /// again only once [`POSE_HEARTBEAT`] seconds have passed.
    fn publish_pose(&mut self, cell: Cell, xyyaw: [f32; 3], time: f64) -> Result<(), LinkError>;
    /// What the fleet sent since the last call, in arrival order, already
    /// validated and merged into the set.
    fn receive(&mut self) -> Vec<Heard>;
    /// A copy of the fleet's sampled set as this member knows it.
    fn sampled_set(&self) -> SampledSet;
    /// The fleet's members now (this one included), sorted.
    fn members(&self) -> Vec<RobotId>;
    /// Payloads this member dropped, by reason.
    fn drops(&self) -> BTreeMap<DropReason, u64>;
    fn traffic(&self) -> Traffic;
}

/// The most bytes one (robot, sample) pair takes in postcard: robot 5,
/// cell 6, score 4, time 8, epoch 10, seq 10.
const MAX_SAMPLE_BYTES: usize = 43;

/// Whether a payload's body is of the kind its key says: samples on
/// `sample/<robot>`, poses on `pose/<robot>`, set chunks only as replies on
/// `set/<robot>`. A key of no fleet kind (in-process or test traffic)
/// takes any body.
fn kind_matches(key: &str, body: &Body) -> bool {
    match (crate::keys::FleetKeys::kind_of(key), body) {
        (Some("sample"), Body::Sample(_)) => true,
        (Some("pose"), Body::Pose(_)) => true,
        (Some("set"), Body::SetChunk(_)) => true,
        (Some("sample" | "pose" | "set"), _) => false,
        _ => true,
    }
}

/// The state every member keeps, whatever the transport.
#[derive(Debug)]
pub(crate) struct MemberState {
    pub robot: RobotId,
    pub epoch: u64,
    next_seq: u64,
    pub validator: Validator,
    pub set: SampledSet,
    pub heard: Vec<Heard>,
    pub drops: BTreeMap<DropReason, u64>,
    pub traffic: Traffic,
    warned: BTreeSet<DropReason>,
    /// The last pose published, to skip those that say nothing new.
    last_pose: Option<Pose>,
    /// Payloads taken in (valid or not): a fleet closing at once waits
    /// until no member's count moves, so nothing is in flight to a
    /// closing session.
    pub payloads_in: u64,
    /// Set once a session that started before this one was heard using
    /// this member's robot id: this member is the duplicate and must stop.
    pub duplicate_of: Option<u64>,
}

impl MemberState {
    pub fn new(robot: RobotId, epoch: u64, validator: Validator) -> Self {
        Self {
            robot,
            epoch,
            next_seq: 0,
            validator,
            set: SampledSet::new(),
            heard: Vec::new(),
            drops: BTreeMap::new(),
            traffic: Traffic::default(),
            warned: BTreeSet::new(),
            last_pose: None,
            payloads_in: 0,
            duplicate_of: None,
        }
    }

    pub fn envelope(&self, body: Body) -> Envelope {
        Envelope {
            version: PROTOCOL_VERSION,
            fleet: self.validator.fleet.clone(),
            robot: self.robot,
            body,
        }
    }

    /// Encodes a message of ours and counts it as sent.
    pub fn outgoing(&mut self, body: Body) -> Vec<u8> {
        let bytes = encode(&self.envelope(body));
        self.traffic.messages += 1;
        self.traffic.payload_bytes += bytes.len() as u64;
        bytes
    }

    /// A new sample of ours, in the set, ready to publish.
    pub fn own_sample(&mut self, cell: Cell, score: f32, time: f64) -> Sample {
        let sample = Sample {
            cell,
            score,
            time,
            epoch: self.epoch,
            seq: self.next_seq,
        };
        self.next_seq += 1;
        self.set.insert(self.robot, sample);
        sample
    }

    /// Our pose, ready to publish, or `None` when it is the last one sent
    /// (time aside) and less than [`POSE_HEARTBEAT`] seconds old.
    pub fn own_pose(&mut self, cell: Cell, [x, y, yaw]: [f32; 3], time: f64) -> Option<Pose> {
        let pose = Pose {
            cell,
            x,
            y,
            yaw,
            time,
            epoch: self.epoch,
            samples: self.next_seq,
        };
        let unchanged = self
            .last_pose
            .is_some_and(|l| Pose { time, ..l } == pose && time - l.time < POSE_HEARTBEAT);
        if unchanged {
            return None;
        }
        self.last_pose = Some(pose);
        Some(pose)
    }

    /// Our whole set as `SetChunk` payloads.
    pub fn set_chunks(&mut self) -> Vec<Vec<u8>> {
        self.set_chunks_for(&[])
    }

    /// What an asker holding `prefixes` may lack, as `SetChunk` payloads.
    pub fn set_chunks_for(&mut self, prefixes: &[(RobotId, u64, u64)]) -> Vec<Vec<u8>> {
        let all = self.set.missing_from(prefixes);
        // Fit each chunk under the receivers' payload limit (same config as
        // ours): header = version, fleet, robot, tag, length.
        let header = self.validator.fleet.len() + 16;
        let per_chunk = (self.validator.max_payload.saturating_sub(header) / MAX_SAMPLE_BYTES)
            .clamp(1, SET_CHUNK);
        all.chunks(per_chunk)
            .map(|c| self.outgoing(Body::SetChunk(c.to_vec())))
            .collect()
    }

    pub fn drop_payload(&mut self, reason: DropReason, key: &str) {
        *self.drops.entry(reason).or_default() += 1;
        if self.warned.insert(reason) {
            tracing::warn!(
                robot = self.robot,
                key,
                "dropped a payload: {reason} (further drops of this kind are only counted)"
            );
        }
    }

    /// Takes in one payload heard on `key`, whose last segment named
    /// `key_robot` (None where the key names no sender, as in injected
    /// test traffic). Returns the robot to ask for its set when the payload
    /// reveals lost samples.
    pub fn accept(
        &mut self,
        key: &str,
        key_robot: Option<RobotId>,
        bytes: &[u8],
    ) -> Option<RobotId> {
        self.payloads_in += 1;
        let e = match decode(bytes, &self.validator) {
            Ok(e) => e,
            Err(reason) => {
                self.drop_payload(reason, key);
                return None;
            }
        };
        if key_robot.is_some_and(|k| k != e.robot) {
            self.drop_payload(DropReason::KeyMismatch, key);
            return None;
        }
        if !kind_matches(key, &e.body) {
            self.drop_payload(DropReason::WrongKind, key);
            return None;
        }
        if key_robot == Some(self.robot) {
            // Our own id on a live key, from another session (subscribers
            // hear only remote puts): two robots were started with one id.
            // The later incarnation (higher epoch) is the duplicate.
            let theirs = match &e.body {
                Body::Sample(s) => s.epoch,
                Body::Pose(p) => p.epoch,
                Body::SetChunk(_) => self.epoch,
            };
            if theirs != self.epoch {
                if theirs < self.epoch {
                    self.duplicate_of = Some(theirs);
                }
                self.drop_payload(DropReason::DuplicateId, key);
                return None;
            }
        }
        match e.body {
            Body::Sample(sample) => {
                self.merge(e.robot, sample);
                self.set.has_gap((e.robot, sample.epoch)).then_some(e.robot)
            }
            Body::Pose(pose) => {
                self.heard.push(Heard::Pose {
                    robot: e.robot,
                    pose,
                });
                (self.set.count((e.robot, pose.epoch)) < pose.samples).then_some(e.robot)
            }
            Body::SetChunk(samples) => {
                for (robot, sample) in samples {
                    self.merge(robot, sample);
                }
                None
            }
        }
    }

    /// Refuses to publish once this member is known to be a duplicate.
    /// Only a Zenoh member can learn that it is one.
    #[cfg(feature = "zenoh")]
    pub fn check_unique(&self) -> Result<(), LinkError> {
        match self.duplicate_of {
            Some(_) => Err(LinkError::DuplicateId(self.robot)),
            None => Ok(()),
        }
    }

    fn merge(&mut self, robot: RobotId, sample: Sample) {
        // A replaced sample is heard too: its cell is news.
        if self.set.insert(robot, sample) != Inserted::Known {
            self.heard.push(Heard::Sample { robot, sample });
        }
    }
}
