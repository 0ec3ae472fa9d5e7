//! One Zenoh session carrying the robot protocol ([`crate::robot`]) for
//! either side: it subscribes to the keys it reads, queues what arrives,
//! and puts on the keys it writes. Blocking API only, like `ZenohLink`.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::{Session, Wait};

use crate::link::LinkError;
use crate::zenoh_link::ZenohOptions;

/// A payload heard on one of the subscribed keys.
#[derive(Debug, Clone, PartialEq)]
pub struct Received {
    pub key: String,
    pub payload: Vec<u8>,
}

/// Payloads queued and not yet read, at most: a peer that floods the keys
/// fills the queue and what does not fit is dropped (and counted), rather
/// than growing memory without bound.
pub const INBOX_CAPACITY: usize = 1024;

/// Payloads larger than this are dropped (and counted) before they are
/// copied: every robot-protocol and ROS 2 message read here is smaller.
pub const MAX_RECEIVED_PAYLOAD: usize = 4096;

/// What the link dropped before it reached the reader, by reason.
#[derive(Debug, Default)]
struct Drops {
    oversized: AtomicU64,
    overflow: AtomicU64,
}

pub struct RobotLink {
    /// Held so the session lives as long as the link.
    _session: Session,
    publishers: Vec<(String, Publisher<'static>)>,
    _subscribers: Vec<Subscriber<()>>,
    inbox: Receiver<Received>,
    drops: Arc<Drops>,
}

fn zerr(e: impl std::fmt::Display) -> LinkError {
    LinkError::Zenoh(e.to_string())
}

impl RobotLink {
    /// Opens a session that reads `reads` and writes `writes` (key
    /// expressions); in a closed fleet only `allowed` may flow.
    pub fn open(
        options: &ZenohOptions,
        reads: &[String],
        writes: &[String],
        allowed: &[String],
    ) -> Result<Self, LinkError> {
        let session = zenoh::open(options.config(allowed)?).wait().map_err(zerr)?;
        let (tx, inbox) = mpsc::sync_channel(INBOX_CAPACITY);
        let drops = Arc::new(Drops::default());
        let mut subscribers = Vec::new();
        for key in reads {
            let (tx, drops) = (tx.clone(), drops.clone());
            let sub = session
                .declare_subscriber(key.clone())
                .callback(move |s| {
                    if s.payload().len() > MAX_RECEIVED_PAYLOAD {
                        drops.oversized.fetch_add(1, Ordering::Relaxed);
                        return;
                    }
                    let r = Received {
                        key: s.key_expr().as_str().to_string(),
                        payload: s.payload().to_bytes().into_owned(),
                    };
                    if let Err(TrySendError::Full(_)) = tx.try_send(r) {
                        drops.overflow.fetch_add(1, Ordering::Relaxed);
                    }
                })
                .wait()
                .map_err(zerr)?;
            subscribers.push(sub);
        }
        let mut publishers = Vec::new();
        for key in writes {
            let p = session
                .declare_publisher(key.clone())
                .wait()
                .map_err(zerr)?;
            publishers.push((key.clone(), p));
        }
        Ok(Self {
            _session: session,
            publishers,
            _subscribers: subscribers,
            inbox,
            drops,
        })
    }

    /// Payloads dropped before the reader saw them: `(oversized, inbox
    /// full)`.
    pub fn dropped(&self) -> (u64, u64) {
        (
            self.drops.oversized.load(Ordering::Relaxed),
            self.drops.overflow.load(Ordering::Relaxed),
        )
    }

    /// Puts `payload` on `key` (one of the keys this link writes).
    pub fn put(&self, key: &str, payload: Vec<u8>) -> Result<(), LinkError> {
        let p = self
            .publishers
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, p)| p)
            .ok_or_else(|| LinkError::Config(format!("{key} is not a key this link writes")))?;
        p.put(payload).wait().map_err(zerr)
    }

    /// Waits until someone subscribes to `key`, up to `timeout`; false if
    /// nobody did (a put before that would be lost).
    pub fn wait_for_reader(&self, key: &str, timeout: Duration) -> bool {
        let Some((_, p)) = self.publishers.iter().find(|(k, _)| k == key) else {
            return false;
        };
        let end = Instant::now() + timeout;
        loop {
            if p.matching_status().wait().is_ok_and(|m| m.matching()) {
                return true;
            }
            if Instant::now() >= end {
                return false;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// The next payload heard, waiting up to `timeout`; `Err(Closed)` once
    /// the session is gone.
    pub fn recv_timeout(&self, timeout: Duration) -> Result<Option<Received>, LinkError> {
        match self.inbox.recv_timeout(timeout) {
            Ok(r) => Ok(Some(r)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(LinkError::Closed),
        }
    }
}
