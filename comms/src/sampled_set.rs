//! The fleet's sampled set: a grow-only set (G-Set CRDT) of every sample any
//! robot took, keyed by (robot, epoch, sequence number). Merge is union, so replicas
//! converge whatever the order, duplication or delay of messages.
//!
//! Derived from it: the *first* sample of each cell - the earliest by time,
//! then by lowest robot id, then by epoch and sequence number, a rule every
//! replica applies alike - and the number of duplicate samples (samples of
//! a cell that had one already). Sequence numbers reveal lost messages:
//! [`SampledSet::gaps`] lists the numbers below a source's highest that
//! have not arrived, and [`SampledSet::count`] compared with the count a
//! pose announces reveals lost last samples.

use std::collections::{BTreeMap, BTreeSet};

use auditrl_env::Cell;

use crate::message::{RobotId, Sample};

/// The first sample of a cell, with its robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FirstSample {
    pub robot: RobotId,
    pub sample: Sample,
}

/// What inserting a sample did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Inserted {
    /// The first sample of its cell (so far).
    First,
    /// Its cell had been sampled already: a duplicate.
    Duplicate,
    /// This (robot, epoch, seq) was known: nothing changed.
    Known,
    /// Another sample was known under this (robot, epoch, seq) (a forged
    /// or corrupt one: an honest robot never reuses a key) and this one
    /// replaced it, by the rule every replica applies alike
    /// ([`SampledSet::insert`]).
    Replaced,
}

/// A sample's identity: its robot, that robot's epoch and sequence number.
pub type SampleKey = (RobotId, u64, u64);

/// One robot incarnation: (robot, epoch).
pub type Source = (RobotId, u64);

#[derive(Debug, Clone, Default, PartialEq)]
pub struct SampledSet {
    samples: BTreeMap<SampleKey, Sample>,
    first: BTreeMap<Cell, FirstSample>,
    /// The keys of every sample of each cell, to find a cell's first sample
    /// again when a replaced sample held it.
    by_cell: BTreeMap<Cell, BTreeSet<SampleKey>>,
    /// Per source: how many samples are known and the highest seq.
    sources: BTreeMap<Source, (u64, u64)>,
}

/// The order that decides a cell's first sample: time (a total order, so
/// even a NaN that got past validation orders the same on every replica),
/// then robot, epoch and seq.
fn earlier(a: &FirstSample, b: &FirstSample) -> bool {
    let rest = |f: &FirstSample| (f.robot, f.sample.epoch, f.sample.seq);
    a.sample
        .time
        .total_cmp(&b.sample.time)
        .then(rest(a).cmp(&rest(b)))
        .is_lt()
}

/// Whether `new` replaces `held` under one key: the lesser by time (total
/// order), cell, then score bits.
fn conflict_winner(new: &Sample, held: &Sample) -> bool {
    let rest = |s: &Sample| (s.cell, s.score.to_bits());
    new.time
        .total_cmp(&held.time)
        .then(rest(new).cmp(&rest(held)))
        .is_lt()
}

impl SampledSet {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one sample of `robot`. Two different samples under one key
    /// (robot, epoch, seq) can only come from a forger or a corrupt peer;
    /// every replica keeps the same one of them, the lesser by time (total
    /// order), cell, then score bits, whatever order they arrive in, so
    /// replicas still converge.
    pub fn insert(&mut self, robot: RobotId, sample: Sample) -> Inserted {
        let key = (robot, sample.epoch, sample.seq);
        if let Some(&held) = self.samples.get(&key) {
            if !conflict_winner(&sample, &held) {
                return Inserted::Known;
            }
            self.samples.insert(key, sample);
            self.forget_cell_of(key, held.cell);
            self.place(key, sample);
            return Inserted::Replaced;
        }
        self.samples.insert(key, sample);
        let source = self.sources.entry((robot, sample.epoch)).or_insert((0, 0));
        source.0 += 1;
        source.1 = source.1.max(sample.seq);
        self.place(key, sample)
    }

    /// Files `sample` (under `key`, already in `samples`) under its cell
    /// and updates the cell's first sample.
    fn place(&mut self, key: SampleKey, sample: Sample) -> Inserted {
        self.by_cell.entry(sample.cell).or_default().insert(key);
        let candidate = FirstSample {
            robot: key.0,
            sample,
        };
        match self.first.get_mut(&sample.cell) {
            None => {
                self.first.insert(sample.cell, candidate);
                Inserted::First
            }
            Some(f) => {
                if earlier(&candidate, f) {
                    *f = candidate;
                }
                Inserted::Duplicate
            }
        }
    }

    /// Takes `key` off `cell` (its sample there was replaced) and finds
    /// the cell's first sample among the others left.
    fn forget_cell_of(&mut self, key: SampleKey, cell: Cell) {
        let Some(keys) = self.by_cell.get_mut(&cell) else {
            return;
        };
        keys.remove(&key);
        let first = keys
            .iter()
            .map(|k| FirstSample {
                robot: k.0,
                sample: self.samples[k],
            })
            .reduce(|a, b| if earlier(&b, &a) { b } else { a });
        match first {
            Some(f) => {
                self.first.insert(cell, f);
            }
            None => {
                self.by_cell.remove(&cell);
                self.first.remove(&cell);
            }
        }
    }

    /// Union with another replica.
    pub fn merge(&mut self, other: &SampledSet) {
        for (&(robot, _, _), &s) in &other.samples {
            self.insert(robot, s);
        }
    }

    /// Every sample, by (robot, epoch, seq): what a late joiner is sent.
    pub fn samples(&self) -> impl Iterator<Item = (RobotId, &Sample)> {
        self.samples.iter().map(|(&(r, _, _), s)| (r, s))
    }

    /// Total number of samples (duplicates included).
    pub fn sample_count(&self) -> usize {
        self.samples.len()
    }

    pub fn contains(&self, key: SampleKey) -> bool {
        self.samples.contains_key(&key)
    }

    /// How many samples of `source` are known.
    pub fn count(&self, source: Source) -> u64 {
        self.sources.get(&source).map_or(0, |s| s.0)
    }

    /// Every source known, with how many of its samples are known.
    pub fn sources(&self) -> impl Iterator<Item = (Source, u64)> + '_ {
        self.sources.iter().map(|(&s, &(count, _))| (s, count))
    }

    /// What this replica holds, per source: (robot, epoch, n) where seqs
    /// 0..n are all held. A set query carries it, so that the answer is
    /// what the asker lacks (a rejoin costs what was missed).
    pub fn held_prefixes(&self) -> Vec<(RobotId, u64, u64)> {
        self.sources
            .iter()
            .map(|(&(r, e), &(count, max))| {
                if count == max + 1 {
                    // Seqs are unique per source: 0..=max are all here.
                    return (r, e, count);
                }
                let mut next = 0;
                for &(_, _, seq) in self
                    .samples
                    .range((r, e, 0)..=(r, e, u64::MAX))
                    .map(|x| x.0)
                {
                    if seq != next {
                        break;
                    }
                    next += 1;
                }
                (r, e, next)
            })
            .collect()
    }

    /// Every sample an asker holding `prefixes` (as [`held_prefixes`]
    /// gives them) may lack: per source, those from its prefix on.
    ///
    /// [`held_prefixes`]: Self::held_prefixes
    pub fn missing_from(&self, prefixes: &[(RobotId, u64, u64)]) -> Vec<(RobotId, Sample)> {
        let from: BTreeMap<Source, u64> = prefixes.iter().map(|&(r, e, n)| ((r, e), n)).collect();
        let mut out = Vec::new();
        for &(r, e) in self.sources.keys() {
            let n = from.get(&(r, e)).copied().unwrap_or(0);
            out.extend(
                self.samples
                    .range((r, e, n)..=(r, e, u64::MAX))
                    .map(|(_, s)| (r, *s)),
            );
        }
        out
    }

    /// Whether samples of `source` below its highest known seq are missing.
    pub fn has_gap(&self, source: Source) -> bool {
        self.sources
            .get(&source)
            .is_some_and(|&(count, max)| count <= max)
    }

    /// A fingerprint of the whole set (FNV-1a over every sample in key
    /// order): two replicas with the same digest hold the same samples, so
    /// processes can compare sets by printing one number.
    pub fn digest(&self) -> u64 {
        let mut h = auditrl_env::Fnv1a::default();
        let mut eat = |x: u64| h = h.update(&x.to_le_bytes());
        for (&(robot, epoch, seq), s) in &self.samples {
            eat(robot as u64);
            eat(epoch);
            eat(seq);
            eat(((s.cell.row as u64) << 16) | s.cell.col as u64);
            eat(s.score.to_bits() as u64);
            eat(s.time.to_bits());
        }
        h.value()
    }

    /// The highest epoch of `robot` seen, if any.
    pub fn last_epoch(&self, robot: RobotId) -> Option<u64> {
        self.sources
            .range((robot, 0)..=(robot, u64::MAX))
            .next_back()
            .map(|(&(_, e), _)| e)
    }

    pub fn is_sampled(&self, cell: Cell) -> bool {
        self.first.contains_key(&cell)
    }

    /// The first sample of a cell by the fleet's rule.
    pub fn first(&self, cell: Cell) -> Option<&FirstSample> {
        self.first.get(&cell)
    }

    /// Cells sampled, each with its first sample.
    pub fn cells(&self) -> impl Iterator<Item = (&Cell, &FirstSample)> {
        self.first.iter()
    }

    /// Number of distinct cells sampled.
    pub fn len(&self) -> usize {
        self.first.len()
    }

    pub fn is_empty(&self) -> bool {
        self.first.is_empty()
    }

    /// Samples of cells that had been sampled already.
    pub fn duplicates(&self) -> usize {
        self.samples.len() - self.first.len()
    }

    /// Per source, the sequence numbers below its highest that are missing.
    pub fn gaps(&self) -> BTreeMap<Source, Vec<u64>> {
        let mut by_source: BTreeMap<Source, BTreeSet<u64>> = BTreeMap::new();
        for &(r, epoch, seq) in self.samples.keys() {
            by_source.entry((r, epoch)).or_default().insert(seq);
        }
        by_source
            .into_iter()
            .filter_map(|(r, seqs)| {
                // Walk the holes between the seqs held, not every number
                // up to the highest: the cost is what is missing.
                let mut missing = Vec::new();
                let mut next = 0u64;
                for &s in &seqs {
                    missing.extend(next..s);
                    next = s.saturating_add(1);
                }
                (!missing.is_empty()).then_some((r, missing))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(row: u16, col: u16, time: f64, seq: u64) -> Sample {
        Sample {
            cell: Cell::new(row, col),
            score: 0.5,
            time,
            epoch: 0,
            seq,
        }
    }

    #[test]
    fn first_sample_rule_and_duplicates() {
        let mut a = SampledSet::new();
        assert_eq!(a.insert(2, s(1, 1, 5.0, 0)), Inserted::First);
        assert_eq!(a.insert(1, s(1, 1, 5.0, 0)), Inserted::Duplicate);
        assert_eq!(a.insert(1, s(1, 1, 5.0, 0)), Inserted::Known);
        // Same time: the lower robot id is first.
        assert_eq!(a.first(Cell::new(1, 1)).unwrap().robot, 1);
        // Earlier time wins over a lower id.
        assert_eq!(a.insert(3, s(1, 1, 4.0, 0)), Inserted::Duplicate);
        assert_eq!(a.first(Cell::new(1, 1)).unwrap().robot, 3);
        assert_eq!((a.len(), a.duplicates()), (1, 2));
    }

    #[test]
    fn a_query_summary_asks_for_what_is_missing_and_nothing_else() {
        let mut full = SampledSet::new();
        for seq in 0..6 {
            full.insert(1, s(0, seq as u16, 1.0, seq));
            full.insert(2, s(1, seq as u16, 1.0, seq));
        }
        // The asker holds robot 1's seqs 0-1 and 3 (2 is lost), none of 2.
        let mut asker = SampledSet::new();
        for seq in [0, 1, 3] {
            asker.insert(1, s(0, seq as u16, 1.0, seq));
        }
        assert_eq!(asker.held_prefixes(), vec![(1, 0, 2)]);
        let sent = full.missing_from(&asker.held_prefixes());
        let keys: Vec<(RobotId, u64)> = sent.iter().map(|(r, s)| (*r, s.seq)).collect();
        assert_eq!(
            keys,
            [(1, 2), (1, 3), (1, 4), (1, 5)]
                .into_iter()
                .chain((0..6).map(|q| (2, q)))
                .collect::<Vec<_>>()
        );
        for (r, x) in sent {
            asker.insert(r, x);
        }
        assert_eq!(asker.held_prefixes(), vec![(1, 0, 6), (2, 0, 6)]);
        assert!(full.missing_from(&asker.held_prefixes()).is_empty());
    }

    #[test]
    fn merge_converges_whatever_the_order_and_duplication() {
        // 4 robots, 60 samples, some cells shared; deliver in different
        // orders, with repeats, to different replicas.
        let mut all = Vec::new();
        let mut x = 99u64;
        for robot in 0..4u32 {
            for seq in 0..15u64 {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let cell = Cell::new(((x >> 33) % 5) as u16, ((x >> 40) % 5) as u16);
                all.push((
                    robot,
                    Sample {
                        cell,
                        score: ((x >> 50) % 100) as f32 / 100.0,
                        time: ((x >> 20) % 50) as f64,
                        epoch: 0,
                        seq,
                    },
                ));
            }
        }
        let mut reference = SampledSet::new();
        for &(r, smp) in &all {
            reference.insert(r, smp);
        }
        for k in 0..20 {
            let mut order = all.clone();
            // A deterministic shuffle and some repeats.
            for i in 0..order.len() {
                let j = (i * 7 + k * 13) % order.len();
                order.swap(i, j);
            }
            order.extend(all.iter().step_by(k + 2).copied());
            let (left, right) = order.split_at(order.len() / 2);
            let mut a = SampledSet::new();
            let mut b = SampledSet::new();
            left.iter().for_each(|&(r, smp)| {
                a.insert(r, smp);
            });
            right.iter().for_each(|&(r, smp)| {
                b.insert(r, smp);
            });
            let mut ab = a.clone();
            ab.merge(&b);
            let mut ba = b.clone();
            ba.merge(&a);
            ba.merge(&a); // idempotent
            assert_eq!(ab, reference);
            assert_eq!(ba, reference);
            assert_eq!(ab.digest(), reference.digest());
            assert_ne!(a.digest(), reference.digest());
        }
        assert!(reference.duplicates() > 0);
    }

    #[test]
    fn gaps_reveal_lost_messages() {
        let mut a = SampledSet::new();
        for seq in [0, 1, 3, 6] {
            a.insert(7, s(0, seq as u16, seq as f64, seq));
        }
        a.insert(8, s(4, 4, 1.0, 0));
        assert_eq!(a.gaps(), BTreeMap::from([((7, 0), vec![2, 4, 5])]));
        assert!(a.has_gap((7, 0)) && !a.has_gap((8, 0)));
        assert_eq!(
            (a.count((7, 0)), a.count((8, 0)), a.count((9, 0))),
            (4, 1, 0)
        );
        // A restarted robot's new epoch is a source of its own: seq 0 again
        // is a new sample, not a known one.
        let mut again = s(5, 5, 9.0, 0);
        again.epoch = 1;
        assert_eq!(a.insert(7, again), Inserted::First);
        assert_eq!(a.last_epoch(7), Some(1));
        assert!(!a.has_gap((7, 1)));
    }
}
