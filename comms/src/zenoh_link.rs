//! The fleet over Zenoh (README, "The fleet protocol"; keys in [`keys`]).
//!
//! One member = one Zenoh session with, in the order declared:
//! - subscribers on `sample/*` and `pose/*` (remote origin only) whose
//!   callbacks validate, merge into the member's set and wake waiters;
//! - a queryable `set/<robot>` that answers, in `SetChunk` replies, with
//!   what the asker lacks: a query carries what the asker holds (per robot
//!   incarnation, the seqs 0..n it has), and the answer is every sample
//!   from there on, so a rejoin costs what was missed, not the whole set;
//! - a liveliness subscriber on `alive/*/*` (with history) for membership;
//! - a liveliness token `alive/<robot>/<epoch>`, declared last, so that
//!   whoever sees the token can already query the set; one per
//!   incarnation, so that a second live session under one robot id shows
//!   as a second token (the later is refused, the earlier reports it).
//!
//! Recovery: whenever a member appears (at our start we see every present
//! member this way) or a payload reveals lost samples (a sequence gap, or a
//! pose announcing more samples than we hold), a worker thread queries that
//! member's `set` and merges the replies. A restarted robot therefore gets
//! back the fleet's whole set, its own old samples included, and publishes
//! in a new epoch.
//!
//! Everything uses Zenoh's blocking API (`.wait()`), which needs no async
//! runtime in the caller.
//!
//! [`keys`]: crate::keys

use std::collections::{BTreeMap, BTreeSet};
use std::net::TcpListener;
use std::path::PathBuf;
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use auditrl_env::Cell;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::query::{ConsolidationMode, QueryTarget, Queryable};
use zenoh::sample::{Locality, SampleKind};
use zenoh::{Config, Session, Wait};

use crate::fleet_tls::{self, FleetTls};
use crate::identity::{self, LinkIdentity};
use crate::keys::FleetKeys;
use crate::link::{FleetLink, Heard, LinkError, MemberState, Traffic};
use crate::message::{decode_held, encode_held, Body, DropReason, RobotId, Sample, Validator};
use crate::sampled_set::SampledSet;

/// Zenoh's session mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZenohMode {
    /// Members talk to each other directly (the default).
    Peer,
    /// Members reach each other through a router.
    Client,
    /// A router: the engine of `zenohd`, which relays for clients.
    Router,
}

impl ZenohMode {
    fn as_str(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
            ZenohMode::Router => "router",
        }
    }
}

/// Closes a fleet to outsiders with Zenoh's own means: user/password
/// authentication of every link a member accepts, and an access-control
/// list that lets put, subscribe, query and liveliness through only under
/// `auditrl/<fleet>/**`. Zenoh's check is one-way (the side that opens a link
/// is checked, not the side that accepts), so only a router can tell robots
/// apart by it; [`FleetTls`] closes a fleet by certificates, known on both
/// ends of every link.
#[derive(Debug, Clone)]
pub struct ClosedFleet {
    pub user: String,
    pub password: String,
    /// `user:password` lines: who may connect to this member.
    pub dictionary_file: PathBuf,
}

/// How a member's session is set up.
#[derive(Debug, Clone)]
pub struct ZenohOptions {
    /// Zenoh's own JSON5 configuration; the fields below override it only
    /// where they are set. Without a file: multicast scouting off.
    pub config_file: Option<PathBuf>,
    /// None: peer, or whatever the config file says.
    pub mode: Option<ZenohMode>,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to: other members or a router.
    pub connect: Vec<String>,
    pub closed: Option<ClosedFleet>,
    /// Close the fleet by mutual TLS instead (or as well): every endpoint
    /// `tls/...`, and every member holds the per-robot list.
    pub tls: Option<FleetTls>,
    /// How long a `set` query waits for its replies.
    pub query_timeout: Duration,
}

impl Default for ZenohOptions {
    fn default() -> Self {
        Self {
            config_file: None,
            mode: None,
            listen: Vec::new(),
            connect: Vec::new(),
            closed: None,
            tls: None,
            query_timeout: Duration::from_secs(2),
        }
    }
}

/// A TCP port free on loopback now, for a session to listen on. (Zenoh
/// 1.10 has no stable way to read back a port bound as `:0`.)
///
/// The port is drawn below the kernel's ephemeral range: a port from that
/// range, free when checked, can be taken as the local end of an outgoing
/// connection (another session's `connect`) before our session binds it,
/// which was seen here ("Address already in use" in a 20-map mission
/// study). A port is not handed out twice in [`PORT_REUSE_AFTER`] by one
/// process (two of its missions opening at once cannot draw the same
/// one). Before session 26 a port was handed out once per process, so a
/// study with 24,000 fleet sessions used up the 22,768 ports below the
/// range, fell back to the ephemeral range and lost that race.
pub fn free_port() -> Result<u16, LinkError> {
    use std::collections::HashMap;
    use std::sync::OnceLock;
    static GIVEN: OnceLock<Mutex<(u64, HashMap<u16, Instant>)>> = OnceLock::new();
    let lo = ephemeral_low().unwrap_or(32768);
    let (first, last) = (10_000u16, lo.saturating_sub(1));
    if last > first + 1000 {
        let given = GIVEN.get_or_init(|| {
            let seed = SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(1, |d| d.as_nanos() as u64)
                ^ ((std::process::id() as u64) << 32);
            Mutex::new((seed | 1, HashMap::new()))
        });
        let mut g = given.lock().unwrap_or_else(|e| e.into_inner());
        let now = Instant::now();
        if g.1.len() > 4096 {
            g.1.retain(|_, at| now.duration_since(*at) < PORT_REUSE_AFTER);
        }
        for _ in 0..200 {
            // xorshift64: spread over the range, different per process.
            let x = &mut g.0;
            *x ^= *x << 13;
            *x ^= *x >> 7;
            *x ^= *x << 17;
            let port = first + (*x % (last - first) as u64) as u16;
            if g.1
                .get(&port)
                .is_some_and(|at| now.duration_since(*at) < PORT_REUSE_AFTER)
            {
                continue;
            }
            if TcpListener::bind(("127.0.0.1", port)).is_ok() {
                g.1.insert(port, now);
                return Ok(port);
            }
        }
    }
    let l = TcpListener::bind("127.0.0.1:0").map_err(|e| LinkError::Zenoh(e.to_string()))?;
    l.local_addr()
        .map(|a| a.port())
        .map_err(|e| LinkError::Zenoh(e.to_string()))
}

/// How long [`free_port`] keeps a port it handed out from handing it out
/// again: by then the session it was for has bound it or failed.
pub const PORT_REUSE_AFTER: Duration = Duration::from_secs(60);

/// The first port of the kernel's ephemeral range (Linux).
fn ephemeral_low() -> Option<u16> {
    let s = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// `tcp/127.0.0.1:<port>`.
pub fn loopback_endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// `tls/127.0.0.1:<port>`, for a fleet closed by TLS.
pub fn loopback_tls_endpoint(port: u16) -> String {
    format!("tls/127.0.0.1:{port}")
}

fn json(value: serde_json::Value) -> String {
    value.to_string()
}

impl ZenohOptions {
    /// A peer listening on a free loopback port.
    pub fn loopback() -> Result<Self, LinkError> {
        Ok(Self {
            listen: vec![loopback_endpoint(free_port()?)],
            ..Self::default()
        })
    }

    /// The Zenoh configuration of a session whose traffic, in a closed
    /// fleet, may only use the key expressions `allowed` (a fleet member:
    /// `FleetKeys::all()`; a robot link: `RobotKeys::all()`).
    pub fn config(&self, allowed: &[String]) -> Result<Config, LinkError> {
        let mut config = match &self.config_file {
            Some(path) => Config::from_file(path)
                .map_err(|e| LinkError::Config(format!("{}: {e}", path.display())))?,
            None => {
                let mut c = Config::default();
                set(&mut c, "scouting/multicast/enabled", "false")?;
                // Do not wait (500 ms) for peers learnt by gossip before
                // `open` returns: members sync on every join anyway.
                set(&mut c, "open/return_conditions/connect_scouted", "false")?;
                set(&mut c, "mode", &json(ZenohMode::Peer.as_str().into()))?;
                c
            }
        };
        if let Some(mode) = self.mode {
            set(&mut config, "mode", &json(mode.as_str().into()))?;
        }
        if !self.listen.is_empty() {
            set(
                &mut config,
                "listen/endpoints",
                &json(self.listen.clone().into()),
            )?;
        }
        if !self.connect.is_empty() {
            set(
                &mut config,
                "connect/endpoints",
                &json(self.connect.clone().into()),
            )?;
        }
        if let Some(closed) = &self.closed {
            // Check the dictionary here, for an error that names its line.
            crate::identity::dictionary_users(&closed.dictionary_file)?;
            set(
                &mut config,
                "transport/auth/usrpwd",
                &json(serde_json::json!({
                    "user": closed.user,
                    "password": closed.password,
                    "dictionary_file": closed.dictionary_file.display().to_string(),
                })),
            )?;
        }
        if let Some(tls) = &self.tls {
            tls.check_files()?;
            let mut endpoints = self.listen.iter().chain(&self.connect);
            if let Some(e) = endpoints.find(|e| !e.starts_with("tls/")) {
                return Err(LinkError::Config(format!(
                    "endpoint {e}: a fleet closed by TLS takes tls/<host>:<port> endpoints only (a plain link would carry no certificate)"
                )));
            }
            set(&mut config, "transport/link/tls", &json(tls.zenoh_config()))?;
            if !fleet_tls::link_io_is_serial() {
                tracing::warn!(
                    "{}={:?}: Zenoh's TLS links race reads against writes on more than one thread and can abort this process (fleet_tls::SERIAL_LINK_IO)",
                    fleet_tls::ZENOH_RUNTIME,
                    std::env::var(fleet_tls::ZENOH_RUNTIME).unwrap_or_default()
                );
            }
        }
        if self.closed.is_some() || self.tls.is_some() {
            set(
                &mut config,
                "access_control",
                &json(fleet_wide_acl(allowed)),
            )?;
        }
        Ok(config)
    }
}

fn set(config: &mut Config, key: &str, value: &str) -> Result<(), LinkError> {
    config
        .insert_json5(key, value)
        .map_err(|e| LinkError::Config(format!("{key} = {value}: {e}")))
}

struct Inner {
    member: MemberState,
    members: BTreeSet<RobotId>,
    /// The live tokens (epochs) of each other member: it is a member while
    /// it has one.
    tokens: BTreeMap<RobotId, BTreeSet<u64>>,
    /// Robots whose set we are about to query (so that a burst of gaps asks
    /// once).
    pending: BTreeSet<RobotId>,
    /// Set queries queued or running.
    syncing: usize,
}

struct Shared {
    inner: Mutex<Inner>,
    changed: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }
}

enum Job {
    Repair(RobotId),
    Stop,
}

/// A live token of another session under our robot id, epoch `theirs`.
/// The later incarnation is the duplicate: if that is us, we stop
/// publishing (`LinkError::DuplicateId`, before the first step of a robot
/// that waits to join); either way the first counts and logs it.
fn another_session_with_our_id(inner: &mut Inner, theirs: u64, key: &str) {
    let (robot, ours) = (inner.member.robot, inner.member.epoch);
    if theirs < ours {
        tracing::error!(
            robot,
            "another session has used robot id {robot} since before this one: this one is the duplicate and will not publish"
        );
        inner.member.duplicate_of = Some(theirs);
    } else {
        tracing::error!(
            robot,
            "a second session started with robot id {robot}: it is refused"
        );
        inner.member.drop_payload(DropReason::DuplicateId, key);
    }
}

/// Asks for `robot`'s set unless that is already pending.
fn request_repair(inner: &mut Inner, jobs: &Mutex<Sender<Job>>, robot: RobotId) {
    if robot != inner.member.robot && inner.pending.insert(robot) {
        inner.syncing += 1;
        let _ = jobs.lock().map(|tx| tx.send(Job::Repair(robot)));
    }
}

/// What [`ZenohLink::wait_until`] shows its predicate.
pub struct MemberView<'a> {
    pub set: &'a SampledSet,
    pub members: &'a BTreeSet<RobotId>,
    pub drops: &'a BTreeMap<DropReason, u64>,
    /// Set queries (join syncs, repairs) queued or running.
    pub syncing: usize,
    /// Another session held this robot id first: this one must not publish.
    pub duplicate: bool,
}

/// One fleet member on a Zenoh session.
pub struct ZenohLink {
    robot: RobotId,
    keys: FleetKeys,
    session: Session,
    shared: Arc<Shared>,
    jobs: Arc<Mutex<Sender<Job>>>,
    worker: Option<JoinHandle<()>>,
    /// Fault injection: this many next samples are recorded but not sent.
    lose_next: u64,
    sample_pub: Publisher<'static>,
    pose_pub: Publisher<'static>,
    _subscribers: Vec<Subscriber<()>>,
    _queryable: Queryable<()>,
    token: Option<LivelinessToken>,
    /// Left and waited the settle time already (`close_all`).
    settled: bool,
}

/// A member's Zenoh config: the options' session, and in a closed fleet
/// whose links tell robots apart (TLS, or a router's user/password) the
/// access control that lets each robot write only its own keys.
fn member_config(
    robot: RobotId,
    fleet: &str,
    keys: &FleetKeys,
    options: &ZenohOptions,
) -> Result<Config, LinkError> {
    let mut config = options.config(&[keys.all()])?;
    if let Some(closed) = &options.closed {
        identity::check_own_user(&closed.user, fleet, robot)?;
    }
    if let Some(tls) = &options.tls {
        // Both ends of a TLS link know who is on it: every member lets
        // each robot write only its own keys.
        fleet_tls::check_own_certificate(tls, fleet, robot)?;
        let names = fleet_tls::read_roster(&tls.roster_file, fleet)?;
        let acl = identity::per_robot_acl(fleet, keys, &names, LinkIdentity::CertCommonName);
        set(&mut config, "access_control", &json(acl))?;
    } else if let (Some(closed), Some(ZenohMode::Router)) = (&options.closed, options.mode) {
        // A router accepts every client's link, so it knows who is on
        // each: each robot may write only its own keys.
        let users = identity::dictionary_users(&closed.dictionary_file)?;
        let acl = identity::per_robot_acl(fleet, keys, &users, LinkIdentity::Username);
        set(&mut config, "access_control", &json(acl))?;
    }
    Ok(config)
}

/// The member's two publishers: samples, never dropped under back-pressure,
/// and poses, dropped when the network is behind (the next pose replaces
/// them).
fn declare_publishers(
    session: &Session,
    keys: &FleetKeys,
    robot: RobotId,
) -> Result<(Publisher<'static>, Publisher<'static>), LinkError> {
    let sample_pub = session
        .declare_publisher(keys.sample(robot))
        // Not `express`: Zenoh batches only under back-pressure, so one
        // sample still goes at once, and a burst goes 4x faster (bench
        // comms).
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(zerr)?;
    let pose_pub = session
        .declare_publisher(keys.pose(robot))
        .congestion_control(CongestionControl::Drop)
        .wait()
        .map_err(zerr)?;
    Ok((sample_pub, pose_pub))
}

/// The other robots' samples or poses on `key`: each payload is checked
/// against the robot its key names; a gap in a robot's samples asks it for
/// its set.
fn subscribe_peers(
    session: &Session,
    key: String,
    shared: &Arc<Shared>,
    jobs: &Arc<Mutex<Sender<Job>>>,
    keys: &FleetKeys,
) -> Result<Subscriber<()>, LinkError> {
    let (shared, jobs, k) = (shared.clone(), jobs.clone(), keys.clone());
    session
        .declare_subscriber(key)
        .allowed_origin(Locality::Remote)
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let bytes = sample.payload().to_bytes();
            let mut inner = shared.lock();
            match k.robot_of(key) {
                None => inner.member.drop_payload(DropReason::BadKey, key),
                Some(from) => {
                    if let Some(r) = inner.member.accept(key, Some(from), &bytes) {
                        tracing::debug!(robot = r, key, "lost samples: asking for the set");
                        request_repair(&mut inner, &jobs, r);
                    }
                }
            }
            drop(inner);
            shared.changed.notify_all();
        })
        .wait()
        .map_err(zerr)
}

/// Answers queries on our set's key: the asker says what it holds, and
/// gets the chunks of what it lacks.
fn answer_set_queries(
    session: &Session,
    set_key: String,
    shared: &Arc<Shared>,
) -> Result<Queryable<()>, LinkError> {
    let shared = shared.clone();
    let reply_key = set_key.clone();
    session
        .declare_queryable(&set_key)
        .callback(move |query| {
            let held = query
                .payload()
                .map_or(Ok(Vec::new()), |p| decode_held(&p.to_bytes()));
            let mut inner = shared.lock();
            inner.member.traffic.queries_answered += 1;
            let chunks = match held {
                Ok(held) => inner.member.set_chunks_for(&held),
                Err(reason) => {
                    inner.member.drop_payload(reason, query.key_expr().as_str());
                    return;
                }
            };
            drop(inner);
            tracing::debug!(chunks = chunks.len(), "answering a set query");
            for chunk in chunks {
                if let Err(e) = query.reply(&reply_key, chunk).wait() {
                    tracing::warn!("set reply failed: {e}");
                    break;
                }
            }
        })
        .wait()
        .map_err(zerr)
}

/// The members' liveliness tokens: a member seen arriving is synced with,
/// one whose every token is gone has left, and a token of our own id from
/// another epoch is another session with our id.
fn watch_members(
    session: &Session,
    shared: &Arc<Shared>,
    jobs: &Arc<Mutex<Sender<Job>>>,
    keys: &FleetKeys,
) -> Result<Subscriber<()>, LinkError> {
    let (shared, jobs, k) = (shared.clone(), jobs.clone(), keys.clone());
    session
        .liveliness()
        .declare_subscriber(keys.alives())
        .history(true)
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let mut inner = shared.lock();
            match (k.token_of(key), sample.kind()) {
                (None, _) => inner.member.drop_payload(DropReason::BadKey, key),
                (Some((r, epoch)), kind) if r == inner.member.robot => {
                    if kind == SampleKind::Put && epoch != inner.member.epoch {
                        another_session_with_our_id(&mut inner, epoch, key);
                    }
                }
                (Some((r, epoch)), SampleKind::Put) => {
                    // Sync with every member we see arrive (a token seen
                    // twice, by history and live, syncs once).
                    inner.tokens.entry(r).or_default().insert(epoch);
                    if inner.members.insert(r) {
                        tracing::debug!(robot = r, "member joined");
                        request_repair(&mut inner, &jobs, r);
                    }
                }
                (Some((r, epoch)), SampleKind::Delete) => {
                    let tokens = inner.tokens.entry(r).or_default();
                    tokens.remove(&epoch);
                    if tokens.is_empty() {
                        tracing::debug!(robot = r, "member left");
                        inner.tokens.remove(&r);
                        inner.members.remove(&r);
                    }
                }
            }
            drop(inner);
            shared.changed.notify_all();
        })
        .wait()
        .map_err(zerr)
}

/// The list of a closed fleet's member that cannot tell robots apart (a
/// peer with user/password, a robot link): every link may carry only the
/// key expressions `allowed`. Who may connect is the authentication's job:
/// a link we accept is authenticated, a link we open goes where we chose.
fn fleet_wide_acl(allowed: &[String]) -> serde_json::Value {
    serde_json::json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": [{
            "id": "fleet",
            "messages": [
                "put", "delete", "declare_subscriber", "query", "reply",
                "declare_queryable", "liveliness_token", "liveliness_query",
                "declare_liveliness_subscriber",
            ],
            "flows": ["egress", "ingress"],
            "permission": "allow",
            "key_exprs": allowed,
        }],
        "subjects": [{ "id": "every-link" }],
        "policies": [{ "rules": ["fleet"], "subjects": ["every-link"] }],
    })
}

fn zerr(e: impl std::fmt::Display) -> LinkError {
    LinkError::Zenoh(e.to_string())
}

impl ZenohLink {
    /// Opens a session and joins `validator.fleet` as `robot`.
    pub fn open(
        robot: RobotId,
        validator: Validator,
        options: &ZenohOptions,
    ) -> Result<Self, LinkError> {
        Self::open_holding(robot, validator, options, SampledSet::new())
    }

    /// [`open`](Self::open) for a member that rejoins holding `set` (what
    /// it kept while away, e.g. across a network partition): its join
    /// queries ask only for what it lacks. It publishes in a new epoch.
    pub fn open_holding(
        robot: RobotId,
        validator: Validator,
        options: &ZenohOptions,
        set: SampledSet,
    ) -> Result<Self, LinkError> {
        crate::keys::check_fleet_name(&validator.fleet).map_err(LinkError::Config)?;
        let keys = FleetKeys::new(&validator.fleet);
        let config = member_config(robot, &validator.fleet, &keys, options)?;
        let session = zenoh::open(config).wait().map_err(zerr)?;
        // A new epoch per incarnation: wall-clock microseconds.
        let epoch = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_micros() as u64);
        let mut member = MemberState::new(robot, epoch, validator);
        member.set = set;
        let shared = Arc::new(Shared {
            inner: Mutex::new(Inner {
                member,
                members: BTreeSet::from([robot]),
                tokens: BTreeMap::new(),
                pending: BTreeSet::new(),
                syncing: 0,
            }),
            changed: Condvar::new(),
        });
        let (tx, rx) = mpsc::channel();
        let jobs = Arc::new(Mutex::new(tx));
        let mut subscribers = Vec::new();
        for key in [keys.samples(), keys.poses()] {
            subscribers.push(subscribe_peers(&session, key, &shared, &jobs, &keys)?);
        }
        let queryable = answer_set_queries(&session, keys.set(robot), &shared)?;
        subscribers.push(watch_members(&session, &shared, &jobs, &keys)?);
        let (sample_pub, pose_pub) = declare_publishers(&session, &keys, robot)?;
        let token = session
            .liveliness()
            .declare_token(keys.alive(robot, epoch))
            .wait()
            .map_err(zerr)?;
        let worker = {
            let (session, shared, keys) = (session.clone(), shared.clone(), keys.clone());
            let timeout = options.query_timeout;
            std::thread::Builder::new()
                .name(format!("auditrl-repair-{robot}"))
                .spawn(move || repair_worker(rx, session, shared, keys, timeout))
                .map_err(zerr)?
        };
        Ok(Self {
            robot,
            keys,
            session,
            shared,
            jobs,
            worker: Some(worker),
            lose_next: 0,
            sample_pub,
            pose_pub,
            _subscribers: subscribers,
            _queryable: queryable,
            token: Some(token),
            settled: false,
        })
    }

    pub fn keys(&self) -> &FleetKeys {
        &self.keys
    }

    /// The Zenoh session (to inspect it, or to test against it).
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// Fault injection, as a lossy link would do: the next `n` samples go
    /// into this member's set but are not sent. The others then see a
    /// sequence gap (or a pose announcing more samples) and recover them
    /// from this member's `set`.
    pub fn lose_next_samples(&mut self, n: u64) {
        self.lose_next = n;
    }

    /// Waits until `done(view)` holds, or `timeout` passes; returns whether
    /// it holds. Wakes on every payload and membership change.
    pub fn wait_until(&self, timeout: Duration, mut done: impl FnMut(&MemberView) -> bool) -> bool {
        let deadline = Instant::now() + timeout;
        let mut inner = self.shared.lock();
        loop {
            let view = MemberView {
                set: &inner.member.set,
                members: &inner.members,
                drops: &inner.member.drops,
                syncing: inner.syncing,
                duplicate: inner.member.duplicate_of.is_some(),
            };
            if done(&view) {
                return true;
            }
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            inner = self
                .shared
                .changed
                .wait_timeout(inner, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    /// Fails once another session is known to have held this robot id
    /// first (this one is the duplicate and must not work).
    pub fn check_unique(&self) -> Result<(), LinkError> {
        self.shared.lock().member.check_unique()
    }

    /// Waits until the members are exactly `expected` (sorted).
    pub fn wait_for_members(&self, expected: &[RobotId], timeout: Duration) -> bool {
        self.wait_until(timeout, |v| {
            v.members.iter().copied().eq(expected.iter().copied())
        })
    }
}

/// The least time between two set queries to one robot. A peer whose poses
/// announce samples it never sends would otherwise have every member query
/// its whole set on every pose; with this, a repair waits its turn (it is
/// delayed, never dropped, so a real loss is still repaired).
pub const MIN_REPAIR_INTERVAL: Duration = Duration::from_millis(250);

fn repair_worker(
    rx: Receiver<Job>,
    session: Session,
    shared: Arc<Shared>,
    keys: FleetKeys,
    timeout: Duration,
) {
    let mut last_query: BTreeMap<RobotId, Instant> = BTreeMap::new();
    while let Ok(Job::Repair(robot)) = rx.recv() {
        if let Some(wait) = last_query
            .get(&robot)
            .and_then(|t| MIN_REPAIR_INTERVAL.checked_sub(t.elapsed()))
        {
            std::thread::sleep(wait);
        }
        last_query.insert(robot, Instant::now());
        let key = keys.set(robot);
        tracing::debug!(robot, "asking for a set");
        // Clear `pending` before asking, so a gap seen during the query asks
        // again rather than being lost.
        let held = {
            let mut inner = shared.lock();
            inner.pending.remove(&robot);
            // Within the answerers' limit: a source left out is sent whole.
            let mut held = inner.member.set.held_prefixes();
            held.truncate(crate::message::MAX_QUERY_SOURCES);
            encode_held(&held)
        };
        let replies = match session
            .get(&key)
            .payload(held)
            .target(QueryTarget::All)
            // Every chunk is a reply on the same key: keep them all.
            .consolidation(ConsolidationMode::None)
            .allowed_destination(Locality::Remote)
            .timeout(timeout)
            .wait()
        {
            Ok(r) => r,
            Err(e) => {
                tracing::warn!(robot, "set query failed: {e}");
                shared.lock().syncing -= 1;
                shared.changed.notify_all();
                continue;
            }
        };
        let mut merged = 0usize;
        while let Ok(reply) = replies.recv() {
            let Ok(sample) = reply.result() else { continue };
            let key = sample.key_expr().as_str();
            let bytes = sample.payload().to_bytes();
            let mut inner = shared.lock();
            let before = inner.member.set.sample_count();
            let from = keys.robot_of(key);
            if from.is_none() {
                inner.member.drop_payload(DropReason::BadKey, key);
            } else {
                let _ = inner.member.accept(key, from, &bytes);
            }
            merged += inner.member.set.sample_count() - before;
            drop(inner);
            shared.changed.notify_all();
        }
        tracing::debug!(robot, merged, "merged a member's set");
        shared.lock().syncing -= 1;
        shared.changed.notify_all();
    }
}

impl FleetLink for ZenohLink {
    fn robot(&self) -> RobotId {
        self.robot
    }

    fn publish_sample(&mut self, cell: Cell, score: f32, time: f64) -> Result<Sample, LinkError> {
        let (sample, bytes) = {
            let mut inner = self.shared.lock();
            inner.member.check_unique()?;
            let sample = inner.member.own_sample(cell, score, time);
            (sample, inner.member.outgoing(Body::Sample(sample)))
        };
        if self.lose_next > 0 {
            self.lose_next -= 1;
            return Ok(sample);
        }
        self.sample_pub.put(bytes).wait().map_err(zerr)?;
        Ok(sample)
    }

    fn publish_pose(&mut self, cell: Cell, xyyaw: [f32; 3], time: f64) -> Result<(), LinkError> {
        let bytes = {
            let mut inner = self.shared.lock();
            inner.member.check_unique()?;
            match inner.member.own_pose(cell, xyyaw, time) {
                Some(pose) => inner.member.outgoing(Body::Pose(pose)),
                None => return Ok(()),
            }
        };
        self.pose_pub.put(bytes).wait().map_err(zerr)
    }

    fn receive(&mut self) -> Vec<Heard> {
        std::mem::take(&mut self.shared.lock().member.heard)
    }

    fn sampled_set(&self) -> SampledSet {
        self.shared.lock().member.set.clone()
    }

    fn members(&self) -> Vec<RobotId> {
        self.shared.lock().members.iter().copied().collect()
    }

    fn drops(&self) -> BTreeMap<DropReason, u64> {
        self.shared.lock().member.drops.clone()
    }

    fn traffic(&self) -> Traffic {
        self.shared.lock().member.traffic
    }
}

/// How long a leaving member waits between undeclaring its token and
/// closing its session, for what is in flight to it or from it to arrive:
/// a session that closes while data still reaches it makes Zenoh log
/// "Received Data for unknown key_expr" (results are not affected). A
/// fleet closing at once ([`ZenohLink::close_all`]) waits until nothing
/// has reached any member for this long; one fixed wait was outlasted by
/// the backlog of 8-robot missions (figures: HISTORY.md, session 26).
/// 5 ms was tried in session 32: no such line in 2,744 sharing missions
/// of small studies, but 102 in one run of study-v18's plan (24,010
/// missions; none with 20 ms in two runs).
const SETTLE: Duration = Duration::from_millis(20);

/// The longest a closing fleet waits for its members to go quiet.
pub const QUIET_MAX: Duration = Duration::from_secs(1);

impl ZenohLink {
    /// Leaves the fleet: the token is undeclared (the others see it go at
    /// once) and the repair worker stopped; the session closes on drop.
    fn leave(&mut self) {
        if let Some(token) = self.token.take() {
            let _ = token.undeclare().wait();
        }
        if let Ok(tx) = self.jobs.lock() {
            let _ = tx.send(Job::Stop);
        }
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }

    /// Closes several members at once (a mission's end): once all have
    /// left, waits until no payload has reached any of them for a settle
    /// time (at most [`QUIET_MAX`]), so that none closes while the
    /// others' last messages are still on their way to it.
    pub fn close_all(links: impl IntoIterator<Item = ZenohLink>) {
        let mut links: Vec<ZenohLink> = links.into_iter().collect();
        links.iter_mut().for_each(Self::leave);
        if let [lone] = links.as_mut_slice() {
            // No other session sends to it: nothing can be in flight.
            lone.settled = true;
            return;
        }
        let heard = |links: &[ZenohLink]| -> u64 {
            links
                .iter()
                .map(|l| l.shared.lock().member.payloads_in)
                .sum()
        };
        let deadline = Instant::now() + QUIET_MAX;
        let mut before = heard(&links);
        loop {
            std::thread::sleep(SETTLE);
            let now = heard(&links);
            if now == before || Instant::now() >= deadline {
                break;
            }
            before = now;
        }
        for l in &mut links {
            l.settled = true;
        }
    }
}

impl Drop for ZenohLink {
    fn drop(&mut self) {
        self.leave();
        if !self.settled {
            std::thread::sleep(SETTLE);
        }
        if let Err(e) = self.session.close().wait() {
            tracing::warn!("closing the zenoh session: {e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn free_ports_are_not_handed_out_twice_and_stay_below_the_ephemeral_range() {
        let lo = ephemeral_low().unwrap_or(32768);
        let ports: Vec<u16> = (0..2000).map(|_| free_port().unwrap()).collect();
        let distinct: std::collections::HashSet<u16> = ports.iter().copied().collect();
        assert_eq!(distinct.len(), ports.len(), "a port was handed out twice");
        if lo > 11_000 {
            assert!(ports.iter().all(|&p| (10_000..lo).contains(&p)));
        }
    }
}
