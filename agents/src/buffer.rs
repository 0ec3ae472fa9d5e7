//! The rollout buffer and GAE (Schulman et al. 2016), shared by every
//! on-policy algorithm (Stable-Baselines3's `RolloutBuffer`).
//!
//! Storage is time-major: index `t * num_envs + e`. A step that **truncated**
//! (hit the step limit) has `gamma * V(s_final)` added to its reward, where
//! `s_final` is the observation the episode ended on, and is then treated as
//! an episode end: the return bootstraps through truncation. A step that
//! **terminated** (reached the reward cap) is an end with no bootstrap.

use serde::{Deserialize, Serialize};

use crate::learner::Rows;

/// GAE settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GaeConfig {
    pub gamma: f32,
    pub lambda: f32,
    /// `None`: discount `gamma` per step (the paper). `Some(tau)`: a step
    /// that took `dt` mission seconds is discounted by `gamma^(dt / tau)`
    /// (a semi-MDP), so time spent sampling costs future reward as time
    /// spent driving does.
    pub discount_seconds: Option<f32>,
}

impl GaeConfig {
    /// The discount of a step that took `seconds`.
    #[inline]
    pub fn discount(&self, seconds: f32) -> f32 {
        match self.discount_seconds {
            None => self.gamma,
            Some(tau) => self.gamma.powf(seconds / tau),
        }
    }
}

#[derive(Debug, Clone)]
pub struct RolloutBuffer {
    pub num_steps: usize,
    pub num_envs: usize,
    pub obs_dim: usize,
    pub num_actions: usize,
    pub obs: Vec<f32>,
    /// log pi_old(.|s) of every action, `num_actions` per transition (for
    /// algorithms that need the whole old distribution, e.g. a KL penalty).
    pub policy_log_probs: Vec<f32>,
    /// The actions allowed in each state, `num_actions` per transition (all
    /// true unless the env masks actions: `EnvConfig::mask_actions`).
    pub masks: Vec<bool>,
    pub actions: Vec<u32>,
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
    pub rewards: Vec<f32>,
    /// Mission seconds each step took (read only with
    /// `GaeConfig::discount_seconds`).
    pub seconds: Vec<f32>,
    /// The step ended its episode (terminated or truncated).
    pub dones: Vec<bool>,
    pub advantages: Vec<f32>,
    pub returns: Vec<f32>,
    /// Target truth per target action (`EnvCore::target_truth`),
    /// `target_actions` per transition: kept only for the target-dirt loss
    /// (`with_target_truth`), else empty.
    pub target_truth: Vec<f32>,
    pub target_actions: usize,
    len: usize,
}

impl RolloutBuffer {
    pub fn new(num_steps: usize, num_envs: usize, obs_dim: usize, num_actions: usize) -> Self {
        let n = num_steps * num_envs;
        Self {
            num_steps,
            num_envs,
            obs_dim,
            num_actions,
            obs: vec![0.0; n * obs_dim],
            policy_log_probs: vec![0.0; n * num_actions],
            masks: vec![true; n * num_actions],
            actions: vec![0; n],
            log_probs: vec![0.0; n],
            values: vec![0.0; n],
            rewards: vec![0.0; n],
            seconds: vec![0.0; n],
            dones: vec![false; n],
            advantages: vec![0.0; n],
            returns: vec![0.0; n],
            target_truth: Vec::new(),
            target_actions: 0,
            len: 0,
        }
    }

    /// The buffer keeping each step's truth of `target_actions` targets too.
    pub fn with_target_truth(mut self, target_actions: usize) -> Self {
        self.target_actions = target_actions;
        self.target_truth = vec![-1.0; self.capacity() * target_actions];
        self
    }

    /// The first `n` transitions as the rows of a gradient step.
    pub fn rows(&self, n: usize) -> Rows<'_> {
        Rows {
            obs: &self.obs[..n * self.obs_dim],
            masks: &self.masks[..n * self.num_actions],
            target_truth: &self.target_truth[..n * self.target_actions],
            len: n,
        }
    }

    /// Number of transitions in a full buffer.
    pub fn capacity(&self) -> usize {
        self.num_steps * self.num_envs
    }

    /// Steps stored so far (0 to `num_steps`).
    pub fn steps_stored(&self) -> usize {
        self.len
    }

    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Row `t` of the observations, for the policy to fill before acting.
    pub fn obs_row_mut(&mut self, t: usize) -> &mut [f32] {
        let d = self.num_envs * self.obs_dim;
        &mut self.obs[t * d..(t + 1) * d]
    }

    /// Row `t` of the old policy's log-probabilities (`num_envs x num_actions`).
    pub fn policy_row_mut(&mut self, t: usize) -> &mut [f32] {
        let d = self.num_envs * self.num_actions;
        &mut self.policy_log_probs[t * d..(t + 1) * d]
    }

    /// Row `t` of the action masks (`num_envs x num_actions`), for the
    /// rollout to fill before acting.
    pub fn mask_row_mut(&mut self, t: usize) -> &mut [bool] {
        let d = self.num_envs * self.num_actions;
        &mut self.masks[t * d..(t + 1) * d]
    }

    /// Row `t` of the target truth (`num_envs x target_actions`; empty
    /// without it), for the rollout to fill before acting.
    pub fn target_truth_row_mut(&mut self, t: usize) -> &mut [f32] {
        let d = self.num_envs * self.target_actions;
        &mut self.target_truth[t * d..(t + 1) * d]
    }

    /// Row `t` of the step durations (`num_envs`), for the rollout to fill
    /// after stepping.
    pub fn seconds_row_mut(&mut self, t: usize) -> &mut [f32] {
        &mut self.seconds[t * self.num_envs..(t + 1) * self.num_envs]
    }

    /// Records step `t` of every env (observations already written by
    /// `obs_row_mut`). `rewards` already include any truncation bootstrap.
    pub fn push(
        &mut self,
        actions: &[u32],
        log_probs: &[f32],
        values: &[f32],
        rewards: &[f32],
        dones: &[bool],
    ) {
        let t = self.len;
        assert!(t < self.num_steps, "rollout buffer is full");
        let r = t * self.num_envs..(t + 1) * self.num_envs;
        self.actions[r.clone()].copy_from_slice(actions);
        self.log_probs[r.clone()].copy_from_slice(log_probs);
        self.values[r.clone()].copy_from_slice(values);
        self.rewards[r.clone()].copy_from_slice(rewards);
        self.dones[r].copy_from_slice(dones);
        self.len += 1;
    }

    /// GAE advantages and returns (`advantages + values`), given the value
    /// of the observation after the last step.
    ///
    /// `delta_t = r_t + gamma_t V(s_{t+1}) (1 - done_t) - V(s_t)`,
    /// `A_t = delta_t + gamma_t lambda (1 - done_t) A_{t+1}`, with
    /// `gamma_t = GaeConfig::discount(seconds_t)` (`gamma` per step unless
    /// discounting by time).
    pub fn compute_gae(&mut self, last_values: &[f32], cfg: GaeConfig) {
        let n = self.num_envs;
        let steps = self.len;
        for (e, &last) in last_values.iter().enumerate().take(n) {
            let mut next_adv = 0.0f32;
            let mut next_value = last;
            for t in (0..steps).rev() {
                let i = t * n + e;
                let not_done = if self.dones[i] { 0.0 } else { 1.0 };
                let gamma = cfg.discount(self.seconds[i]);
                let delta = self.rewards[i] + gamma * next_value * not_done - self.values[i];
                next_adv = delta + gamma * cfg.lambda * not_done * next_adv;
                self.advantages[i] = next_adv;
                self.returns[i] = next_adv + self.values[i];
                next_value = self.values[i];
            }
        }
    }

    /// Number of transitions stored.
    pub fn len(&self) -> usize {
        self.len * self.num_envs
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gae_by_hand_with_termination_and_truncation() {
        // One env, 4 steps; step 1 terminates, step 3 is the last stored.
        let mut b = RolloutBuffer::new(4, 1, 1, 2);
        let g = GaeConfig {
            gamma: 0.9,
            lambda: 0.5,
            discount_seconds: None,
        };
        let v = [1.0, 2.0, 3.0, 4.0];
        let r = [1.0, 2.0, 0.5, 1.0];
        let d = [false, true, false, false];
        for t in 0..4 {
            b.push(&[0], &[0.0], &[v[t]], &[r[t]], &[d[t]]);
        }
        b.compute_gae(&[10.0], g);
        // Hand computation, backwards:
        // t3: delta = 1 + 0.9*10 - 4 = 6; A3 = 6
        // t2: delta = 0.5 + 0.9*4 - 3 = 1.1; A2 = 1.1 + 0.45*6 = 3.8
        // t1 (terminated): delta = 2 - 2 = 0; A1 = 0
        // t0: delta = 1 + 0.9*2 - 1 = 1.8; A0 = 1.8 + 0.45*0 = 1.8
        let want = [1.8, 0.0, 3.8, 6.0];
        for t in 0..4 {
            assert!(
                (b.advantages[t] - want[t]).abs() < 1e-6,
                "A{t} {}",
                b.advantages[t]
            );
            assert!((b.returns[t] - (want[t] + v[t])).abs() < 1e-6);
        }
    }

    #[test]
    fn truncation_bootstraps_through_the_reward() {
        // A truncated step with the bootstrap folded into its reward
        // (r + gamma V(s_final)) and done = true gives the same advantage as
        // a step that continues into s_final with that value.
        let g = GaeConfig {
            gamma: 0.99,
            lambda: 0.95,
            discount_seconds: None,
        };
        let v_final = 5.0;
        let mut trunc = RolloutBuffer::new(1, 1, 1, 2);
        trunc.push(&[0], &[0.0], &[2.0], &[1.0 + 0.99 * v_final], &[true]);
        trunc.compute_gae(&[123.0], g); // the next episode's value is ignored
        let mut cont = RolloutBuffer::new(1, 1, 1, 2);
        cont.push(&[0], &[0.0], &[2.0], &[1.0], &[false]);
        cont.compute_gae(&[v_final], g);
        assert!((trunc.advantages[0] - cont.advantages[0]).abs() < 1e-6);
        assert!((trunc.advantages[0] - (1.0 + 0.99 * 5.0 - 2.0)).abs() < 1e-6);
    }

    #[test]
    fn envs_are_independent() {
        let mut b = RolloutBuffer::new(2, 2, 1, 2);
        let g = GaeConfig {
            gamma: 1.0,
            lambda: 1.0,
            discount_seconds: None,
        };
        b.push(
            &[0, 0],
            &[0.0; 2],
            &[0.0, 0.0],
            &[1.0, 10.0],
            &[false, true],
        );
        b.push(
            &[0, 0],
            &[0.0; 2],
            &[0.0, 0.0],
            &[2.0, 20.0],
            &[false, false],
        );
        b.compute_gae(&[0.0, 0.0], g);
        assert_eq!(b.advantages, vec![3.0, 10.0, 2.0, 20.0]);
    }

    #[test]
    fn time_discounting_by_hand() {
        // Two steps of 9 s (move + sample) and 4 s (move), tau 4 s:
        // gamma_0 = 0.9^2.25, gamma_1 = 0.9.
        let g = GaeConfig {
            gamma: 0.9,
            lambda: 1.0,
            discount_seconds: Some(4.0),
        };
        let mut b = RolloutBuffer::new(2, 1, 1, 2);
        b.push(&[0], &[0.0], &[0.0], &[1.0], &[false]);
        b.seconds_row_mut(0)[0] = 9.0;
        b.push(&[0], &[0.0], &[0.0], &[2.0], &[false]);
        b.seconds_row_mut(1)[0] = 4.0;
        b.compute_gae(&[10.0], g);
        let a1 = 2.0 + 0.9 * 10.0;
        let a0 = 1.0 + 0.9f32.powf(2.25) * a1;
        assert!((b.advantages[1] - a1).abs() < 1e-5, "{}", b.advantages[1]);
        assert!((b.advantages[0] - a0).abs() < 1e-5, "{}", b.advantages[0]);
    }
}
