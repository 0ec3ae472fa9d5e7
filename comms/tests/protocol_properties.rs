//! Properties of the fleet protocol that must hold for any input, checked
//! on many generated cases (seeded, so a failure names its case and
//! repeats):
//! - the sampled set converges: any order, duplication or partition of the
//!   same messages, hostile fields included (ties, -0.0, NaN, huge times,
//!   forged keys), gives identical sets and identical first samples;
//! - the receive path: generated envelopes (valid, near-valid and hostile)
//!   through decode and merge are each accepted or dropped for the reason
//!   they were built to trip, and the member's set holds exactly the
//!   accepted samples.

use auditrl_comms::message::{decode, encode, DEFAULT_MAX_PAYLOAD, MAX_SEQ, PROTOCOL_VERSION};
use auditrl_comms::{
    Body, DropReason, Envelope, FleetLink, LocalHub, Pose, RobotId, Sample, SampledSet, Validator,
};
use auditrl_env::Cell;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type Message = (RobotId, Sample);

/// A time a hostile or unlucky peer could send: ties, signed zero, NaN,
/// infinities and huge values among ordinary ones (the set orders them
/// totally; the decoder refuses the non-finite ones before it).
fn time(rng: &mut ChaCha8Rng) -> f64 {
    match rng.random_range(0..10) {
        0 => 0.0,
        1 => -0.0,
        2 => f64::NAN,
        3 => f64::INFINITY,
        4 => 1e300,
        5 => 5.0, // a tie with many others
        _ => rng.random_range(0..40) as f64 * 0.5,
    }
}

/// Samples of a few robots on a small map (so cells collide), with
/// hostile fields, and some forged under another sample's key.
fn messages(rng: &mut ChaCha8Rng) -> Vec<Message> {
    let n = rng.random_range(1..60);
    let mut out: Vec<Message> = Vec::with_capacity(n);
    for _ in 0..n {
        let forge = !out.is_empty() && rng.random_bool(0.15);
        let (robot, epoch, seq) = if forge {
            let (r, s) = out[rng.random_range(0..out.len())];
            (r, s.epoch, s.seq)
        } else {
            (
                rng.random_range(0..4),
                rng.random_range(0..2),
                rng.random_range(0..12),
            )
        };
        let sample = Sample {
            cell: Cell::new(rng.random_range(0..3), rng.random_range(0..3)),
            score: [0.0, 0.5, 1.0, rng.random::<f32>()][rng.random_range(0..4)],
            time: time(rng),
            epoch,
            seq,
        };
        out.push((robot, sample));
    }
    out
}

fn replica(messages: &[Message]) -> SampledSet {
    let mut set = SampledSet::new();
    for &(r, s) in messages {
        set.insert(r, s);
    }
    set
}

/// What two replicas must agree on, in a comparable form (f32/f64 by
/// their bits, so NaN compares).
fn view(set: &SampledSet) -> (Vec<String>, Vec<String>, u64, usize) {
    let show = |r: RobotId, s: &Sample| {
        format!(
            "{r} {} {} {:?} {} {:x} {:x}",
            s.epoch,
            s.seq,
            s.cell,
            s.score.to_bits(),
            s.time.to_bits(),
            s.score.to_bits()
        )
    };
    (
        set.samples().map(|(r, s)| show(r, s)).collect(),
        set.cells()
            .map(|(c, f)| format!("{c:?} <- {}", show(f.robot, &f.sample)))
            .collect(),
        set.digest(),
        set.duplicates(),
    )
}

#[test]
fn any_order_duplication_or_partition_of_the_same_messages_converges() {
    for case in 0..3000u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(case);
        let msgs = messages(&mut rng);
        let reference = view(&replica(&msgs));

        // Any order.
        let mut shuffled = msgs.clone();
        shuffled.shuffle(&mut rng);
        assert_eq!(view(&replica(&shuffled)), reference, "case {case}: order");

        // Duplication: every message one to three times, in any order.
        let mut doubled: Vec<Message> = msgs
            .iter()
            .flat_map(|&m| std::iter::repeat_n(m, rng.random_range(1..4)))
            .collect();
        doubled.shuffle(&mut rng);
        assert_eq!(view(&replica(&doubled)), reference, "case {case}: dup");

        // Partition: parts heard by different members, merged in any
        // order, a part possibly heard twice.
        let k = rng.random_range(1..5);
        let mut parts: Vec<Vec<Message>> = vec![Vec::new(); k];
        for &m in &msgs {
            parts[rng.random_range(0..k)].push(m);
        }
        let mut sets: Vec<SampledSet> = parts.iter().map(|p| replica(p)).collect();
        sets.push(sets[0].clone());
        sets.shuffle(&mut rng);
        let mut merged = SampledSet::new();
        for s in &sets {
            merged.merge(s);
        }
        assert_eq!(view(&merged), reference, "case {case}: partition");

        // The first sample of each cell is the earliest by the fleet's rule
        // among the samples the set kept.
        let set = replica(&msgs);
        for (cell, f) in set.cells() {
            let rule = |r: RobotId, s: &Sample| (s.time.to_bits() as i128, r, s.epoch, s.seq);
            let best = set
                .samples()
                .filter(|(_, s)| s.cell == *cell)
                .min_by(|a, b| {
                    a.1.time
                        .total_cmp(&b.1.time)
                        .then((a.0, a.1.epoch, a.1.seq).cmp(&(b.0, b.1.epoch, b.1.seq)))
                })
                .unwrap();
            assert_eq!(
                rule(f.robot, &f.sample),
                rule(best.0, best.1),
                "case {case}: first of {cell:?}"
            );
        }
        assert_eq!(set.duplicates(), set.sample_count() - set.len());
    }
}

const ROWS: u16 = 6;
const COLS: u16 = 5;

fn validator() -> Validator {
    Validator {
        fleet: "props".into(),
        rows: ROWS,
        cols: COLS,
        max_payload: DEFAULT_MAX_PAYLOAD,
    }
}

fn valid_sample(rng: &mut ChaCha8Rng) -> Sample {
    Sample {
        cell: Cell::new(rng.random_range(0..ROWS), rng.random_range(0..COLS)),
        score: rng.random(),
        time: rng.random_range(0.0..1e4),
        epoch: rng.random_range(0..3),
        seq: rng.random_range(0..=MAX_SEQ),
    }
}

fn envelope(robot: RobotId, body: Body) -> Envelope {
    Envelope {
        version: PROTOCOL_VERSION,
        fleet: "props".into(),
        robot,
        body,
    }
}

/// One generated payload and the verdict it was built for: `Ok` with the
/// samples it carries, or the reason it must be dropped (`None`: bytes
/// with no one verdict, such as a flipped bit, which must only not panic
/// and, if accepted, be valid).
struct Case {
    bytes: Vec<u8>,
    want: Option<Result<Vec<Message>, DropReason>>,
}

fn case(rng: &mut ChaCha8Rng) -> Case {
    let robot = rng.random_range(0..1000);
    let mut sample = valid_sample(rng);
    let encoded = |e: &Envelope| encode(e);
    let kind = rng.random_range(0..16);
    let (e, want) = match kind {
        0..=3 => (
            envelope(robot, Body::Sample(sample)),
            Ok(vec![(robot, sample)]),
        ),
        4 => {
            let chunk: Vec<Message> = (0..rng.random_range(0..64))
                .map(|_| (rng.random_range(0..1000), valid_sample(rng)))
                .collect();
            (envelope(robot, Body::SetChunk(chunk.clone())), Ok(chunk))
        }
        5 => {
            let pose = Pose {
                cell: sample.cell,
                x: 1.0,
                y: 2.0,
                yaw: 0.5,
                time: sample.time,
                epoch: 0,
                samples: rng.random_range(0..=MAX_SEQ + 1),
            };
            (envelope(robot, Body::Pose(pose)), Ok(Vec::new()))
        }
        // Near-valid: one field just past its limit.
        6 => {
            if rng.random_bool(0.5) {
                sample.cell.row = ROWS;
            } else {
                sample.cell.col = COLS + rng.random_range(0..100);
            }
            (
                envelope(robot, Body::Sample(sample)),
                Err(DropReason::CellOffMap),
            )
        }
        7 => {
            sample.score =
                [1.0 + f32::EPSILON, -f32::MIN_POSITIVE, f32::NAN][rng.random_range(0..3)];
            (
                envelope(robot, Body::Sample(sample)),
                Err(DropReason::BadScore),
            )
        }
        8 => {
            sample.time =
                [f64::NAN, f64::INFINITY, -1e-300, f64::NEG_INFINITY][rng.random_range(0..4)];
            (
                envelope(robot, Body::Sample(sample)),
                Err(DropReason::BadNumber),
            )
        }
        9 => {
            sample.seq = MAX_SEQ + 1 + rng.random_range(0..u64::MAX / 2);
            (
                envelope(robot, Body::Sample(sample)),
                Err(DropReason::BadSeq),
            )
        }
        10 => {
            // One bad sample poisons its whole chunk.
            let mut chunk: Vec<Message> = (0..rng.random_range(1..20))
                .map(|_| (robot, valid_sample(rng)))
                .collect();
            let i = rng.random_range(0..chunk.len());
            chunk[i].1.cell.row = ROWS;
            (
                envelope(robot, Body::SetChunk(chunk)),
                Err(DropReason::CellOffMap),
            )
        }
        11 => {
            let mut e = envelope(robot, Body::Sample(sample));
            e.fleet = ["prop", "props ", "Props", ""][rng.random_range(0..4)].into();
            (e, Err(DropReason::OtherFleet))
        }
        12 => {
            let mut e = envelope(robot, Body::Sample(sample));
            e.version = PROTOCOL_VERSION + rng.random_range(1..100);
            (e, Err(DropReason::UnknownVersion))
        }
        // Hostile bytes: truncated, bit-flipped, oversized, random.
        13 => {
            let bytes = encoded(&envelope(robot, Body::Sample(sample)));
            let cut = rng.random_range(0..bytes.len());
            return Case {
                bytes: bytes[..cut].to_vec(),
                want: Some(Err(DropReason::Malformed)),
            };
        }
        14 => {
            let mut bytes = encoded(&envelope(robot, Body::Sample(sample)));
            let i = rng.random_range(0..bytes.len());
            bytes[i] ^= 1 << rng.random_range(0..8);
            return Case { bytes, want: None };
        }
        _ => {
            let n = if rng.random_bool(0.1) {
                DEFAULT_MAX_PAYLOAD + 1
            } else {
                rng.random_range(0..200)
            };
            let mut bytes: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            // Most random bytes fail the version; give half a valid one so
            // the decoder's body paths are reached.
            if rng.random_bool(0.5) && !bytes.is_empty() {
                bytes[0] = PROTOCOL_VERSION as u8;
            }
            let want = (n > DEFAULT_MAX_PAYLOAD).then_some(Err(DropReason::Oversized));
            return Case { bytes, want };
        }
    };
    Case {
        bytes: encoded(&e),
        want: Some(want),
    }
}

fn is_valid(s: &Sample) -> bool {
    s.cell.row < ROWS
        && s.cell.col < COLS
        && (0.0..=1.0).contains(&s.score)
        && s.time.is_finite()
        && s.time >= 0.0
        && s.seq <= MAX_SEQ
}

#[test]
fn a_hundred_thousand_generated_envelopes_are_each_accepted_or_dropped_as_built() {
    let v = validator();
    let hub = LocalHub::new(v.clone());
    let mut member = hub.join(0).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut expected = SampledSet::new();
    let mut drops = std::collections::BTreeMap::<DropReason, u64>::new();
    let mut counted = [0u64; 3]; // valid, near-valid or hostile with a verdict, no verdict
    for i in 0..100_000 {
        let c = case(&mut rng);
        let got = decode(&c.bytes, &v);
        match (&c.want, &got) {
            (Some(Ok(samples)), Ok(e)) => {
                counted[0] += 1;
                let carried: Vec<Message> = match &e.body {
                    Body::Sample(s) => vec![(e.robot, *s)],
                    Body::SetChunk(c) => c.clone(),
                    Body::Pose(_) => Vec::new(),
                };
                assert_eq!(&carried, samples, "envelope {i}");
            }
            (Some(Err(reason)), Err(r)) => {
                counted[1] += 1;
                assert_eq!(r, reason, "envelope {i}");
            }
            (None, _) => counted[2] += 1,
            (want, got) => panic!(
                "envelope {i}: built for {:?}, decoded {got:?}",
                want.as_ref().map(|w| w.as_ref().map(|_| ()))
            ),
        }
        // What the member must end with: every accepted sample, and a
        // drop counted for every refusal.
        match &got {
            Ok(e) => match &e.body {
                Body::Sample(s) => {
                    assert!(is_valid(s), "envelope {i}: accepted {s:?}");
                    expected.insert(e.robot, *s);
                }
                Body::SetChunk(chunk) => {
                    for (r, s) in chunk {
                        assert!(is_valid(s), "envelope {i}: accepted {s:?}");
                        expected.insert(*r, *s);
                    }
                }
                Body::Pose(p) => assert!(p.cell.row < ROWS && p.cell.col < COLS),
            },
            Err(r) => *drops.entry(*r).or_default() += 1,
        }
        hub.inject(&c.bytes);
        if i % 1000 == 999 {
            let _ = member.receive();
        }
    }
    let _ = member.receive();
    assert_eq!(member.sampled_set(), expected);
    assert_eq!(member.drops(), drops);
    // Every kind of case was reached, and every refusal reason built for.
    assert!(counted.iter().all(|&n| n > 5_000), "{counted:?}");
    for r in [
        DropReason::Malformed,
        DropReason::Oversized,
        DropReason::UnknownVersion,
        DropReason::OtherFleet,
        DropReason::CellOffMap,
        DropReason::BadScore,
        DropReason::BadNumber,
        DropReason::BadSeq,
    ] {
        assert!(
            drops.get(&r).copied().unwrap_or(0) > 100,
            "{r:?}: {drops:?}"
        );
    }
}
