//! Any bytes a rogue peer could send, through the whole receive path: the
//! decoder, the validator and the merge into a member's sampled set. It
//! must never panic, and what it accepts must be valid.
#![no_main]

use auditrl_comms::message::{decode, Validator};
use auditrl_comms::{Body, FleetLink, LocalHub};
use libfuzzer_sys::fuzz_target;

fn validator() -> Validator {
    Validator {
        fleet: "fuzz".into(),
        rows: 9,
        cols: 7,
        max_payload: 4096,
    }
}

fuzz_target!(|data: &[u8]| {
    let v = validator();
    if let Ok(e) = decode(data, &v) {
        let ok = |s: &auditrl_comms::Sample| {
            s.cell.row < v.rows && s.cell.col < v.cols && (0.0..=1.0).contains(&s.score)
        };
        match &e.body {
            Body::Sample(s) => assert!(ok(s)),
            Body::Pose(p) => assert!(p.cell.row < v.rows && p.cell.col < v.cols),
            Body::SetChunk(c) => assert!(c.iter().all(|(_, s)| ok(s))),
        }
    }
    let hub = LocalHub::new(v);
    let mut member = hub.join(0).expect("join an empty hub");
    hub.inject(data);
    let _ = member.receive();
    let set = member.sampled_set();
    assert!(set.samples().all(|(_, s)| s.cell.row < 9 && s.cell.col < 7));
});
