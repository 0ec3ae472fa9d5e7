//! The fleet protocol against real Zenoh sessions on loopback (no mocks).
//! Every test picks free ports and turns multicast scouting off, so tests
//! run in parallel without finding each other.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use auditrl_comms::message::{encode, DEFAULT_MAX_PAYLOAD, PROTOCOL_VERSION};
use auditrl_comms::zenoh_link::{free_port, loopback_endpoint};
use auditrl_comms::{
    Body, ClosedFleet, DropReason, Envelope, FleetLink, Heard, RobotId, Sample, SampledSet,
    ZenohLink, ZenohMode, ZenohOptions,
};
use auditrl_env::Cell;
use zenoh::Wait;

mod common;
use common::*;

/// A closed fleet's `user:password` dictionary with `lines`, in a scratch
/// directory of its own (returned, to remove after the test).
fn dictionary_file(name: &str, lines: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let dir = std::env::temp_dir().join(format!("auditrl-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let dictionary = dir.join("fleet.users");
    std::fs::write(&dictionary, lines).unwrap();
    (dir, dictionary)
}

/// A raw Zenoh session (not a fleet member) connected to `port`.
fn raw_session(port: u16, options: Option<ZenohOptions>) -> zenoh::Result<zenoh::Session> {
    let mut o = options.unwrap_or_default();
    o.connect = vec![loopback_endpoint(port)];
    o.listen = vec![loopback_endpoint(free_port().unwrap())];
    let config = o
        .config(&[auditrl_comms::FleetKeys::new("unused").all()])
        .map_err(|e| e.to_string())?;
    zenoh::open(config).wait()
}

#[test]
fn eight_members_share_every_sample_and_converge() {
    let (mut links, _) = fleet("share", 8);
    for k in 0..25u64 {
        for (r, l) in links.iter_mut().enumerate() {
            l.publish_sample(cell(k + r as u64), 0.3, k as f64).unwrap();
        }
    }
    for l in &links {
        assert!(wait_for_count(l, 200), "{}", l.sampled_set().sample_count());
    }
    let reference = links[0].sampled_set();
    for l in &links[1..] {
        assert_eq!(l.sampled_set(), reference);
    }
    // What a member hears is what the others sent, never itself.
    for (r, l) in links.iter_mut().enumerate() {
        let heard = l.receive();
        assert_eq!(heard.len(), 175);
        assert!(heard
            .iter()
            .all(|h| matches!(h, Heard::Sample { robot, .. } if *robot != r as u32)));
        assert!(l.drops().is_empty());
    }
}

#[test]
fn leave_is_seen_and_a_late_joiner_recovers_the_whole_set() {
    let (mut links, ports) = fleet("late", 2);
    publish_round_robin(&mut links, 40, 0.8);
    assert!(wait_for_count(&links[0], 40) && wait_for_count(&links[1], 40));
    let reference = links[0].sampled_set();

    let gone = links.pop().unwrap();
    let t0 = Instant::now();
    drop(gone);
    assert!(links[0].wait_for_members(&[0], T));
    eprintln!("leave seen after {:?}", t0.elapsed());

    // Robot 1 comes back under the same id: it gets the fleet's set back,
    // its own old samples included, and publishes in a new epoch.
    let mut back = ZenohLink::open(
        1,
        validator("late"),
        &peer(free_port().unwrap(), &ports[..1]),
    )
    .unwrap();
    assert!(back.wait_for_members(&[0, 1], T));
    assert!(wait_for_count(&back, 40));
    assert_eq!(back.sampled_set(), reference);
    let s = back.publish_sample(cell(3), 0.1, 99.0).unwrap();
    assert_eq!(s.seq, 0);
    assert!(s.epoch > reference.last_epoch(1).unwrap());
    assert!(wait_for_count(&links[0], 41));
    // A third member joining late gets everything too.
    let third = ZenohLink::open(
        2,
        validator("late"),
        &peer(free_port().unwrap(), &ports[..1]),
    )
    .unwrap();
    assert!(wait_for_count(&third, 41));
    assert_eq!(third.sampled_set(), links[0].sampled_set());
}

#[test]
fn a_member_rejoining_with_its_set_is_sent_only_what_it_missed() {
    // Robot 2 leaves holding 200 samples, misses 10, and rejoins with its
    // set: its set queries say what it holds, so the two members answer
    // with the 10 (one chunk), not 2 x 210 samples (8 chunks).
    let (mut links, ports) = fleet("rejoin", 3);
    publish_round_robin(&mut links, 200, 0.5);
    for l in &links {
        assert!(wait_for_count(l, 200));
    }
    let away = links.pop().unwrap();
    let kept = away.sampled_set();
    drop(away);
    for l in &links {
        assert!(l.wait_for_members(&[0, 1], T));
    }
    for k in 0..10u64 {
        links[0].publish_sample(cell(k), 0.5, 300.0).unwrap();
    }
    assert!(wait_for_count(&links[1], 210));
    let sent = |links: &[ZenohLink]| links.iter().map(|l| l.traffic().messages).sum::<u64>();
    let before = sent(&links);
    let back = ZenohLink::open_holding(
        2,
        validator("rejoin"),
        &peer(free_port().unwrap(), &ports[..2]),
        kept,
    )
    .unwrap();
    assert!(back.wait_for_members(&[0, 1, 2], T));
    assert!(back.wait_until(T, |v| v.set.sample_count() >= 210 && v.syncing == 0));
    assert_eq!(back.sampled_set(), links[0].sampled_set());
    let replies = sent(&links) - before;
    assert!(replies <= 2, "{replies} set replies for 10 missed samples");

    // A query whose summary does not decode is dropped and counted, and
    // gets no answer.
    let rogue = raw_session(ports[0], None).unwrap();
    assert!(wait_for_routes(&rogue, "rejoin", &[0]));
    let answers = rogue
        .get("auditrl/rejoin/set/0")
        .payload(vec![0xff; 64])
        .timeout(Duration::from_secs(2))
        .wait()
        .unwrap();
    assert!(answers.recv().is_err(), "a malformed query got an answer");
    assert_eq!(links[0].drops().get(&DropReason::Malformed), Some(&1));
}

#[test]
fn lost_samples_are_recovered_from_the_sender() {
    let (mut links, _) = fleet("lossy", 2);
    // Three samples are lost, then one arrives: a gap.
    links[1].lose_next_samples(3);
    for k in 0..4u64 {
        links[1].publish_sample(cell(k), 0.5, k as f64).unwrap();
    }
    assert!(wait_for_count(&links[0], 4));
    // The last two are lost: only the pose's count reveals them.
    links[1].lose_next_samples(2);
    for k in 4..6u64 {
        links[1].publish_sample(cell(k), 0.5, k as f64).unwrap();
    }
    links[1]
        .publish_pose(cell(5), [1.0, 2.0, 0.0], 6.0)
        .unwrap();
    assert!(wait_for_count(&links[0], 6));
    assert_eq!(links[0].sampled_set(), links[1].sampled_set());
    assert!(links[0].sampled_set().gaps().is_empty());
}

#[test]
fn burst_of_10000_samples_from_4_robots_leaves_identical_sets() {
    let (links, _) = fleet("burst", 4);
    let handles: Vec<_> = links
        .into_iter()
        .map(|mut l| {
            std::thread::spawn(move || {
                for k in 0..2500u64 {
                    l.publish_sample(cell(k * 3 + l.robot() as u64), 0.5, k as f64)
                        .unwrap();
                }
                l
            })
        })
        .collect();
    let links: Vec<ZenohLink> = handles.into_iter().map(|h| h.join().unwrap()).collect();
    for l in &links {
        assert!(
            l.wait_until(Duration::from_secs(60), |v| v.set.sample_count() == 10_000),
            "robot {} holds {}",
            l.robot(),
            l.sampled_set().sample_count()
        );
    }
    let reference = links[0].sampled_set();
    assert_eq!(reference.len(), 49);
    for l in &links[1..] {
        assert_eq!(l.sampled_set(), reference);
    }
}

#[test]
fn other_fleets_and_garbage_are_ignored_and_counted() {
    let (mut links, ports) = fleet("mine", 2);
    // A member of another fleet on the same network: its keys differ, so
    // nothing of it reaches us.
    let mut stranger =
        ZenohLink::open(0, validator("theirs"), &peer(free_port().unwrap(), &ports)).unwrap();
    stranger.publish_sample(cell(1), 0.9, 0.0).unwrap();

    // A rogue session writes straight onto our keys.
    let rogue = raw_session(ports[0], None).unwrap();
    let put = |key: &str, bytes: Vec<u8>| rogue.put(key, bytes).wait().unwrap();
    let sample = |fleet: &str, robot: RobotId, cell: Cell, score: f32| {
        sample_payload(fleet, robot, cell, score, 0)
    };
    assert!(
        wait_for_routes(&rogue, "mine", &[0, 1]),
        "the rogue's puts can reach both members"
    );
    put("auditrl/mine/sample/9", b"\x01\x00 not postcard".to_vec());
    put("auditrl/mine/sample/9", vec![0; DEFAULT_MAX_PAYLOAD + 1]);
    put("auditrl/mine/sample/9", sample("theirs", 9, cell(1), 0.5));
    put(
        "auditrl/mine/sample/9",
        sample("mine", 9, Cell::new(7, 0), 0.5),
    );
    put("auditrl/mine/sample/9", sample("mine", 9, cell(1), 2.0));
    // A sample of robot 9 with one field made hostile.
    let hostile = |edit: &dyn Fn(&mut Sample)| {
        let mut s = Sample {
            cell: cell(1),
            score: 0.5,
            time: 0.0,
            epoch: 0,
            seq: 0,
        };
        edit(&mut s);
        encode(&Envelope {
            version: PROTOCOL_VERSION,
            fleet: "mine".into(),
            robot: 9,
            body: Body::Sample(s),
        })
    };
    put("auditrl/mine/sample/9", hostile(&|s| s.time = f64::NAN));
    put("auditrl/mine/sample/9", hostile(&|s| s.seq = u64::MAX));
    // A set chunk is an answer to a query, never a live sample.
    let chunk = encode(&Envelope {
        version: PROTOCOL_VERSION,
        fleet: "mine".into(),
        robot: 9,
        body: Body::SetChunk(vec![(
            9,
            Sample {
                cell: cell(1),
                score: 0.5,
                time: 0.0,
                epoch: 0,
                seq: 0,
            },
        )]),
    });
    put("auditrl/mine/sample/9", chunk);
    put("auditrl/mine/sample/9", sample("mine", 1, cell(1), 0.5));
    put("auditrl/mine/sample/robot", sample("mine", 9, cell(1), 0.5));
    let v = Envelope {
        version: PROTOCOL_VERSION + 1,
        fleet: "mine".into(),
        robot: 9,
        body: Body::SetChunk(vec![]),
    };
    put("auditrl/mine/pose/9", encode(&v));
    for l in &links {
        assert!(
            l.wait_until(T, |v| v.drops.values().sum::<u64>() >= 11),
            "robot {} drops: {:?}",
            l.robot(),
            l.drops()
        );
    }
    // Members go on working.
    links[0].publish_sample(cell(2), 0.4, 1.0).unwrap();
    assert!(wait_for_count(&links[1], 1));
    for l in links.iter_mut() {
        let d = l.drops();
        let expect = [
            (DropReason::Malformed, 1),
            (DropReason::Oversized, 1),
            (DropReason::OtherFleet, 1),
            (DropReason::CellOffMap, 1),
            (DropReason::BadScore, 1),
            (DropReason::BadNumber, 1),
            (DropReason::BadSeq, 1),
            (DropReason::KeyMismatch, 1),
            (DropReason::BadKey, 1),
            (DropReason::UnknownVersion, 1),
            (DropReason::WrongKind, 1),
        ];
        assert_eq!(d, expect.into_iter().collect(), "robot {}", l.robot());
        assert!(l.sampled_set().samples().all(|(r, _)| r == 0));
    }
    assert!(stranger.receive().is_empty());
}

#[test]
fn clients_reach_each_other_through_a_router() {
    // The router is a session in router mode (the engine of `zenohd`); here
    // a fleet member too, as `auditrl agent --mode router` would be.
    let router_port = free_port().unwrap();
    let router = ZenohOptions {
        mode: Some(ZenohMode::Router),
        listen: vec![loopback_endpoint(router_port)],
        ..ZenohOptions::default()
    };
    let router = ZenohLink::open(99, validator("routed"), &router).unwrap();
    let client = ZenohOptions {
        mode: Some(ZenohMode::Client),
        connect: vec![loopback_endpoint(router_port)],
        ..ZenohOptions::default()
    };
    let mut links: Vec<ZenohLink> = (0..3)
        .map(|r| ZenohLink::open(r, validator("routed"), &client).unwrap())
        .collect();
    for l in links.iter().chain([&router]) {
        assert!(l.wait_for_members(&[0, 1, 2, 99], T), "{:?}", l.members());
    }
    publish_round_robin(&mut links, 30, 0.6);
    for l in links.iter().chain([&router]) {
        assert!(wait_for_count(l, 30));
    }
    let reference = links[0].sampled_set();
    assert!(links.iter().all(|l| l.sampled_set() == reference));
    assert_eq!(router.sampled_set(), reference);
}

#[test]
fn a_closed_fleet_keeps_outsiders_out() {
    let (dir, dictionary) = dictionary_file("closed", "robot:s3cret\n");
    let closed = ClosedFleet {
        user: "robot".into(),
        password: "s3cret".into(),
        dictionary_file: dictionary.clone(),
    };
    let ports = [free_port().unwrap(), free_port().unwrap()];
    let member = |i: usize| ZenohOptions {
        closed: Some(closed.clone()),
        ..peer(ports[i], &ports[..i])
    };
    let mut links: Vec<ZenohLink> = (0..2)
        .map(|i| ZenohLink::open(i as u32, validator("closed"), &member(i)).unwrap())
        .collect();
    for l in &links {
        assert!(l.wait_for_members(&[0, 1], T));
    }

    // An outsider without the credentials: its links are refused, so its
    // puts and its would-be membership reach nobody.
    let outsider = raw_session(ports[0], None).unwrap();
    // One with a wrong password is refused too.
    let wrong = ClosedFleet {
        password: "guess".into(),
        ..closed.clone()
    };
    let guesser = raw_session(
        ports[1],
        Some(ZenohOptions {
            closed: Some(wrong),
            ..ZenohOptions::default()
        }),
    )
    .unwrap();
    let forged = sample_payload("closed", 7, cell(4), 1.0, 0);
    // `zenoh::open` returns after its connect attempt, which the members
    // refused: neither session has a link (asserted below), so nothing it
    // puts can reach a member, now or later.
    for s in [&outsider, &guesser] {
        s.put("auditrl/closed/sample/7", forged.clone())
            .wait()
            .unwrap();
        let _token = s
            .liveliness()
            .declare_token("auditrl/closed/alive/7/1")
            .wait();
    }
    assert!(outsider.info().peers_zid().wait().next().is_none());
    assert!(guesser.info().peers_zid().wait().next().is_none());

    // Members go on working, and never saw robot 7.
    links[1].publish_sample(cell(5), 0.2, 1.0).unwrap();
    assert!(wait_for_count(&links[0], 1));
    for l in links.iter_mut() {
        let set: SampledSet = l.sampled_set();
        assert_eq!(set.sample_count(), 1);
        assert!(set.samples().all(|(r, _)| r == 1));
        assert_eq!(l.members(), vec![0, 1]);
    }
    let members: BTreeSet<_> = links[0].members().into_iter().collect();
    assert!(!members.contains(&7));

    // A session with the credentials (and no access control of its own)
    // gets in, but the members' access-control list lets only the fleet's
    // keys through.
    let mut config = peer(free_port().unwrap(), &ports[..1])
        .config(&[auditrl_comms::FleetKeys::new("closed").all()])
        .unwrap();
    config
        .insert_json5(
            "transport/auth/usrpwd",
            r#"{ user: "robot", password: "s3cret" }"#,
        )
        .unwrap();
    let insider = zenoh::open(config).wait().unwrap();
    let elsewhere = links[0]
        .session()
        .declare_subscriber("elsewhere/**")
        .wait()
        .unwrap();
    assert!(wait_for_routes(&insider, "closed", &[0]));
    insider.put("elsewhere/x", vec![1u8]).wait().unwrap();
    insider
        .put("auditrl/closed/sample/7", forged.clone())
        .wait()
        .unwrap();
    assert!(wait_for_count(&links[0], 2), "the fleet's key goes through");
    // Both puts went down one link in order, and one task hands a link's
    // messages to the subscribers in order: had the first got through, it
    // would be queued by now.
    assert!(elsewhere.try_recv().unwrap().is_none(), "other keys do not");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn through_a_closed_router_each_robot_writes_only_its_own_keys() {
    // The dictionary binds user `idf/R` to robot R of fleet idf. The router
    // accepts every client's link, so it knows who is on each, and lets a
    // robot's user put, reply and declare tokens only on that robot's keys.
    let (dir, dictionary) =
        dictionary_file("identity", "idf/0:p0\nidf/1:p1\nidf/7:p7\nidf/99:p99\n");
    let closed = |user: &str, password: &str| ClosedFleet {
        user: user.into(),
        password: password.into(),
        dictionary_file: dictionary.clone(),
    };
    let port = free_port().unwrap();
    let router = ZenohOptions {
        mode: Some(ZenohMode::Router),
        listen: vec![loopback_endpoint(port)],
        closed: Some(closed("idf/99", "p99")),
        ..ZenohOptions::default()
    };
    let router = ZenohLink::open(99, validator("idf"), &router).unwrap();
    let client = |r: RobotId| ZenohOptions {
        mode: Some(ZenohMode::Client),
        connect: vec![loopback_endpoint(port)],
        closed: Some(closed(&format!("idf/{r}"), &format!("p{r}"))),
        ..ZenohOptions::default()
    };
    let links: Vec<ZenohLink> = (0..2)
        .map(|r| ZenohLink::open(r, validator("idf"), &client(r)).unwrap())
        .collect();
    for l in links.iter().chain([&router]) {
        assert!(l.wait_for_members(&[0, 1, 99], T), "{:?}", l.members());
    }
    // Credentials bound to robot 1 cannot open robot 2.
    let e = ZenohLink::open(2, validator("idf"), &client(1))
        .err()
        .unwrap();
    assert!(e.to_string().contains("robot 1 of fleet idf"), "{e}");

    // Robot 7's user (a member with credentials, no access control of its
    // own) forges a sample of robot 1 and robot 5's token, then puts one
    // of its own.
    let mut config = ZenohOptions {
        mode: Some(ZenohMode::Client),
        connect: vec![loopback_endpoint(port)],
        ..ZenohOptions::default()
    }
    .config(&[auditrl_comms::FleetKeys::new("idf").all()])
    .unwrap();
    config
        .insert_json5(
            "transport/auth/usrpwd",
            r#"{ user: "idf/7", password: "p7" }"#,
        )
        .unwrap();
    let insider = zenoh::open(config).wait().unwrap();
    assert!(wait_for_routes(&insider, "idf", &[99]));
    let sample = |robot: RobotId, cell: Cell| sample_payload("idf", robot, cell, 1.0, 1);
    let _forged_token = insider
        .liveliness()
        .declare_token("auditrl/idf/alive/5")
        .wait();
    insider
        .put("auditrl/idf/sample/1", sample(1, cell(4)))
        .wait()
        .unwrap();
    insider
        .put("auditrl/idf/sample/7", sample(7, cell(5)))
        .wait()
        .unwrap();
    // Its own key goes through; what came before it on the same link, in
    // order, would have too had the router let it.
    for l in links.iter().chain([&router]) {
        assert!(wait_for_count(l, 1), "robot {}", l.robot());
        let set = l.sampled_set();
        assert!(
            set.samples().all(|(r, _)| r == 7),
            "robot {}: {set:?}",
            l.robot()
        );
        assert!(
            !l.members().contains(&5),
            "robot {}: {:?}",
            l.robot(),
            l.members()
        );
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn the_robot_link_drops_oversized_payloads_and_bounds_its_inbox() {
    use auditrl_comms::robot_link::{RobotLink, INBOX_CAPACITY, MAX_RECEIVED_PAYLOAD};
    let (a, b) = (free_port().unwrap(), free_port().unwrap());
    let key = "auditrl-robot/flood/status".to_string();
    let reader = RobotLink::open(&peer(a, &[]), std::slice::from_ref(&key), &[], &[]).unwrap();
    let writer = RobotLink::open(&peer(b, &[a]), &[], std::slice::from_ref(&key), &[]).unwrap();
    assert!(writer.wait_for_reader(&key, T), "the reader subscribed");
    // One oversized payload, then a flood nobody reads.
    writer.put(&key, vec![7; MAX_RECEIVED_PAYLOAD + 1]).unwrap();
    let flood = INBOX_CAPACITY + 500;
    for i in 0..flood {
        writer.put(&key, (i as u32).to_le_bytes().to_vec()).unwrap();
    }
    let end = Instant::now() + T;
    while reader.dropped().1 == 0 && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(5));
    }
    // Let the rest of the flood land before reading: the inbox is full
    // and nobody reads, so every arrival is a drop, and half a second
    // without a new drop means none is still on its way. (Reading while
    // it lands would count arrivals after the first reads: 1471 once.)
    let mut last = (reader.dropped().1, Instant::now());
    while last.1.elapsed() < Duration::from_millis(500) && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(20));
        let now = reader.dropped().1;
        if now != last.0 {
            last = (now, Instant::now());
        }
    }
    let (oversized, overflow) = reader.dropped();
    assert_eq!(oversized, 1, "the oversized payload is dropped and counted");
    assert!(overflow >= 1, "a full inbox drops and counts");
    // What was queued is at most the capacity, and in order.
    let mut got = 0usize;
    while let Some(r) = reader.recv_timeout(Duration::from_millis(200)).unwrap() {
        assert!(r.payload.len() <= MAX_RECEIVED_PAYLOAD);
        got += 1;
    }
    assert!(got <= INBOX_CAPACITY, "{got} queued");
    // (Zenoh itself may drop under congestion, so not every put need be
    // either queued or counted.)
    assert!(got as u64 + reader.dropped().1 <= flood as u64);
}

#[test]
fn poses_that_announce_samples_never_sent_cannot_flood_set_queries() {
    // A rogue session repeats robot 1's pose announcing 1000 samples (it
    // holds one): every such pose asks robot 1 for its set. Queries to one
    // robot are at least MIN_REPAIR_INTERVAL apart, so a flood of 40 poses
    // over about 0.4 s costs a handful of set queries, not 40.
    let (mut links, ports) = fleet("amp", 2);
    links[1].publish_sample(cell(3), 0.5, 0.0).unwrap();
    assert!(wait_for_count(&links[0], 1));
    let rogue = raw_session(ports[0], None).unwrap();
    let pose = encode(&Envelope {
        version: PROTOCOL_VERSION,
        fleet: "amp".into(),
        robot: 1,
        body: Body::Pose(auditrl_comms::Pose {
            cell: cell(3),
            x: 0.5,
            y: 0.5,
            yaw: 0.0,
            time: 1.0,
            epoch: 0,
            samples: 1000,
        }),
    });
    // The rogue's puts reach robot 0 once its subscription matches.
    let publisher = rogue
        .declare_publisher("auditrl/amp/pose/1")
        .wait()
        .unwrap();
    let end = Instant::now() + T;
    while !publisher.matching_status().wait().unwrap().matching() && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(5));
    }
    let before = links[1].traffic().queries_answered;
    let started = Instant::now();
    for _ in 0..40 {
        publisher.put(pose.clone()).wait().unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    // Let the queued repairs drain.
    assert!(links[0].wait_until(T, |v| v.syncing == 0));
    std::thread::sleep(auditrl_comms::zenoh_link::MIN_REPAIR_INTERVAL * 2);
    assert!(links[0].wait_until(T, |v| v.syncing == 0));
    let queries = links[1].traffic().queries_answered - before;
    let allowed = 2 + (started.elapsed().as_millis() / 250) as u64;
    assert!(
        queries <= allowed,
        "{queries} set queries for 40 poses in {:?} (allowed {allowed})",
        started.elapsed()
    );
    assert!(queries >= 1, "the announced loss was asked about");
}

#[test]
fn a_second_session_with_a_robots_id_is_refused_and_reported() {
    // Robot 0 and 1 form a fleet; a second robot 0 starts later. Tokens
    // are per incarnation, so both robot 0s see two live tokens for id 0
    // before either publishes anything: the later one is refused (its
    // publishes fail with DuplicateId) and the first counts the intruder.
    // Neither merges the other's samples as its own; robot 0 stays a member.
    let (mut links, ports) = fleet("dup", 2);
    let before: Vec<u64> = links.iter().map(|l| l.traffic().messages).collect();
    let mut second =
        ZenohLink::open(0, validator("dup"), &peer(free_port().unwrap(), &ports)).unwrap();
    assert!(
        second.wait_until(T, |v| v.duplicate),
        "the later robot 0 knows"
    );
    assert!(
        links[0].wait_until(T, |v| v.drops.get(&DropReason::DuplicateId) == Some(&1)),
        "the first robot 0 counts the duplicate: {:?}",
        links[0].drops()
    );
    let after: Vec<u64> = links.iter().map(|l| l.traffic().messages).collect();
    assert_eq!(before, after, "detected before anyone published");
    assert!(links[0].check_unique().is_ok());
    assert!(matches!(
        second.check_unique(),
        Err(auditrl_comms::LinkError::DuplicateId(0))
    ));
    assert!(matches!(
        second.publish_sample(cell(3), 0.5, 2.0),
        Err(auditrl_comms::LinkError::DuplicateId(0))
    ));
    // The duplicate leaving does not make robot 0 leave.
    drop(second);
    links[0].publish_sample(cell(4), 0.5, 2.0).unwrap();
    assert!(wait_for_count(&links[1], 1));
    assert_eq!(links[1].members(), vec![0, 1]);
}
