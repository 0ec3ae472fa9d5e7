//! Evaluation trials: a policy runs whole episodes on maps and each episode
//! is recorded as a trial (the paper's Tables 3-6 and their metrics).

use std::sync::Arc;

use auditrl_env::{AuditEnv, EnvConfig, EnvCore, GridMap, Trial};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::baselines::Baseline;
use crate::distribution::{argmax, sample};
use crate::error::Result;
use crate::policy::{ActMode, LoopGuard, Policy};

/// How an evaluation picks actions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EvalMode {
    pub act: ActMode,
    /// With `Greedy`: break loops where the observation does not change
    /// (see `LoopGuard`). Off, a greedy policy is exactly Algorithm 2.
    pub loop_guard: bool,
}

impl EvalMode {
    /// From a command's flags: sample pi(a|s), or act greedily (with the
    /// loop guard if `loop_guard`; it only applies to greedy actions).
    pub fn new(sample: bool, loop_guard: bool) -> Self {
        Self {
            act: if sample {
                ActMode::Sample
            } else {
                ActMode::Greedy
            },
            loop_guard,
        }
    }

    /// The action `policy` takes on `obs` in `env` in this mode, never one
    /// `mask` forbids (empty: none; see `Policy::mask_in`). `guard` keeps
    /// the loop guard's memory from one decision to the next.
    pub fn choose<R: rand::Rng + ?Sized>(
        &self,
        policy: &Policy,
        guard: &mut LoopGuard,
        env: &EnvCore,
        obs: &[f32],
        mask: &[bool],
        rng: &mut R,
    ) -> Result<usize> {
        let (logp, _) = policy.evaluate_masked(obs, mask)?;
        Ok(match (self.act, self.loop_guard) {
            (ActMode::Sample, _) => sample(&logp, rng),
            (ActMode::Greedy, false) => argmax(&logp),
            (ActMode::Greedy, true) => guard.choose(LoopGuard::situation(env, obs), &logp),
        })
    }

    pub fn label(&self) -> &'static str {
        match (self.act, self.loop_guard) {
            (ActMode::Sample, _) => "sampled",
            (ActMode::Greedy, true) => "greedy+guard",
            (ActMode::Greedy, false) => "greedy",
        }
    }
}

/// One episode on `map` with actions from `choose(env, rng)`, as a trial.
pub fn run_episode(
    map: Arc<GridMap>,
    env_config: EnvConfig,
    seed: u64,
    mut choose: impl FnMut(&AuditEnv, &mut ChaCha8Rng) -> Result<usize>,
) -> Result<Trial> {
    let mut env = AuditEnv::new(map.clone(), env_config)?;
    env.reset(Some(seed));
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut trial = Trial::new(&map, &env_config);
    loop {
        let action = choose(&env, &mut rng)?;
        let t = env.step(action)?;
        trial.record(&t.info);
        if t.terminated || t.truncated {
            return Ok(trial);
        }
    }
}

/// One episode of `policy` on `map`, as a trial. Also returns how many
/// times the loop guard overrode the greedy action.
pub fn run_trial(
    policy: &Policy,
    map: Arc<GridMap>,
    env_config: EnvConfig,
    mode: EvalMode,
    seed: u64,
) -> Result<(Trial, usize)> {
    policy.check_env(&env_config, env_config.obs_dim(map.rows(), map.cols()))?;
    let mut guard = LoopGuard::new();
    let mut overrides = 0;
    let trial = run_episode(map, env_config, seed, |env, rng| {
        let mask = policy.mask_in(env.core());
        let a = mode.choose(
            policy,
            &mut guard,
            env.core(),
            env.observation(),
            &mask,
            rng,
        )?;
        overrides += (mode.loop_guard && guard.overriding()) as usize;
        Ok(a)
    })?;
    Ok((trial, overrides))
}

/// One episode of a baseline on `map`, as a trial.
pub fn run_baseline(
    baseline: Baseline,
    map: Arc<GridMap>,
    env_config: EnvConfig,
    seed: u64,
) -> Result<Trial> {
    run_episode(map, env_config, seed, |env, rng| Ok(baseline.act(env, rng)))
}

/// Means over trials of the metrics a summary reports.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct TrialSummary {
    pub trials: usize,
    pub reward: f64,
    pub accuracy: f64,
    pub type_i: f64,
    pub type_ii: f64,
    pub recall: f64,
    pub precision: f64,
    pub samples: f64,
    pub collisions: f64,
    pub path_m: f64,
    pub time_s: f64,
}

impl TrialSummary {
    pub fn of(trials: &[&Trial]) -> Self {
        let n = trials.len().max(1) as f64;
        let mean = |f: &dyn Fn(&Trial) -> f64| trials.iter().map(|t| f(t)).sum::<f64>() / n;
        // Ratios with no denominator (no samples, no dirt) are left out of
        // their mean rather than counted as 0 or 1.
        let mean_opt = |f: &dyn Fn(&Trial) -> Option<f64>| {
            let v: Vec<f64> = trials.iter().filter_map(|t| f(t)).collect();
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        Self {
            trials: trials.len(),
            reward: mean(&|t| t.total_reward),
            accuracy: mean_opt(&|t| t.decision_accuracy()),
            type_i: mean(&|t| t.type_i_errors() as f64),
            type_ii: mean(&|t| t.type_ii_errors() as f64),
            recall: mean_opt(&|t| t.recall()),
            precision: mean_opt(&|t| t.precision()),
            samples: mean(&|t| t.samples as f64),
            collisions: mean(&|t| t.collisions() as f64),
            path_m: mean(&|t| t.path_length_m),
            time_s: mean(&|t| t.time_taken_s()),
        }
    }
}
