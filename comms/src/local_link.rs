//! An in-process fleet transport, for fast multi-robot training: a hub holds
//! one inbox per member; a publish encodes the message once and appends the
//! bytes to every other member's inbox; `receive` decodes and validates, as
//! a Zenoh subscriber would.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use crate::link::{FleetLink, LinkError};
use crate::message::{
    decode, encode, Body, DropReason, Envelope, Pose, RobotId, Sample, Validator, PROTOCOL_VERSION,
};

#[derive(Debug, Default)]
struct Hub {
    inboxes: BTreeMap<RobotId, Vec<Vec<u8>>>,
}

/// The fleet's hub; cheap to clone.
#[derive(Debug, Clone)]
pub struct LocalHub {
    hub: Arc<Mutex<Hub>>,
    validator: Validator,
}

impl LocalHub {
    pub fn new(validator: Validator) -> Self {
        Self {
            hub: Arc::new(Mutex::new(Hub::default())),
            validator,
        }
    }

    /// Joins the fleet as `robot`.
    pub fn join(&self, robot: RobotId) -> Result<LocalLink, LinkError> {
        let mut hub = self.hub.lock().expect("hub lock");
        if hub.inboxes.contains_key(&robot) {
            return Err(LinkError::DuplicateId(robot));
        }
        hub.inboxes.insert(robot, Vec::new());
        Ok(LocalLink {
            robot,
            hub: self.clone(),
            drops: BTreeMap::new(),
        })
    }

    /// Delivers raw bytes to every member, as a rogue or broken peer could.
    pub fn inject(&self, bytes: &[u8]) {
        let mut hub = self.hub.lock().expect("hub lock");
        for inbox in hub.inboxes.values_mut() {
            inbox.push(bytes.to_vec());
        }
    }

    fn publish(&self, from: RobotId, body: Body) -> Result<(), LinkError> {
        let bytes = encode(&Envelope {
            version: PROTOCOL_VERSION,
            fleet: self.validator.fleet.clone(),
            robot: from,
            body,
        });
        let mut hub = self.hub.lock().expect("hub lock");
        if !hub.inboxes.contains_key(&from) {
            return Err(LinkError::Closed);
        }
        for (&id, inbox) in hub.inboxes.iter_mut() {
            if id != from {
                inbox.push(bytes.clone());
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
    drops: BTreeMap<DropReason, u64>,
}

impl FleetLink for LocalLink {
    fn robot(&self) -> RobotId {
        self.robot
    }

    fn publish_sample(&mut self, sample: Sample) -> Result<(), LinkError> {
        self.hub.publish(self.robot, Body::Sample(sample))
    }

    fn publish_pose(&mut self, pose: Pose) -> Result<(), LinkError> {
        self.hub.publish(self.robot, Body::Pose(pose))
    }

    fn receive(&mut self) -> Vec<(RobotId, Body)> {
        let raw = {
            let mut hub = self.hub.hub.lock().expect("hub lock");
            hub.inboxes
                .get_mut(&self.robot)
                .map(std::mem::take)
                .unwrap_or_default()
        };
        let mut out = Vec::with_capacity(raw.len());
        for bytes in raw {
            match decode(&bytes, &self.hub.validator) {
                Ok(e) if e.robot != self.robot => out.push((e.robot, e.body)),
                Ok(_) => {} // a peer claiming our id: ignore
                Err(reason) => *self.drops.entry(reason).or_default() += 1,
            }
        }
        out
    }

    fn members(&self) -> Vec<RobotId> {
        self.hub
            .hub
            .lock()
            .expect("hub lock")
            .inboxes
            .keys()
            .copied()
            .collect()
    }

    fn drops(&self) -> BTreeMap<DropReason, u64> {
        self.drops.clone()
    }
}

impl Drop for LocalLink {
    fn drop(&mut self) {
        if let Ok(mut hub) = self.hub.hub.lock() {
            hub.inboxes.remove(&self.robot);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampled_set::SampledSet;
    use auditrl_env::Cell;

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
        let mut sets = vec![SampledSet::new(); 4];
        for seq in 0..250u64 {
            for (r, link) in links.iter_mut().enumerate() {
                let s = Sample {
                    cell: Cell::new((seq % 10) as u16, ((seq / 10 + r as u64) % 10) as u16),
                    score: 0.5,
                    time: seq as f64,
                    seq,
                };
                sets[r].insert(r as u32, s);
                link.publish_sample(s).unwrap();
            }
        }
        for (r, link) in links.iter_mut().enumerate() {
            for (from, body) in link.receive() {
                assert_ne!(from, r as u32, "a member does not hear itself");
                if let Body::Sample(s) = body {
                    sets[r].insert(from, s);
                }
            }
        }
        for s in &sets[1..] {
            assert_eq!(s, &sets[0]);
        }
        assert_eq!(sets[0].samples().count(), 1000);
        // Leaving is seen by the others.
        links.pop();
        assert_eq!(links[0].members(), vec![0, 1, 2]);
        assert_eq!(h.join(1).err(), Some(LinkError::DuplicateId(1)));
    }

    #[test]
    fn garbage_and_other_fleets_are_dropped_and_counted() {
        let h = hub();
        let mut a = h.join(1).unwrap();
        h.inject(b"\x01\x00garbage");
        h.inject(&[0u8; 300]);
        let other = LocalHub::new(Validator {
            fleet: "g".into(),
            rows: 10,
            cols: 10,
            max_payload: 256,
        });
        let bytes = encode(&Envelope {
            version: PROTOCOL_VERSION,
            fleet: other.validator.fleet.clone(),
            robot: 9,
            body: Body::Sample(Sample {
                cell: Cell::new(0, 0),
                score: 0.1,
                time: 0.0,
                seq: 0,
            }),
        });
        h.inject(&bytes);
        assert!(a.receive().is_empty());
        let d = a.drops();
        assert_eq!(d.get(&DropReason::Oversized), Some(&1));
        assert_eq!(d.get(&DropReason::OtherFleet), Some(&1));
        assert_eq!(d.values().sum::<u64>(), 3);
    }
}
