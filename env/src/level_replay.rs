//! Prioritized level replay (Jiang, Grefenstette and Rocktäschel, 2021):
//! a training pool's next map drawn by how much the learner still has to
//! learn on it, instead of in turn.
//!
//! Each map (a *level*) keeps a score: the mean absolute GAE advantage of
//! its last episode, which the learner reports step by step
//! ([`LevelReplay::observe`]). A map no episode has finished on yet is
//! *unseen*. The next map is an unseen one, drawn uniformly, with the
//! unseen share's probability; else a seen one, from
//!
//! `P(l) = (1 - rho) P_S(l) + rho P_C(l)`,
//! `P_S(l) ∝ (1 / rank(S_l))^(1 / beta)`, `P_C(l) ∝ c - C_l`,
//!
//! where `rank` orders the seen maps by score (1: the highest), `c` counts
//! the draws so far and `C_l` is the draw that last chose map `l` (the
//! staleness term keeps old scores from going stale for ever). Draw `k`
//! uses its own generator seeded from `(seed, k)`, so the whole state is
//! plain numbers: it goes into a checkpoint as it is, and a resumed run
//! draws what an unbroken one would.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::EnvError;
use crate::vec_env::env_seed;

/// The sampler's two settings, with the paper's defaults (its Procgen
/// runs: rank prioritisation, beta 0.1, rho 0.1). Unknown fields are
/// refused.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LevelReplayConfig {
    /// beta: the rank weights' temperature; lower draws the top-scored
    /// maps more often. Default 0.1.
    pub temperature: f32,
    /// rho: the staleness term's share of a draw among seen maps, in
    /// [0, 1]. Default 0.1.
    pub staleness: f32,
}

impl Default for LevelReplayConfig {
    fn default() -> Self {
        Self {
            temperature: 0.1,
            staleness: 0.1,
        }
    }
}

impl LevelReplayConfig {
    /// Refuses a temperature that is not positive and finite, or a
    /// staleness share outside [0, 1]; the error names the field.
    pub fn validate(&self) -> Result<(), EnvError> {
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return Err(EnvError::config(
                "level_replay.temperature",
                format!("needs a positive number, got {}", self.temperature),
            ));
        }
        if !(0.0..=1.0).contains(&self.staleness) {
            return Err(EnvError::config(
                "level_replay.staleness",
                format!("needs a share in [0, 1], got {}", self.staleness),
            ));
        }
        Ok(())
    }
}

/// The running sum of one slot's episode so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
struct Pending {
    sum: f64,
    steps: u64,
}

/// Scores and staleness of every map of a pool, and the slots' episodes
/// in progress.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LevelReplay {
    config: LevelReplayConfig,
    seed: u64,
    /// Per map: its last finished episode's score (none: unseen).
    scores: Vec<Option<f64>>,
    /// Per map: the draw count when it was last drawn.
    last_drawn: Vec<u64>,
    /// Draws so far.
    draws: u64,
    /// Per slot (env of the batch): its episode's scores so far.
    pending: Vec<Pending>,
}

impl LevelReplay {
    /// A sampler for `maps` maps and `slots` envs, every map unseen.
    pub fn new(
        config: LevelReplayConfig,
        maps: usize,
        slots: usize,
        seed: u64,
    ) -> Result<Self, EnvError> {
        config.validate()?;
        if maps == 0 {
            return Err(EnvError::config("level_replay", "needs at least one map"));
        }
        Ok(Self {
            config,
            seed,
            scores: vec![None; maps],
            last_drawn: vec![0; maps],
            draws: 0,
            pending: vec![Pending::default(); slots],
        })
    }

    pub fn maps(&self) -> usize {
        self.scores.len()
    }

    /// Map `m`'s score (none: unseen or out of range).
    pub fn score(&self, m: usize) -> Option<f64> {
        self.scores.get(m).copied().flatten()
    }

    /// One step of slot `slot` on map `map`: its score (the step's absolute
    /// advantage) joins the episode's mean; at the episode's last step
    /// (`done`) the mean becomes the map's score (in a fleet each robot's
    /// episode sets it in turn: the last robot reported counts). A slot
    /// or map out of range, or a score that is not finite, is ignored.
    pub fn observe(&mut self, slot: usize, map: usize, score: f32, done: bool) {
        let (Some(p), true) = (self.pending.get_mut(slot), map < self.scores.len()) else {
            return;
        };
        if score.is_finite() {
            p.sum += score as f64;
            p.steps += 1;
        }
        if done {
            if p.steps > 0 {
                self.scores[map] = Some(p.sum / p.steps as f64);
            }
            *p = Pending::default();
        }
    }

    /// Draws the next episode's map.
    pub fn draw(&mut self) -> usize {
        let mut rng =
            ChaCha8Rng::seed_from_u64(env_seed(self.seed ^ 0x1E7E_1DEA, self.draws as usize));
        self.draws += 1;
        let unseen: Vec<usize> = (0..self.maps())
            .filter(|&m| self.scores[m].is_none())
            .collect();
        let seen_share = 1.0 - unseen.len() as f64 / self.maps() as f64;
        // Replay with the seen share's probability (always once every map
        // is seen), else a first episode on an unseen map.
        let m = if unseen.is_empty() || rng.random::<f64>() < seen_share {
            self.replay(rng.random::<f64>())
        } else {
            unseen[rng.random_range(0..unseen.len())]
        };
        self.last_drawn[m] = self.draws;
        m
    }

    /// The seen map at cumulative probability `u` of `P`.
    fn replay(&self, u: f64) -> usize {
        let p = self.replay_probabilities();
        let mut acc = 0.0;
        for (m, &pm) in p.iter().enumerate() {
            acc += pm;
            if pm > 0.0 && u < acc {
                return m;
            }
        }
        // Rounding left u above the last sum: the last map with weight.
        p.iter().rposition(|&pm| pm > 0.0).unwrap_or(0)
    }

    /// `P(l)` over every map (0 for an unseen one); sums to 1 once any map
    /// is seen.
    pub fn replay_probabilities(&self) -> Vec<f64> {
        let n = self.maps();
        let mut seen: Vec<usize> = (0..n).filter(|&m| self.scores[m].is_some()).collect();
        if seen.is_empty() {
            return vec![0.0; n];
        }
        // Rank 1 is the highest score; ties keep map order.
        seen.sort_by(|&a, &b| {
            self.scores[b]
                .partial_cmp(&self.scores[a])
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        let inv_beta = 1.0 / self.config.temperature as f64;
        let mut by_score = vec![0.0; n];
        for (rank, &m) in seen.iter().enumerate() {
            by_score[m] = (1.0 / (rank + 1) as f64).powf(inv_beta);
        }
        let mut by_staleness = vec![0.0; n];
        for &m in &seen {
            by_staleness[m] = self.draws.saturating_sub(self.last_drawn[m]) as f64;
        }
        let (s, c) = (
            by_score.iter().sum::<f64>(),
            by_staleness.iter().sum::<f64>(),
        );
        let rho = self.config.staleness as f64;
        (0..n)
            .map(|m| {
                if c > 0.0 {
                    (1.0 - rho) * by_score[m] / s + rho * by_staleness[m] / c
                } else {
                    // Nothing is stale yet: the scores alone.
                    by_score[m] / s
                }
            })
            .collect()
    }

    /// Refuses a state that does not fit `maps` maps and `slots` envs (a
    /// checkpoint of another pool or batch), naming what differs.
    pub fn check_fits(&self, maps: usize, slots: usize) -> Result<(), EnvError> {
        self.config.validate()?;
        if self.scores.len() != maps || self.last_drawn.len() != maps {
            return Err(EnvError::config(
                "level_replay",
                format!("saved for {} maps, the pool has {maps}", self.scores.len()),
            ));
        }
        if self.pending.len() != slots {
            return Err(EnvError::config(
                "level_replay",
                format!("saved for {} envs, {slots} running", self.pending.len()),
            ));
        }
        if self.scores.iter().flatten().any(|s| !s.is_finite()) {
            return Err(EnvError::config(
                "level_replay",
                "a saved score is not finite",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sampler(maps: usize) -> LevelReplay {
        LevelReplay::new(LevelReplayConfig::default(), maps, 1, 7).unwrap()
    }

    #[test]
    fn without_scores_every_draw_is_of_an_unseen_map() {
        // No episode has finished: draws are uniform over the whole pool.
        let mut l = sampler(5);
        let drawn: std::collections::BTreeSet<usize> = (0..20).map(|_| l.draw()).collect();
        assert_eq!(drawn.into_iter().collect::<Vec<_>>(), vec![0, 1, 2, 3, 4]);
        assert_eq!(l.replay_probabilities(), vec![0.0; 5]);
    }

    #[test]
    fn an_episode_s_mean_absolute_advantage_becomes_its_map_s_score() {
        let mut l = sampler(3);
        l.observe(0, 1, 2.0, false);
        l.observe(0, 1, 4.0, false);
        assert_eq!(l.score(1), None, "not finished yet");
        l.observe(0, 1, f32::NAN, false);
        l.observe(0, 1, 6.0, true);
        assert_eq!(l.score(1), Some(4.0));
        // The next episode starts from nothing.
        l.observe(0, 2, 1.0, true);
        assert_eq!(l.score(2), Some(1.0));
        // Out of range: ignored, not a panic.
        l.observe(5, 0, 1.0, true);
        l.observe(0, 9, 1.0, true);
        assert_eq!(l.score(0), None);
    }

    #[test]
    fn rank_weights_follow_the_paper_s_formula_and_staleness_mixes_in() {
        let mut l = LevelReplay::new(
            LevelReplayConfig {
                temperature: 1.0,
                staleness: 0.5,
            },
            3,
            1,
            0,
        )
        .unwrap();
        for (m, s) in [(0, 1.0), (1, 3.0), (2, 2.0)] {
            l.observe(0, m, s, true);
        }
        // No draws yet: ranks 3, 1, 2 give 1/3, 1, 1/2 over 11/6.
        let p = l.replay_probabilities();
        let want = [2.0 / 11.0, 6.0 / 11.0, 3.0 / 11.0];
        for (a, b) in p.iter().zip(want) {
            assert!((a - b).abs() < 1e-12, "{p:?}");
        }
        // Every map is seen, so draws replay; the map drawn last is the
        // least stale.
        let m = l.draw();
        let p = l.replay_probabilities();
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        let stale = |x: usize| if x == m { 0.0 } else { 0.5 * 0.5 };
        for (x, &px) in p.iter().enumerate() {
            assert!((px - (0.5 * want[x] + stale(x))).abs() < 1e-12, "{p:?}");
        }
    }

    #[test]
    fn high_scores_are_replayed_more_and_draws_repeat_from_a_saved_state() {
        let mut l = sampler(4);
        for (m, s) in [(0, 0.1), (1, 5.0), (2, 0.2), (3, 0.3)] {
            l.observe(0, m, s, true);
        }
        let saved: LevelReplay = serde_json::from_str(&serde_json::to_string(&l).unwrap()).unwrap();
        let mut again = saved.clone();
        let drawn: Vec<usize> = (0..200).map(|_| l.draw()).collect();
        let top = drawn.iter().filter(|&&m| m == 1).count();
        assert!(top > 150, "map 1 drawn {top} of 200 times");
        assert!(
            drawn.iter().any(|&m| m != 1),
            "staleness brings the others back"
        );
        let redrawn: Vec<usize> = (0..200).map(|_| again.draw()).collect();
        assert_eq!(drawn, redrawn);
    }

    #[test]
    fn bad_settings_and_mismatched_states_name_the_field() {
        let bad = |t, s| LevelReplayConfig {
            temperature: t,
            staleness: s,
        };
        let e = LevelReplay::new(bad(0.0, 0.1), 3, 1, 0).unwrap_err();
        assert!(e.to_string().contains("level_replay.temperature"), "{e}");
        let e = LevelReplay::new(bad(0.1, 1.5), 3, 1, 0).unwrap_err();
        assert!(e.to_string().contains("level_replay.staleness"), "{e}");
        let l = sampler(3);
        assert!(l.check_fits(3, 1).is_ok());
        let e = l.check_fits(4, 1).unwrap_err();
        assert!(e.to_string().contains("3 maps"), "{e}");
        let e = l.check_fits(3, 2).unwrap_err();
        assert!(e.to_string().contains("1 envs"), "{e}");
    }
}
