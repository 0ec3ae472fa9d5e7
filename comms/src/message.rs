//! Fleet messages (README, "The fleet protocol"): versioned serde
//! structures in postcard's compact encoding (varint integers, length-
//! prefixed strings, f32/f64 little-endian; a sample is about 30 bytes).
//!
//! Every payload is an [`Envelope`]: the protocol version first, so a peer
//! can refuse a version it does not know before reading further, then the
//! fleet name, the sender and the body. [`decode`] checks the size limit,
//! the version, the fleet and that a cell lies on the map; whatever fails is
//! reported with its [`DropReason`], so that the receiver can count it and
//! go on.

use auditrl_env::Cell;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The protocol version this build speaks.
pub const PROTOCOL_VERSION: u16 = 1;

/// Default size limit of one payload, bytes.
pub const DEFAULT_MAX_PAYLOAD: usize = 4096;

/// The largest sequence number (and sample count of a pose) accepted: far
/// above what a robot samples in one incarnation (a 1000 x 1000 map has 1 M
/// cells), low enough that `seq + 1` never overflows and a gap scan or a
/// repair it triggers stays bounded.
pub const MAX_SEQ: u64 = 1 << 24;

/// A robot's id within its fleet.
pub type RobotId = u32;

/// One sample taken by a robot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    pub cell: Cell,
    /// The audit score in [0, 1].
    pub score: f32,
    /// When it was taken, seconds on the sender's mission clock.
    pub time: f64,
    /// The sender's incarnation: a robot restarted under the same id starts
    /// a new epoch, so its new samples never collide with the old ones.
    pub epoch: u64,
    /// The sender's sequence number of this sample within its epoch (0, 1,
    /// 2, ... with no gaps), so that receivers can see a lost message.
    pub seq: u64,
}

/// A robot's pose: its cell and metric pose in the map frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub cell: Cell,
    pub x: f32,
    pub y: f32,
    pub yaw: f32,
    pub time: f64,
    /// The sender's epoch and how many samples it has published in it: a
    /// receiver that holds fewer has lost the last ones and asks for them.
    pub epoch: u64,
    pub samples: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Body {
    Sample(Sample),
    Pose(Pose),
    /// Part of a member's sampled set, in answer to a `set` query: (robot,
    /// sample) pairs, at most [`SET_CHUNK`] of them.
    SetChunk(Vec<(RobotId, Sample)>),
}

/// Most samples per `SetChunk` reply (fewer where the payload limit is
/// lower), so that a chunk stays below the default limit.
pub const SET_CHUNK: usize = 64;

/// Most entries of a set query's summary (one per robot incarnation the
/// asker holds samples of): far above a real fleet's, low enough that a
/// hostile query costs little.
pub const MAX_QUERY_SOURCES: usize = 4096;

/// A set query's payload: what the asker holds, per source (robot, epoch,
/// n: seqs 0..n held). Empty: the asker holds nothing (the whole set).
pub fn encode_held(prefixes: &[(RobotId, u64, u64)]) -> Vec<u8> {
    postcard::to_allocvec(prefixes).expect("a summary always serialises")
}

/// Reads a set query's payload, refusing one over the limits.
pub fn decode_held(bytes: &[u8]) -> Result<Vec<(RobotId, u64, u64)>, DropReason> {
    if bytes.is_empty() {
        return Ok(Vec::new());
    }
    // Each entry takes at least 3 bytes: cap the bytes before decoding.
    if bytes.len() > 3 * 10 * MAX_QUERY_SOURCES {
        return Err(DropReason::Oversized);
    }
    let held: Vec<(RobotId, u64, u64)> =
        postcard::from_bytes(bytes).map_err(|_| DropReason::Malformed)?;
    if held.len() > MAX_QUERY_SOURCES {
        return Err(DropReason::Oversized);
    }
    Ok(held)
}

/// What goes on the wire.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Envelope {
    pub version: u16,
    pub fleet: String,
    pub robot: RobotId,
    pub body: Body,
}

/// Why a payload was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Error)]
pub enum DropReason {
    #[error("payload over the size limit")]
    Oversized,
    #[error("payload does not decode")]
    Malformed,
    #[error("unknown protocol version")]
    UnknownVersion,
    #[error("message of another fleet")]
    OtherFleet,
    #[error("cell outside the map")]
    CellOffMap,
    #[error("score outside [0, 1] or not a number")]
    BadScore,
    #[error("time or pose not a finite number, or a negative time")]
    BadNumber,
    #[error("sequence number or sample count above the limit")]
    BadSeq,
    #[error("sender in the payload differs from the key expression")]
    KeyMismatch,
    #[error("key expression not of the fleet protocol")]
    BadKey,
    #[error("body of another kind than its key (a set chunk on a sample or pose key, ...)")]
    WrongKind,
    #[error("another session uses this member's robot id")]
    DuplicateId,
}

/// What a receiver checks a payload against.
#[derive(Debug, Clone)]
pub struct Validator {
    pub fleet: String,
    pub rows: u16,
    pub cols: u16,
    pub max_payload: usize,
}

pub fn encode(envelope: &Envelope) -> Vec<u8> {
    postcard::to_allocvec(envelope).expect("an envelope always serialises")
}

/// Decodes and checks a payload.
pub fn decode(bytes: &[u8], v: &Validator) -> Result<Envelope, DropReason> {
    if bytes.len() > v.max_payload {
        return Err(DropReason::Oversized);
    }
    // The version leads the envelope: read it alone first, so that a newer
    // layout is refused as a version, not as garbage.
    let (version, _) =
        postcard::take_from_bytes::<u16>(bytes).map_err(|_| DropReason::Malformed)?;
    if version != PROTOCOL_VERSION {
        return Err(DropReason::UnknownVersion);
    }
    let e: Envelope = postcard::from_bytes(bytes).map_err(|_| DropReason::Malformed)?;
    if e.fleet != v.fleet {
        return Err(DropReason::OtherFleet);
    }
    let time_ok = |t: f64| t.is_finite() && t >= 0.0;
    let check_sample = |s: &Sample| {
        if !(0.0..=1.0).contains(&s.score) {
            return Err(DropReason::BadScore);
        }
        // A non-finite time would make "the first sample of a cell" depend
        // on arrival order, and replicas would disagree.
        if !time_ok(s.time) {
            return Err(DropReason::BadNumber);
        }
        if s.seq > MAX_SEQ {
            return Err(DropReason::BadSeq);
        }
        v.check_cell(s.cell)
    };
    match &e.body {
        Body::Sample(s) => check_sample(s)?,
        Body::Pose(p) => {
            if !(time_ok(p.time) && [p.x, p.y, p.yaw].iter().all(|c| c.is_finite())) {
                return Err(DropReason::BadNumber);
            }
            if p.samples > MAX_SEQ + 1 {
                return Err(DropReason::BadSeq);
            }
            v.check_cell(p.cell)?
        }
        Body::SetChunk(samples) => {
            for (_, s) in samples {
                check_sample(s)?;
            }
        }
    }
    Ok(e)
}

impl Validator {
    fn check_cell(&self, cell: Cell) -> Result<(), DropReason> {
        if cell.row >= self.rows || cell.col >= self.cols {
            return Err(DropReason::CellOffMap);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn validator() -> Validator {
        Validator {
            fleet: "f1".into(),
            rows: 7,
            cols: 7,
            max_payload: DEFAULT_MAX_PAYLOAD,
        }
    }

    fn sample(cell: Cell, score: f32) -> Envelope {
        Envelope {
            version: PROTOCOL_VERSION,
            fleet: "f1".into(),
            robot: 3,
            body: Body::Sample(Sample {
                cell,
                score,
                time: 12.5,
                epoch: 1_765_000_000_000_000,
                seq: 7,
            }),
        }
    }

    #[test]
    fn round_trip_and_size() {
        let e = sample(Cell::new(2, 5), 0.4);
        let bytes = encode(&e);
        assert!(bytes.len() <= 40, "{} bytes", bytes.len());
        assert_eq!(decode(&bytes, &validator()), Ok(e));
    }

    #[test]
    fn non_finite_numbers_and_huge_sequence_numbers_are_dropped() {
        let v = validator();
        let with = |f: &dyn Fn(&mut Sample)| {
            let mut e = sample(Cell::new(1, 1), 0.5);
            if let Body::Sample(s) = &mut e.body {
                f(s);
            }
            decode(&encode(&e), &v)
        };
        for t in [f64::NAN, f64::INFINITY, -1.0] {
            assert_eq!(with(&|s| s.time = t), Err(DropReason::BadNumber), "{t}");
        }
        assert_eq!(with(&|s| s.seq = u64::MAX), Err(DropReason::BadSeq));
        assert_eq!(with(&|s| s.seq = MAX_SEQ + 1), Err(DropReason::BadSeq));
        assert!(with(&|s| s.seq = MAX_SEQ).is_ok());
        let pose = |f: &dyn Fn(&mut Pose)| {
            let mut p = Pose {
                cell: Cell::new(1, 1),
                x: 1.5,
                y: 5.5,
                yaw: 0.0,
                time: 3.0,
                epoch: 1,
                samples: 4,
            };
            f(&mut p);
            let e = Envelope {
                version: PROTOCOL_VERSION,
                fleet: "f1".into(),
                robot: 3,
                body: Body::Pose(p),
            };
            decode(&encode(&e), &v)
        };
        assert!(pose(&|_| ()).is_ok());
        assert_eq!(pose(&|p| p.x = f32::NAN), Err(DropReason::BadNumber));
        assert_eq!(pose(&|p| p.yaw = f32::INFINITY), Err(DropReason::BadNumber));
        assert_eq!(pose(&|p| p.time = f64::NAN), Err(DropReason::BadNumber));
        assert_eq!(pose(&|p| p.samples = u64::MAX), Err(DropReason::BadSeq));
    }

    #[test]
    fn every_bad_payload_is_dropped_with_its_reason() {
        let v = validator();
        assert_eq!(decode(&[0xff; 5000], &v), Err(DropReason::Oversized));
        assert_eq!(decode(&[], &v), Err(DropReason::Malformed));
        let mut bytes = encode(&sample(Cell::new(1, 1), 0.5));
        bytes.truncate(bytes.len() - 3);
        assert_eq!(decode(&bytes, &v), Err(DropReason::Malformed));
        let mut newer = sample(Cell::new(1, 1), 0.5);
        newer.version = 2;
        assert_eq!(decode(&encode(&newer), &v), Err(DropReason::UnknownVersion));
        let mut other = sample(Cell::new(1, 1), 0.5);
        other.fleet = "f2".into();
        assert_eq!(decode(&encode(&other), &v), Err(DropReason::OtherFleet));
        assert_eq!(
            decode(&encode(&sample(Cell::new(7, 0), 0.5)), &v),
            Err(DropReason::CellOffMap)
        );
        assert_eq!(
            decode(&encode(&sample(Cell::new(1, 1), f32::NAN)), &v),
            Err(DropReason::BadScore)
        );
        assert_eq!(
            decode(&encode(&sample(Cell::new(1, 1), 1.5)), &v),
            Err(DropReason::BadScore)
        );
        // Generated and hostile payloads, 100,000 of them through decode
        // and merge: comms/tests/protocol_properties.rs.
    }
}
