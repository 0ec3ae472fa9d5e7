//! Fleets closed by mutual TLS, against real Zenoh sessions on loopback:
//! every link presents a certificate of the fleet's authority, so both of
//! its ends know who is on it, and every member lets each robot write only
//! its own keys, in a peer mesh as through a router.
//!
//! The file has its own `main` instead of `#[test]` functions: the links'
//! reads and writes go on one thread (`fleet_tls::SERIAL_LINK_IO`, as in
//! `auditrl agent`) only when that is set before the first Zenoh session,
//! which tests started on threads at once cannot ensure.

use std::path::{Path, PathBuf};

use auditrl_comms::fleet_tls::{issue, link_io_is_serial, serialize_link_io, FleetTls};
use auditrl_comms::zenoh_link::{free_port, loopback_tls_endpoint};
use auditrl_comms::{FleetKeys, FleetLink, RobotId, ZenohLink, ZenohMode, ZenohOptions};
use zenoh::Wait;

mod common;
use common::*;

/// A fleet TLS directory of `fleet` for `members`, in a scratch directory.
fn certificates(name: &str, fleet: &str, members: &[&str]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("auditrl-tls-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let members: Vec<String> = members.iter().map(|m| m.to_string()).collect();
    issue(&dir, fleet, &members, 2).unwrap();
    dir
}

/// Member `name` of the fleet in `dir`, listening on `port`, connecting to
/// `others`.
fn member(dir: &Path, name: &str, port: Option<u16>, others: &[u16]) -> ZenohOptions {
    ZenohOptions {
        listen: port.map(loopback_tls_endpoint).into_iter().collect(),
        connect: others.iter().map(|&p| loopback_tls_endpoint(p)).collect(),
        tls: Some(FleetTls::in_dir(dir, name)),
        ..ZenohOptions::default()
    }
}

/// A session of robot `insider`'s certificate with no list of its own
/// (a member gone rogue) forges robot 1's sample and robot 5's token on
/// `options`'s links, then puts a sample of its own: `links` get its own
/// sample alone and never see robot 5. What it forged went first down the
/// same links, in order, so had it been let through it would be there.
fn forgeries_reach_no_one(
    fleet: &str,
    options: ZenohOptions,
    insider: RobotId,
    links: &[ZenohLink],
) {
    let keys = FleetKeys::new(fleet);
    let rogue = zenoh::open(options.config(&[keys.all()]).unwrap())
        .wait()
        .unwrap();
    let robots: Vec<RobotId> = links.iter().map(|l| l.robot()).collect();
    let routes = if options.mode == Some(ZenohMode::Client) {
        &robots[..0]
    } else {
        &robots[..]
    };
    assert!(wait_for_routes(&rogue, fleet, routes));
    let _forged_token = rogue.liveliness().declare_token(keys.alive(5, 1)).wait();
    rogue
        .put(keys.sample(1), sample_payload(fleet, 1, cell(4), 1.0, 1))
        .wait()
        .unwrap();
    rogue
        .put(
            keys.sample(insider),
            sample_payload(fleet, insider, cell(5), 1.0, 1),
        )
        .wait()
        .unwrap();
    for l in links {
        let own =
            |v: &auditrl_comms::zenoh_link::MemberView| v.set.samples().any(|(r, _)| r == insider);
        assert!(l.wait_until(T, own), "robot {}", l.robot());
        let set = l.sampled_set();
        let forged = set.samples().any(|(r, s)| r == 1 && s.cell == cell(4));
        assert!(!forged, "robot {}: {set:?}", l.robot());
        assert!(
            !l.members().contains(&5),
            "robot {}: {:?}",
            l.robot(),
            l.members()
        );
    }
}

fn in_a_tls_peer_mesh_each_robot_writes_only_its_own_keys() {
    let dir = certificates("mesh", "mesh", &["0", "1", "7"]);
    let ports = [free_port().unwrap(), free_port().unwrap()];
    let links: Vec<ZenohLink> = (0..2)
        .map(|i| {
            let options = member(&dir, &i.to_string(), Some(ports[i]), &ports[..i]);
            ZenohLink::open(i as RobotId, validator("mesh"), &options).unwrap()
        })
        .collect();
    for l in &links {
        assert!(l.wait_for_members(&[0, 1], T), "{:?}", l.members());
    }
    // Robot 1's certificate cannot open robot 2; a plain link is refused.
    let e = ZenohLink::open(2, validator("mesh"), &member(&dir, "1", None, &ports))
        .err()
        .unwrap();
    assert!(e.to_string().contains("mesh/1 cannot open robot 2"), "{e}");
    let mut plain = member(&dir, "7", None, &ports);
    plain.connect.push(format!("tcp/127.0.0.1:{}", ports[0]));
    let e = ZenohLink::open(7, validator("mesh"), &plain).err().unwrap();
    assert!(e.to_string().contains("tcp/127.0.0.1"), "{e}");

    // A certificate of another authority gets no link.
    let other = certificates("mesh-other", "mesh", &["7"]);
    let outsider = zenoh::open(
        member(&other, "7", Some(free_port().unwrap()), &ports)
            .config(&[FleetKeys::new("mesh").all()])
            .unwrap(),
    )
    .wait()
    .unwrap();
    assert!(outsider.info().peers_zid().wait().next().is_none());

    let rogue = member(&dir, "7", Some(free_port().unwrap()), &ports);
    forgeries_reach_no_one("mesh", rogue, 7, &links);
    for d in [dir, other] {
        let _ = std::fs::remove_dir_all(d);
    }
}

fn through_a_tls_router_clients_hear_every_robot_and_forgeries_stop_there() {
    let dir = certificates("router", "rtr", &["0", "1", "7", "router"]);
    let port = free_port().unwrap();
    let router = ZenohOptions {
        mode: Some(ZenohMode::Router),
        ..member(&dir, "router", Some(port), &[])
    };
    let router = ZenohLink::open(99, validator("rtr"), &router).unwrap();
    let client = |name: &str| ZenohOptions {
        mode: Some(ZenohMode::Client),
        ..member(&dir, name, None, &[port])
    };
    let mut links: Vec<ZenohLink> = (0..2)
        .map(|r| ZenohLink::open(r, validator("rtr"), &client(&r.to_string())).unwrap())
        .collect();
    for l in links.iter().chain([&router]) {
        assert!(l.wait_for_members(&[0, 1, 99], T), "{:?}", l.members());
    }
    // A client hears another's sample through the router, whose name its
    // own list trusts to relay.
    links[0].publish_sample(cell(1), 0.5, 0.0).unwrap();
    assert!(wait_for_count(&links[1], 1));
    assert!(wait_for_count(&router, 1));
    forgeries_reach_no_one("rtr", client("7"), 7, &[links.remove(1), router]);
    let _ = std::fs::remove_dir_all(dir);
}

/// Runs each test in turn, as libtest prints them.
macro_rules! run {
    ($($test:ident),* $(,)?) => {$(
        eprint!("test {} ... ", stringify!($test));
        $test();
        eprintln!("ok");
    )*};
}

fn main() {
    serialize_link_io();
    assert!(
        link_io_is_serial(),
        "ZENOH_RUNTIME is set to something else"
    );
    run!(
        in_a_tls_peer_mesh_each_robot_writes_only_its_own_keys,
        through_a_tls_router_clients_hear_every_robot_and_forgeries_stop_there,
    );
}
