//! What the Zenoh tests share: a fleet's validator, peers on free
//! loopback ports, and waits on conditions (never fixed sleeps).
// Each test binary uses its own share of these.
#![allow(dead_code)]

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use auditrl_comms::message::{encode, DEFAULT_MAX_PAYLOAD, PROTOCOL_VERSION};
use auditrl_comms::zenoh_link::{free_port, loopback_endpoint};
use auditrl_comms::{
    Body, Envelope, FleetLink, RobotId, Sample, Validator, ZenohLink, ZenohOptions,
};
use auditrl_env::Cell;
use zenoh::Wait;

pub const T: Duration = Duration::from_secs(10);

pub fn validator(fleet: &str) -> Validator {
    Validator {
        fleet: fleet.into(),
        rows: 7,
        cols: 7,
        max_payload: DEFAULT_MAX_PAYLOAD,
    }
}

/// Peer options listening on `port` and connecting to `others`.
pub fn peer(port: u16, others: &[u16]) -> ZenohOptions {
    ZenohOptions {
        listen: vec![loopback_endpoint(port)],
        connect: others.iter().map(|&p| loopback_endpoint(p)).collect(),
        ..ZenohOptions::default()
    }
}

/// `n` members of `fleet`, each connected to all before it.
pub fn fleet(fleet: &str, n: u32) -> (Vec<ZenohLink>, Vec<u16>) {
    let ports: Vec<u16> = (0..n).map(|_| free_port().unwrap()).collect();
    let links: Vec<ZenohLink> = (0..n as usize)
        .map(|i| ZenohLink::open(i as u32, validator(fleet), &peer(ports[i], &ports[..i])).unwrap())
        .collect();
    let all: Vec<RobotId> = (0..n).collect();
    for l in &links {
        assert!(l.wait_for_members(&all, T), "members: {:?}", l.members());
    }
    (links, ports)
}

pub fn cell(k: u64) -> Cell {
    Cell::new((k % 7) as u16, ((k / 7) % 7) as u16)
}

/// `n` samples, published by the links in turn (sample k by link k mod
/// the fleet's size, at time k).
pub fn publish_round_robin(links: &mut [ZenohLink], n: u64, score: f32) {
    let size = links.len() as u64;
    for k in 0..n {
        links[(k % size) as usize]
            .publish_sample(cell(k), score, k as f64)
            .unwrap();
    }
}

pub fn wait_for_count(l: &ZenohLink, n: usize) -> bool {
    l.wait_until(T, |v| v.set.sample_count() >= n)
}

/// Waits until `session` has a link to each of `robots` (members of
/// `fleet`) and sees their liveliness tokens. A member declares its token
/// after its subscribers, on the same link, so from then on a put of the
/// session reaches every one of them: a condition, not a sleep.
pub fn wait_for_routes(session: &zenoh::Session, fleet: &str, robots: &[RobotId]) -> bool {
    let keys = auditrl_comms::FleetKeys::new(fleet);
    let end = Instant::now() + T;
    while Instant::now() < end {
        let info = session.info();
        let peers = info.peers_zid().wait().count() + info.routers_zid().wait().count();
        let seen: BTreeSet<RobotId> = session
            .liveliness()
            .get(keys.alives())
            .timeout(Duration::from_millis(500))
            .wait()
            .map(|replies| {
                replies
                    .iter()
                    .filter_map(|r| r.into_result().ok())
                    .filter_map(|s| keys.token_of(s.key_expr().as_str()).map(|t| t.0))
                    .collect()
            })
            .unwrap_or_default();
        if peers >= robots.len() && robots.iter().all(|r| seen.contains(r)) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// The payload of robot `robot`'s first sample (seq 0, time 0) of `cell`
/// in `epoch`, as a member (or a forger) puts it.
pub fn sample_payload(fleet: &str, robot: RobotId, cell: Cell, score: f32, epoch: u64) -> Vec<u8> {
    encode(&Envelope {
        version: PROTOCOL_VERSION,
        fleet: fleet.into(),
        robot,
        body: Body::Sample(Sample {
            cell,
            score,
            time: 0.0,
            epoch,
            seq: 0,
        }),
    })
}
