//! One robot of a fleet mission, as both clocks run it (the discrete-event
//! mission of `mission.rs` and a robot process of `member.rs`): its env and
//! observation, its controller, its trial table, and the one step rule.
//!
//! A step: show the controller where the others stand (the robots channel,
//! if the policy has one), take its action, veto a sample of a cell the
//! robot knows to be sampled (counted), move (into another robot's cell is
//! a collision), record the waypoint, and say how long it took by the
//! paper's motion model.

use std::sync::Arc;

use auditrl_comms::{RobotId, Sample};
use auditrl_env::{Cell, EnvConfig, EnvCore, GridMap, StepInfo, Trial};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::fleet::controller::Controller;

pub struct AuditRobot {
    pub id: RobotId,
    pub env: EnvCore,
    pub obs: Vec<f32>,
    pub controller: Controller,
    pub trial: Trial,
    rng: ChaCha8Rng,
    pub steps: u32,
    /// Samples not taken because the robot knew the cell was sampled.
    pub vetoed: usize,
    /// Samples of others it took in (cells new to it).
    pub heard: usize,
}

/// What one step did.
pub struct Step {
    pub info: StepInfo,
    /// The controller asked to sample a cell the robot knew was sampled.
    pub vetoed: bool,
    /// How long it took, mission seconds.
    pub seconds: f64,
}

impl AuditRobot {
    /// Robot `id` at `start`, seeded by (mission seed, id).
    pub fn new(
        id: RobotId,
        map: Arc<GridMap>,
        env_cfg: EnvConfig,
        controller: Controller,
        start: Cell,
        seed: u64,
    ) -> anyhow::Result<Self> {
        controller.check_env(&env_cfg, &map)?;
        let mut env = EnvCore::new(map.clone(), env_cfg)?;
        let mut obs = vec![0.0; env.obs_dim()];
        let seed = auditrl_env::vec_env::env_seed(seed, id as usize);
        env.reset_at(Some(seed), start, &mut obs);
        env.set_territory(controller.territory(), &mut obs);
        Ok(Self {
            id,
            trial: Trial::starting_at(&map, &env_cfg, start),
            env,
            obs,
            controller,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x5eed),
            steps: 0,
            vetoed: 0,
            heard: 0,
        })
    }

    /// Takes in another robot's sample: the cell is sampled for it now.
    pub fn hear(&mut self, sample: &Sample) {
        if self
            .env
            .mark_sampled(sample.cell, sample.score, &mut self.obs)
        {
            self.heard += 1;
        }
        self.trial.mark_known(sample.cell);
    }

    /// One decision and its move, with the other robots on `others`.
    pub fn step(&mut self, others: &[Cell]) -> anyhow::Result<Step> {
        self.env.write_robots(others, &mut self.obs);
        let mut action = self
            .controller
            .choose(&self.env, &self.obs, others, &mut self.rng)?;
        let map = self.env.map().clone();
        let pos = self.env.position();
        let (dr, dc) = self.env.config().action_set.deltas()[action >> 1];
        let target = map
            .offset(pos, dr, dc)
            .filter(|c| !map.is_obstacle(*c) && !others.contains(c))
            .unwrap_or(pos);
        let vetoed = action & 1 == 1 && self.env.is_sampled(target);
        if vetoed {
            action &= !1;
            self.vetoed += 1;
        }
        let info = self.env.step_among(action, &mut self.obs, others)?;
        self.trial.record(&info);
        self.steps += 1;
        let seconds = info.seconds as f64;
        Ok(Step {
            info,
            vetoed,
            seconds,
        })
    }
}
