//! Inference for evaluation and deployment: a policy loaded from a
//! checkpoint, acting greedily (the paper's Algorithm 2: the most probable
//! action) or by sampling pi(a|s).
//!
//! A greedy policy is deterministic in its observation: once an observation
//! comes back (a stay that changes nothing, a blocked move, a round trip
//! between two cells) it would loop forever. [`LoopGuard`] remembers the
//! actions taken from every observation seen and, when one comes back,
//! takes the most probable action not yet taken from it.

use std::path::Path;

use auditrl_env::{EnvConfig, EnvCore};
use rand::Rng;

use crate::checkpoint::{self, CheckpointConfig};
use crate::distribution::{argmax, log_softmax, mask_logits, sample};
use crate::error::{AgentError, Result};
use crate::network::ActorCritic;

/// How to pick an action from pi(a|s).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActMode {
    /// argmax pi(a|s) (Algorithm 2).
    Greedy,
    /// a ~ pi(a|s).
    Sample,
}

pub struct Policy {
    /// The network, or an ensemble's member 0.
    pub net: ActorCritic,
    pub config: CheckpointConfig,
    /// An ensemble's members 1.. (empty for one trained policy): the
    /// policy acts on the product of all members' distributions.
    pub others: Vec<ActorCritic>,
}

/// One decision: the action, its probability and the state's value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    pub action: usize,
    pub probability: f32,
    pub value: f32,
}

impl Policy {
    /// Loads a checkpoint directory or a run directory's latest checkpoint.
    pub fn load(path: &Path) -> Result<Self> {
        Self::load_robot(path, 0)
    }

    /// Robot `robot`'s policy of a fleet checkpoint: its own if the run
    /// trained a separate policy per robot (robot r of a larger fleet takes
    /// policy r mod the policies trained), else the shared one.
    pub fn load_robot(path: &Path, robot: usize) -> Result<Self> {
        let dir = checkpoint::resolve(path)?;
        let config = checkpoint::read_config(&dir)?;
        let g = robot % config.train.policies();
        let net = checkpoint::load_network_of(&dir, &config, g)?;
        let others = crate::ensemble::load_others(&dir, &config)?;
        Ok(Self {
            net,
            config,
            others,
        })
    }

    /// Whether this policy is an ensemble of several networks.
    pub fn is_ensemble(&self) -> bool {
        !self.others.is_empty()
    }

    /// The env settings the policy was trained with.
    pub fn env_config(&self) -> &EnvConfig {
        &self.config.train.env
    }

    /// Refuses an env whose observation layout, size or action set differ
    /// from the policy's.
    pub fn check_env(&self, env: &EnvConfig, obs_dim: usize) -> Result<()> {
        let mine = self.env_config();
        let mismatch = |what: &str, a: String, b: String| {
            Err(AgentError::config(
                what,
                format!("the policy was trained with {a}, the env has {b}"),
            ))
        };
        // Each setting the network's inputs or outputs depend on, as the
        // policy's and the env's values say it.
        let settings = |c: &EnvConfig| {
            [
                ("action_set", c.action_set.name().to_string()),
                ("robots_channel", c.robots_channel.to_string()),
                ("target_waypoints", c.target_waypoints.to_string()),
                ("target_yields", c.target_yields.to_string()),
                ("target_clustering", c.target_clustering.to_string()),
                ("target_likely", c.target_likely.to_string()),
                ("target_fresh", c.target_fresh.to_string()),
                ("target_chance", c.target_chance.to_string()),
                ("target_rate", c.target_rate.to_string()),
                ("summary_regions", c.summary_regions.to_string()),
                ("mask_actions", c.mask_actions.to_string()),
                ("observation", c.observation.to_string()),
            ]
        };
        for ((what, a), (_, b)) in settings(mine).into_iter().zip(settings(env)) {
            if a != b {
                return mismatch(what, a, b);
            }
        }
        if obs_dim != self.config.obs_dim {
            return mismatch(
                "observation",
                format!("{}-float observations", self.config.obs_dim),
                format!("{obs_dim}-float observations (a map of another size?)"),
            );
        }
        Ok(())
    }

    /// Log-probabilities and value of one observation.
    pub fn evaluate(&self, obs: &[f32]) -> Result<(Vec<f32>, f32)> {
        self.evaluate_masked(obs, &[])
    }

    /// Whether this policy was trained with action masking, so that the
    /// caller must give it the env's mask (`EnvCore::action_mask`).
    pub fn masks_actions(&self) -> bool {
        self.env_config().mask_actions
    }

    /// The mask this policy acts under in `core`: the env's if the policy
    /// was trained with masking, else none (empty).
    pub fn mask_in(&self, core: &auditrl_env::EnvCore) -> Vec<bool> {
        let mut mask = Vec::new();
        if self.masks_actions() {
            mask.resize(core.num_actions(), true);
            core.action_mask(&mut mask);
        }
        mask
    }

    /// `evaluate` with the actions `mask` forbids at probability 0 (an
    /// empty mask forbids nothing).
    pub fn evaluate_masked(&self, obs: &[f32], mask: &[bool]) -> Result<(Vec<f32>, f32)> {
        if obs.len() != self.config.obs_dim {
            return Err(AgentError::config(
                "observation",
                format!(
                    "{} floats, the policy takes {}",
                    obs.len(),
                    self.config.obs_dim
                ),
            ));
        }
        let (mut logp, mut value) = masked_log_probs(&self.net, obs, mask)?;
        if self.others.is_empty() {
            return Ok((logp, value));
        }
        // The product of the members' distributions, normalised again.
        for net in &self.others {
            let (lp, v) = masked_log_probs(net, obs, mask)?;
            for (a, b) in logp.iter_mut().zip(&lp) {
                *a += b;
            }
            value += v;
        }
        let sum = logp.clone();
        log_softmax(&sum, &mut logp);
        Ok((logp, value / (1 + self.others.len()) as f32))
    }

    /// One action for one observation.
    pub fn act<R: Rng + ?Sized>(
        &self,
        obs: &[f32],
        mask: &[bool],
        mode: ActMode,
        rng: &mut R,
    ) -> Result<Decision> {
        let (logp, value) = self.evaluate_masked(obs, mask)?;
        let action = match mode {
            ActMode::Greedy => argmax(&logp),
            ActMode::Sample => sample(&logp, rng),
        };
        Ok(Decision {
            action,
            probability: logp[action].exp(),
            value,
        })
    }
}

/// One network's log-probabilities (the actions `mask` forbids at
/// probability 0) and value of one observation.
fn masked_log_probs(net: &ActorCritic, obs: &[f32], mask: &[bool]) -> Result<(Vec<f32>, f32)> {
    let x = net.batch(obs, 1)?;
    let (out, _) = net.forward_train(&x)?;
    let mut out = out.flatten_all()?.to_vec1::<f32>()?;
    if !mask.is_empty() && mask.len() != out.len() - 1 {
        return Err(AgentError::config(
            "action_mask",
            format!(
                "{} entries, the policy has {} actions",
                mask.len(),
                out.len() - 1
            ),
        ));
    }
    mask_logits(&mut out[1..], mask);
    let mut logp = vec![0.0; out.len() - 1];
    log_softmax(&out[1..], &mut logp);
    Ok((logp, out[0]))
}

/// Breaks the loops of a greedy policy. A greedy policy is a function of
/// its observation, so once an observation comes back the robot would do
/// the same again and again: a stay that changes nothing, or a round trip
/// between two cells (A -> B -> A). The guard remembers, for every
/// situation it has seen (a [`LoopGuard::situation`] key), the actions taken
/// from it; on seeing one again it takes the most probable action not yet
/// taken from it (never a masked action, at probability 0), so each return
/// tries something new until the situation changes for good (a sample, a
/// new place). Memory is bounded: past [`LoopGuard::MAX_STATES`]
/// situations it starts afresh.
#[derive(Debug, Clone, Default)]
pub struct LoopGuard {
    /// Per situation (its key), the actions taken from it.
    tried: std::collections::HashMap<u64, Vec<usize>>,
    /// Whether the last choice was not the plain argmax.
    overrode: bool,
}

impl LoopGuard {
    /// Situations remembered before the memory is cleared.
    pub const MAX_STATES: usize = 1 << 16;

    pub fn new() -> Self {
        Self::default()
    }

    /// The situation a robot in `env` decides in, observing `obs`. With
    /// target waypoints: where it stands, the cells its rules propose and
    /// how many samples it took. Between two of its samples a lone robot's
    /// observation changes only with where it stands, so alone this tells
    /// apart what the observation does; in a fleet the others' samples
    /// change the region summary and the yields at every step, and a robot
    /// flipping between two targets on either side of it never saw the
    /// same observation twice, so the guard never caught it. A target
    /// another robot takes changes the targets, so a robot turning back
    /// for that is not held. Without target waypoints, the observation's
    /// bits.
    pub fn situation(env: &EnvCore, obs: &[f32]) -> u64 {
        use std::hash::{Hash, Hasher};
        let mut h = std::collections::hash_map::DefaultHasher::new();
        if env.config().target_waypoints {
            (env.position(), env.own_samples()).hash(&mut h);
            for t in env.targets() {
                t.map(|t| t.cell).hash(&mut h);
            }
        } else {
            for v in obs {
                v.to_bits().hash(&mut h);
            }
        }
        h.finish()
    }

    /// The most probable action not yet taken in `situation` (see
    /// [`LoopGuard::situation`]), by the log-probabilities `logp`.
    pub fn choose(&mut self, situation: u64, logp: &[f32]) -> usize {
        if self.tried.len() >= Self::MAX_STATES {
            self.tried.clear();
        }
        let tried = self.tried.entry(situation).or_default();
        // Masked actions (probability 0) are never candidates; once every
        // other action was tried from here, start over.
        let possible = |a: usize| logp[a].exp() > 0.0;
        if (0..logp.len()).all(|a| !possible(a) || tried.contains(&a)) {
            tried.clear();
        }
        let mut best = None;
        for (a, &lp) in logp.iter().enumerate() {
            if tried.contains(&a) || !possible(a) {
                continue;
            }
            if best.is_none_or(|b: usize| lp > logp[b]) {
                best = Some(a);
            }
        }
        let a = best.unwrap_or(0);
        self.overrode = !tried.is_empty();
        tried.push(a);
        a
    }

    /// Whether the guard overrode the plain argmax on its last choice.
    pub fn overriding(&self) -> bool {
        self.overrode
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loop_guard_tries_the_next_best_action_while_nothing_changes() {
        let mut g = LoopGuard::new();
        let logp = [-2.0, -0.1, -1.0, -3.0];
        let (here, there) = (7, 8);
        assert_eq!(g.choose(here, &logp), 1);
        assert!(!g.overriding());
        assert_eq!(g.choose(here, &logp), 2);
        assert!(g.overriding());
        assert_eq!(g.choose(here, &logp), 0);
        // A new situation: argmax again.
        assert_eq!(g.choose(there, &logp), 1);
        assert!(!g.overriding());
        // Back at the first situation (a round trip): the guard
        // remembers what it took there and goes on to the next.
        assert_eq!(g.choose(here, &logp), 3);
        assert!(g.overriding());
        assert_eq!(g.choose(there, &logp), 2);
    }

    #[test]
    fn a_robots_situation_is_where_it_stands_and_what_its_rules_propose() {
        use auditrl_env::{ActionSet, Cell, GridMap};
        let map = GridMap::parse("t", "##########\n#S.......#\n#........#\n##########\n").unwrap();
        let config = EnvConfig {
            action_set: ActionSet::Compass,
            target_waypoints: true,
            ..EnvConfig::default()
        };
        let mut core = EnvCore::new(std::sync::Arc::new(map), config).unwrap();
        let mut obs = vec![0.0; core.obs_dim()];
        core.reset_into(Some(0), &mut obs);
        let (seen, here) = (obs.clone(), LoopGuard::situation(&core, &obs));
        // Another robot samples the far corner, which no rule proposes:
        // the observation changes, the situation does not.
        let far = Cell::new(2, 8);
        assert!(core.targets().iter().flatten().all(|t| t.cell != far));
        core.mark_sampled(far, 0.0, &mut obs);
        assert_ne!(obs, seen);
        assert_eq!(LoopGuard::situation(&core, &obs), here);
        // It samples a cell a rule proposes: a new situation.
        let proposed = core.targets()[0].unwrap().cell;
        core.mark_sampled(proposed, 0.0, &mut obs);
        assert_ne!(LoopGuard::situation(&core, &obs), here);
    }
}
