//! An in-process fleet transport (tests and in-process runs; fleet training
//! shares its sampled set in the `VecEnv` instead): a hub holds
//! one inbox of raw payloads per member; a publish encodes the message once
//! and appends the bytes to every other member's inbox; `receive` decodes,
//! validates and merges them, as a Zenoh subscriber would. A member that
//! joins late is sent every present member's set as `SetChunk` payloads,
//! as a Zenoh member would get them from the `set` queryables.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};

use auditrl_env::Cell;

use crate::link::{FleetLink, Heard, LinkError, MemberState, Traffic};
use crate::message::{Body, DropReason, RobotId, Sample, Validator};
use crate::sampled_set::SampledSet;

#[derive(Debug)]
struct Member {
    inbox: Vec<Vec<u8>>,
    state: Arc<Mutex<MemberState>>,
}

#[derive(Debug, Default)]
struct Hub {
    members: BTreeMap<RobotId, Member>,
    /// Joins so far per robot id: a robot that leaves and joins again
    /// starts a new epoch, deterministically.
    joins: BTreeMap<RobotId, u64>,
}

/// The fleet's hub; cheap to clone.
#[derive(Debug, Clone)]
pub struct LocalHub {
    hub: Arc<Mutex<Hub>>,
    validator: Validator,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic elsewhere poisons the lock; the data is still consistent
    // (every update is a single insert), so go on with it.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl LocalHub {
    pub fn new(validator: Validator) -> Self {
        Self {
            hub: Arc::new(Mutex::new(Hub::default())),
            validator,
        }
    }

    /// Joins the fleet as `robot`; the new member starts with the set of
    /// every present member.
    pub fn join(&self, robot: RobotId) -> Result<LocalLink, LinkError> {
        let mut hub = lock(&self.hub);
        if hub.members.contains_key(&robot) {
            return Err(LinkError::DuplicateId(robot));
        }
        let joins = hub.joins.entry(robot).or_insert(0);
        let epoch = *joins;
        *joins += 1;
        let mut inbox = Vec::new();
        for m in hub.members.values() {
            inbox.extend(lock(&m.state).set_chunks());
        }
        let state = Arc::new(Mutex::new(MemberState::new(
            robot,
            epoch,
            self.validator.clone(),
        )));
        hub.members.insert(
            robot,
            Member {
                inbox,
                state: state.clone(),
            },
        );
        Ok(LocalLink {
            robot,
            hub: self.clone(),
            state,
        })
    }

    /// Delivers raw bytes to every member, as a rogue or broken peer could.
    pub fn inject(&self, bytes: &[u8]) {
        for m in lock(&self.hub).members.values_mut() {
            m.inbox.push(bytes.to_vec());
        }
    }

    fn publish(&self, from: RobotId, bytes: Vec<u8>) -> Result<(), LinkError> {
        let mut hub = lock(&self.hub);
        if !hub.members.contains_key(&from) {
            return Err(LinkError::Closed);
        }
        for (&id, m) in hub.members.iter_mut() {
            if id != from {
                m.inbox.push(bytes.clone());
            }
        }
        Ok(())
    }
}

/// One member's end of a `LocalHub`; leaves the fleet when dropped.
#[derive(Debug)]
pub struct LocalLink {
    robot: RobotId,
    hub: LocalHub,
    state: Arc<Mutex<MemberState>>,
}

impl FleetLink for LocalLink {
    fn robot(&self) -> RobotId {
        self.robot
    }

    fn publish_sample(&mut self, cell: Cell, score: f32, time: f64) -> Result<Sample, LinkError> {
        let (sample, bytes) = {
            let mut st = lock(&self.state);
            let sample = st.own_sample(cell, score, time);
            (sample, st.outgoing(Body::Sample(sample)))
        };
        self.hub.publish(self.robot, bytes)?;
        Ok(sample)
    }

    fn publish_pose(&mut self, cell: Cell, xyyaw: [f32; 3], time: f64) -> Result<(), LinkError> {
        let bytes = {
            let mut st = lock(&self.state);
            match st.own_pose(cell, xyyaw, time) {
                Some(pose) => st.outgoing(Body::Pose(pose)),
                None => return Ok(()),
            }
        };
        self.hub.publish(self.robot, bytes)
    }

    fn receive(&mut self) -> Vec<Heard> {
        let raw = lock(&self.hub.hub)
            .members
            .get_mut(&self.robot)
            .map(|m| std::mem::take(&mut m.inbox))
            .unwrap_or_default();
        let mut st = lock(&self.state);
        for bytes in raw {
            // In-process delivery loses nothing, so a gap cannot happen
            // here and there is nothing to repair.
            let _ = st.accept("local", None, &bytes);
        }
        std::mem::take(&mut st.heard)
    }

    fn sampled_set(&self) -> SampledSet {
        lock(&self.state).set.clone()
    }

    fn members(&self) -> Vec<RobotId> {
        lock(&self.hub.hub).members.keys().copied().collect()
    }

    fn drops(&self) -> BTreeMap<DropReason, u64> {
        lock(&self.state).drops.clone()
    }

    fn traffic(&self) -> Traffic {
        lock(&self.state).traffic
    }
}

impl Drop for LocalLink {
    fn drop(&mut self) {
        lock(&self.hub.hub).members.remove(&self.robot);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::POSE_HEARTBEAT;
    use crate::message::{encode, Envelope, PROTOCOL_VERSION};

    fn hub() -> LocalHub {
        LocalHub::new(Validator {
            fleet: "f".into(),
            rows: 10,
            cols: 10,
            max_payload: 256,
        })
    }

    #[test]
    fn samples_reach_every_other_member_and_sets_converge() {
        let h = hub();
        let mut links: Vec<LocalLink> = (0..4).map(|r| h.join(r).unwrap()).collect();
        assert_eq!(links[0].members(), vec![0, 1, 2, 3]);
        for seq in 0..250u64 {
            for (r, link) in links.iter_mut().enumerate() {
                let cell = Cell::new((seq % 10) as u16, ((seq / 10 + r as u64) % 10) as u16);
                let s = link.publish_sample(cell, 0.5, seq as f64).unwrap();
                assert_eq!((s.epoch, s.seq), (0, seq));
            }
        }
        for (r, link) in links.iter_mut().enumerate() {
            let heard = link.receive();
            assert_eq!(heard.len(), 750);
            for h in heard {
                let Heard::Sample { robot, .. } = h else {
                    panic!("only samples were sent")
                };
                assert_ne!(robot, r as u32, "a member does not hear itself");
            }
        }
        let reference = links[0].sampled_set();
        assert_eq!(reference.sample_count(), 1000);
        for l in &links[1..] {
            assert_eq!(l.sampled_set(), reference);
        }
        // Leaving is seen by the others; a member's id is its own.
        links.pop();
        assert_eq!(links[0].members(), vec![0, 1, 2]);
        assert_eq!(h.join(1).err(), Some(LinkError::DuplicateId(1)));
        // Rejoining under the same id recovers the whole set, in a new epoch.
        let mut back = h.join(3).unwrap();
        assert_eq!(back.receive().len(), 1000);
        assert_eq!(back.sampled_set(), reference);
        let s = back.publish_sample(Cell::new(0, 0), 0.1, 999.0).unwrap();
        assert_eq!((s.epoch, s.seq), (1, 0));
        assert_eq!(links[0].receive().len(), 1);
        assert_eq!(links[0].sampled_set().sample_count(), 1001);
    }

    #[test]
    fn a_pose_that_says_nothing_new_waits_for_the_heartbeat() {
        let h = hub();
        let (mut a, mut b) = (h.join(0).unwrap(), h.join(1).unwrap());
        let here = Cell::new(2, 3);
        let pose_times = |link: &mut LocalLink| -> Vec<f64> {
            link.receive()
                .into_iter()
                .filter_map(|x| match x {
                    Heard::Pose { pose, .. } => Some(pose.time),
                    Heard::Sample { .. } => None,
                })
                .collect()
        };
        // Staying put one second after another: the first pose, then one a
        // heartbeat later.
        for t in 0..=10 {
            a.publish_pose(here, [2.5, 3.5, 0.0], t as f64).unwrap();
        }
        assert_eq!(pose_times(&mut b), vec![0.0, POSE_HEARTBEAT]);
        // A move, a turn or a new sample (its count) is news at once.
        a.publish_pose(Cell::new(2, 4), [2.5, 4.5, 0.0], 11.0)
            .unwrap();
        a.publish_pose(Cell::new(2, 4), [2.5, 4.5, 1.0], 12.0)
            .unwrap();
        a.publish_sample(Cell::new(2, 4), 0.5, 13.0).unwrap();
        a.publish_pose(Cell::new(2, 4), [2.5, 4.5, 1.0], 13.0)
            .unwrap();
        assert_eq!(pose_times(&mut b), vec![11.0, 12.0, 13.0]);
        assert_eq!(a.traffic().messages, 6, "2 + 3 poses and the sample");
    }

    #[test]
    fn garbage_and_other_fleets_are_dropped_and_counted() {
        let h = hub();
        let mut a = h.join(1).unwrap();
        h.inject(b"\x01\x00garbage");
        h.inject(&[0u8; 300]);
        let bytes = encode(&Envelope {
            version: PROTOCOL_VERSION,
            fleet: "g".into(),
            robot: 9,
            body: Body::Sample(Sample {
                cell: Cell::new(0, 0),
                score: 0.1,
                time: 0.0,
                epoch: 0,
                seq: 0,
            }),
        });
        h.inject(&bytes);
        assert!(a.receive().is_empty());
        assert!(a.sampled_set().is_empty());
        let d = a.drops();
        assert_eq!(d.get(&DropReason::Oversized), Some(&1));
        assert_eq!(d.get(&DropReason::OtherFleet), Some(&1));
        assert_eq!(d.values().sum::<u64>(), 3);
    }
}
