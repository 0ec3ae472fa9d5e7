//! `auditrl bench comms`: the fleet protocol over real Zenoh sessions on
//! loopback, all in this process (each member its own session, connected
//! to every other).
//!
//! - latency: from robot 0's `publish_sample` until every other member has
//!   merged the sample into its set (one sample in flight at a time);
//! - throughput: a burst from robot 0, until every other member holds all;
//! - membership: how long until every member sees a newcomer join, and
//!   leave (its session closed);
//! - bytes on the wire per sample: two members talk through a counting TCP
//!   relay, so Zenoh's framing is included (TCP/IP headers are not).

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use auditrl_comms::zenoh_link::{free_port, loopback_endpoint};
use auditrl_comms::{FleetLink, RobotId, Validator, ZenohLink, ZenohOptions};
use auditrl_env::Cell;
use clap::Args;

#[derive(Debug, Args)]
pub struct CommsBenchArgs {
    /// Fleet sizes to measure.
    #[arg(long, value_delimiter = ',', default_value = "2,4,8")]
    pub members: Vec<usize>,
    /// Samples timed one at a time, for the latency percentiles.
    #[arg(long, default_value_t = 2000)]
    pub latency_samples: usize,
    /// Samples in the throughput burst.
    #[arg(long, default_value_t = 50_000)]
    pub burst: usize,
}

const WAIT: Duration = Duration::from_secs(30);

fn validator() -> Validator {
    Validator {
        fleet: "bench".into(),
        rows: 20,
        cols: 20,
        max_payload: auditrl_comms::message::DEFAULT_MAX_PAYLOAD,
    }
}

fn cell(k: usize) -> Cell {
    Cell::new((k % 20) as u16, ((k / 20) % 20) as u16)
}

fn peer(port: u16, connect: &[u16]) -> ZenohOptions {
    ZenohOptions {
        listen: vec![loopback_endpoint(port)],
        connect: connect.iter().map(|&p| loopback_endpoint(p)).collect(),
        ..ZenohOptions::default()
    }
}

/// `n` members, each connected to all before it, everyone seeing everyone.
fn open_fleet(n: usize) -> anyhow::Result<(Vec<ZenohLink>, Vec<u16>)> {
    let ports: Vec<u16> = (0..n).map(|_| free_port()).collect::<Result<_, _>>()?;
    let mut links = Vec::with_capacity(n);
    for i in 0..n {
        links.push(ZenohLink::open(
            i as RobotId,
            validator(),
            &peer(ports[i], &ports[..i]),
        )?);
    }
    let all: Vec<RobotId> = (0..n as RobotId).collect();
    for l in &links {
        if !l.wait_for_members(&all, WAIT) {
            bail!("robot {} sees only {:?}", l.robot(), l.members());
        }
    }
    Ok((links, ports))
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

struct Row {
    members: usize,
    p50_us: f64,
    p99_us: f64,
    max_us: f64,
    samples_per_s: f64,
    join_ms: f64,
    leave_ms: f64,
    rejoin: SyncCost,
    fresh: SyncCost,
}

fn measure(n: usize, a: &CommsBenchArgs) -> anyhow::Result<Row> {
    let (mut links, ports) = open_fleet(n)?;
    let (first, rest) = links.split_at_mut(1);
    let publisher = &mut first[0];
    let lat = latencies(publisher, rest, a.latency_samples)?;
    let (join_ms, leave_ms) = join_and_leave(publisher, rest, &ports)?;
    let samples_per_s = burst_rate(publisher, rest, a.burst)?;
    let (rejoin, fresh) = rejoin_and_fresh_join(&mut links, &ports)?;
    Ok(Row {
        members: n,
        p50_us: percentile(&lat, 0.5),
        p99_us: percentile(&lat, 0.99),
        max_us: *lat.last().unwrap_or(&0.0),
        samples_per_s,
        join_ms,
        leave_ms,
        rejoin,
        fresh,
    })
}

/// Publish-to-merged latencies in microseconds, sorted: each sample timed
/// until every other member holds it, after 200 warm-up samples.
fn latencies(
    publisher: &mut ZenohLink,
    rest: &[ZenohLink],
    count: usize,
) -> anyhow::Result<Vec<f64>> {
    let mut k = 0usize;
    let mut publish_and_wait = |publisher: &mut ZenohLink| {
        let s = publisher.publish_sample(cell(k), 0.5, k as f64)?;
        k += 1;
        for l in rest {
            if !l.wait_until(WAIT, |v| v.set.contains((0, s.epoch, s.seq))) {
                bail!("robot {} never got sample {}", l.robot(), s.seq);
            }
        }
        anyhow::Ok(())
    };
    for _ in 0..200 {
        publish_and_wait(publisher)?; // warm-up
    }
    let mut lat = Vec::with_capacity(count);
    for _ in 0..count {
        let t0 = Instant::now();
        publish_and_wait(publisher)?;
        lat.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    lat.sort_by(f64::total_cmp);
    Ok(lat)
}

/// A newcomer joins, syncs, then leaves: milliseconds until every member
/// saw it join, and saw it leave.
fn join_and_leave(
    publisher: &ZenohLink,
    rest: &[ZenohLink],
    ports: &[u16],
) -> anyhow::Result<(f64, f64)> {
    let t0 = Instant::now();
    let newcomer = ZenohLink::open(1000, validator(), &peer(free_port()?, ports))?;
    for l in std::iter::once(publisher).chain(rest.iter()) {
        if !l.wait_until(WAIT, |v| v.members.contains(&1000)) {
            bail!("robot {} never saw the newcomer", l.robot());
        }
    }
    let join_ms = t0.elapsed().as_secs_f64() * 1e3;
    // Leave once synced, as a member that has worked a while would.
    let held = publisher.sampled_set().sample_count();
    if !newcomer.wait_until(WAIT, |v| v.set.sample_count() >= held) {
        bail!("the newcomer did not sync");
    }
    let t0 = Instant::now();
    drop(newcomer);
    for l in std::iter::once(publisher).chain(rest.iter()) {
        if !l.wait_until(WAIT, |v| !v.members.contains(&1000)) {
            bail!("robot {} never saw the newcomer leave", l.robot());
        }
    }
    Ok((join_ms, t0.elapsed().as_secs_f64() * 1e3))
}

/// Samples per second of a burst published at once, until every other
/// member holds all of it.
fn burst_rate(publisher: &mut ZenohLink, rest: &[ZenohLink], burst: usize) -> anyhow::Result<f64> {
    let base = publisher.sampled_set().sample_count();
    let t0 = Instant::now();
    for i in 0..burst {
        publisher.publish_sample(cell(i), 0.5, i as f64)?;
    }
    for l in rest {
        if !l.wait_until(Duration::from_secs(300), |v| {
            v.set.sample_count() >= base + burst
        }) {
            bail!("robot {} did not get the whole burst", l.robot());
        }
    }
    Ok(burst as f64 / t0.elapsed().as_secs_f64())
}

/// How long a member takes to hold the whole set, and the set replies the
/// fleet sent it.
struct SyncCost {
    ms: f64,
    replies: u64,
}

/// Samples published while the last member is away.
const MISSED: usize = 500;

/// The last member leaves, keeping its set, misses [`MISSED`] samples and
/// rejoins holding what it kept; then a fresh member joins holding
/// nothing. Set queries carry what the asker holds, so the rejoin costs
/// what was missed and the fresh join the whole set (once, not once per
/// member).
fn rejoin_and_fresh_join(
    links: &mut Vec<ZenohLink>,
    ports: &[u16],
) -> anyhow::Result<(SyncCost, SyncCost)> {
    let away = links.pop().context("a member to leave")?;
    let (id, kept) = (away.robot(), away.sampled_set());
    drop(away);
    for l in links.iter() {
        if !l.wait_until(WAIT, |v| !v.members.contains(&id)) {
            bail!("robot {} never saw robot {id} leave", l.robot());
        }
    }
    let base = links[0].sampled_set().sample_count();
    for i in 0..MISSED {
        links[0].publish_sample(cell(i), 0.5, i as f64)?;
    }
    for l in links.iter() {
        if !l.wait_until(WAIT, |v| v.set.sample_count() >= base + MISSED) {
            bail!("robot {} did not get the samples", l.robot());
        }
    }
    let total = base + MISSED;
    let sync = |links: &[ZenohLink], open: &dyn Fn() -> anyhow::Result<ZenohLink>| {
        let before: u64 = links.iter().map(|l| l.traffic().messages).sum();
        let t0 = Instant::now();
        let member = open()?;
        if !member.wait_until(Duration::from_secs(120), |v| {
            v.set.sample_count() >= total && v.syncing == 0
        }) {
            bail!("robot {} did not sync", member.robot());
        }
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let after: u64 = links.iter().map(|l| l.traffic().messages).sum();
        anyhow::Ok((
            member,
            SyncCost {
                ms,
                replies: after - before,
            },
        ))
    };
    let (back, rejoin) = sync(links, &|| {
        Ok(ZenohLink::open_holding(
            id,
            validator(),
            &peer(free_port()?, ports),
            kept.clone(),
        )?)
    })?;
    let (fresh_member, fresh) = sync(links, &|| {
        Ok(ZenohLink::open(
            2000,
            validator(),
            &peer(free_port()?, ports),
        )?)
    })?;
    drop((back, fresh_member));
    Ok((rejoin, fresh))
}

/// A TCP relay to `target` that counts the bytes through it.
fn counting_relay(target: u16) -> anyhow::Result<(u16, Arc<AtomicU64>)> {
    let listener = TcpListener::bind("127.0.0.1:0")?;
    let port = listener.local_addr()?.port();
    let bytes = Arc::new(AtomicU64::new(0));
    let counter = bytes.clone();
    std::thread::spawn(move || {
        for inbound in listener.incoming().map_while(Result::ok) {
            let Ok(outbound) = TcpStream::connect(("127.0.0.1", target)) else {
                continue;
            };
            let _ = inbound.set_nodelay(true);
            let _ = outbound.set_nodelay(true);
            for (mut from, mut to) in [
                (inbound.try_clone(), outbound.try_clone()),
                (outbound.try_clone(), inbound.try_clone()),
            ]
            .into_iter()
            .filter_map(|(a, b)| Some((a.ok()?, b.ok()?)))
            {
                let counter = counter.clone();
                std::thread::spawn(move || {
                    let mut buf = [0u8; 16384];
                    while let Ok(n) = from.read(&mut buf) {
                        if n == 0 || to.write_all(&buf[..n]).is_err() {
                            break;
                        }
                        counter.fetch_add(n as u64, Ordering::Relaxed);
                    }
                    let _ = to.shutdown(std::net::Shutdown::Both);
                });
            }
        }
    });
    Ok((port, bytes))
}

/// Wire bytes per sample, both directions, between two members: (paced
/// one at a time, in a burst, payload alone).
fn wire_bytes_per_sample(samples: usize) -> anyhow::Result<(f64, f64, f64)> {
    let pa = free_port()?;
    let mut a = ZenohLink::open(0, validator(), &peer(pa, &[]))?;
    let (relay, counted) = counting_relay(pa)?;
    let b = ZenohLink::open(1, validator(), &peer(free_port()?, &[relay]))?;
    if !a.wait_for_members(&[0, 1], WAIT) || !b.wait_for_members(&[0, 1], WAIT) {
        bail!("the two members did not meet through the relay");
    }
    // Let the join's set sync and declarations settle, then count.
    std::thread::sleep(Duration::from_millis(300));
    let traffic_before = a.traffic();
    let mut wire = [0.0; 2];
    for (paced, w) in [true, false].into_iter().zip(wire.iter_mut()) {
        let before = counted.load(Ordering::Relaxed);
        let held = b.sampled_set().sample_count();
        for i in 0..samples {
            let s = a.publish_sample(cell(i), 0.5, i as f64)?;
            if paced && !b.wait_until(WAIT, |v| v.set.contains((0, s.epoch, s.seq))) {
                bail!("the relay lost a sample");
            }
        }
        if !b.wait_until(WAIT, |v| v.set.sample_count() >= held + samples) {
            bail!("the relay lost samples");
        }
        std::thread::sleep(Duration::from_millis(100));
        *w = (counted.load(Ordering::Relaxed) - before) as f64 / samples as f64;
    }
    let t = a.traffic();
    let payload = (t.payload_bytes - traffic_before.payload_bytes) as f64
        / (t.messages - traffic_before.messages) as f64;
    Ok((wire[0], wire[1], payload))
}

pub fn run(a: CommsBenchArgs) -> anyhow::Result<()> {
    println!(
        "fleet protocol over Zenoh on loopback, one process, each member its own session\n\
         latency = publish -> merged into every other member's set ({} samples, one in flight)\n\
         throughput = a burst of {} samples from one robot until every other holds them all\n",
        a.latency_samples, a.burst
    );
    println!(
        "rejoin = the last member leaves holding its set, misses {MISSED} samples, rejoins; \
         fresh = a member holding nothing joins (both at the fleet's whole set, about {} samples): \
         ms until it holds everything, set replies the fleet sent it\n",
        a.burst + 2200 + MISSED
    );
    println!(
        "{:>7}  {:>9}  {:>9}  {:>9}  {:>12}  {:>8}  {:>8}  {:>16}  {:>16}",
        "members",
        "p50 us",
        "p99 us",
        "max us",
        "samples/s",
        "join ms",
        "leave ms",
        "rejoin ms/replies",
        "fresh ms/replies"
    );
    for &n in &a.members {
        if n < 2 {
            bail!("--members: a fleet to measure has at least 2 members, got {n}");
        }
        let r = measure(n, &a).with_context(|| format!("measuring {n} members"))?;
        let sync = |s: &SyncCost| format!("{:.1} / {}", s.ms, s.replies);
        println!(
            "{:>7}  {:>9.1}  {:>9.1}  {:>9.1}  {:>12.0}  {:>8.1}  {:>8.1}  {:>16}  {:>16}",
            r.members,
            r.p50_us,
            r.p99_us,
            r.max_us,
            r.samples_per_s,
            r.join_ms,
            r.leave_ms,
            sync(&r.rejoin),
            sync(&r.fresh)
        );
    }
    let (paced, burst, payload) = wire_bytes_per_sample(5000)?;
    println!(
        "\nbytes per sample, 2 members: {payload:.1} payload (postcard envelope); \
         on the wire (TCP payload both ways, Zenoh framing included) \
         {paced:.1} one at a time, {burst:.1} in a burst"
    );
    Ok(())
}
