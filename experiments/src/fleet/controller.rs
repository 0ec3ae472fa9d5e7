//! What drives a robot: a learned policy or a heuristic, behind one
//! interface, so that evaluation, fleet missions (in-process and robot
//! processes) and deployment take either and every learned figure can
//! stand beside a heuristic's on the same maps.

use std::path::{Path, PathBuf};

use anyhow::Context;
use auditrl_agents::baselines::{give_way, Baseline, Heuristic};
use auditrl_agents::evaluation::EvalMode;
use auditrl_agents::policy::{LoopGuard, Policy};
use auditrl_agents::territory::territories;
use auditrl_env::{ActionSet, Cell, EnvConfig, EnvCore, EpisodeConfig, GridMap};
use rand::Rng;

/// What a command was asked to run: a checkpoint (with how it acts) or a
/// heuristic by name.
#[derive(Debug, Clone, PartialEq)]
pub enum ControllerSpec {
    Learned { checkpoint: PathBuf, mode: EvalMode },
    Heuristic(Baseline),
}

impl ControllerSpec {
    /// From a command's `--checkpoint` / `--baseline` flags (exactly one).
    pub fn from_flags(
        checkpoint: Option<&Path>,
        baseline: Option<&str>,
        mode: EvalMode,
    ) -> anyhow::Result<Self> {
        match (checkpoint, baseline) {
            (Some(_), Some(_)) => anyhow::bail!(
                "--checkpoint and --baseline both given: a robot is driven by a policy or by a heuristic, not both"
            ),
            (Some(c), None) => Ok(Self::Learned {
                checkpoint: c.to_path_buf(),
                mode,
            }),
            (None, Some(b)) => Ok(Self::Heuristic(Baseline::by_name(b)?)),
            (None, None) => anyhow::bail!("give --checkpoint DIR or --baseline NAME"),
        }
    }

    /// A short name for tables: the heuristic's, or `learned (MODE)`.
    pub fn label(&self) -> String {
        match self {
            Self::Learned { mode, .. } => format!("learned ({})", mode.label()),
            Self::Heuristic(b) => b.name(),
        }
    }

    /// The controller of robot `robot` of a fleet of `robots` (a
    /// heuristic's territory is the fleet's split only with `share`: alone,
    /// a robot knows nothing of the others).
    pub fn build(
        &self,
        map: &GridMap,
        robot: usize,
        robots: usize,
        share: bool,
    ) -> anyhow::Result<Controller> {
        self.build_in(map, robot, fleet_split(map, robots, share).as_deref())
    }

    /// The controllers of every robot of a fleet of `robots`, the split
    /// computed once.
    pub fn build_fleet(
        &self,
        map: &GridMap,
        robots: usize,
        share: bool,
    ) -> anyhow::Result<Vec<Controller>> {
        let split = fleet_split(map, robots, share);
        (0..robots)
            .map(|r| self.build_in(map, r, split.as_deref()))
            .collect()
    }

    /// Robot `robot`'s controller in the fleet split `split` (none: alone).
    fn build_in(
        &self,
        map: &GridMap,
        robot: usize,
        split: Option<&[usize]>,
    ) -> anyhow::Result<Controller> {
        Ok(match self {
            Self::Learned { checkpoint, mode } => {
                let policy = Policy::load_robot(checkpoint, robot)
                    .with_context(|| format!("loading {}", checkpoint.display()))?;
                // Target waypoints keep to the robot's territory, as a
                // heuristic's sweep does.
                let territory = split
                    .filter(|_| policy.env_config().target_waypoints)
                    .map(|owner| owner.iter().map(|&o| o == robot).collect());
                Controller::Learned {
                    policy: Box::new(policy),
                    mode: *mode,
                    guard: LoopGuard::new(),
                    territory,
                }
            }
            Self::Heuristic(b) => Controller::Heuristic(match split {
                Some(owner) => Heuristic::in_split(*b, map, owner, robot),
                None => Heuristic::new(*b, map, 0, 1),
            }),
        })
    }
}

/// The territories of a fleet of `robots` that shares its samples; none for
/// a lone robot or a fleet that does not share (each robot audits the
/// whole map).
fn fleet_split(map: &GridMap, robots: usize, share: bool) -> Option<Vec<usize>> {
    (share && robots > 1).then(|| territories(map, robots))
}

/// One robot's decision maker.
pub enum Controller {
    Learned {
        policy: Box<Policy>,
        mode: EvalMode,
        guard: LoopGuard,
        /// The cells its target waypoints keep to (a fleet's split), if any.
        territory: Option<Vec<bool>>,
    },
    Heuristic(Heuristic),
}

impl Controller {
    /// A short name for tables, as [`ControllerSpec::label`] gives it.
    pub fn label(&self) -> String {
        match self {
            Self::Learned { mode, .. } => format!("learned ({})", mode.label()),
            Self::Heuristic(h) => h.kind().name(),
        }
    }

    /// The action in `env` (observation `obs`) with other robots on `others`:
    /// a move and sensor state, `2 * p + S`.
    pub fn choose<R: Rng + ?Sized>(
        &mut self,
        env: &EnvCore,
        obs: &[f32],
        others: &[Cell],
        rng: &mut R,
    ) -> anyhow::Result<usize> {
        Ok(match self {
            Self::Learned {
                policy,
                mode,
                guard,
                ..
            } => {
                let mask = policy.mask_in(env);
                let action = mode.choose(policy, guard, env, obs, &mask, rng)?;
                // A target waypoint becomes its first move here, so every
                // caller drives moves (see `EnvCore::resolve_action`); its
                // path ignores the other robots, so the path gives way to
                // them as a heuristic's does. A chosen move is the policy's.
                let moved = env.resolve_action(action);
                if env.is_target_action(action) {
                    give_way(moved, env, others, rng)
                } else {
                    moved
                }
            }
            Self::Heuristic(h) => h.act(env, others, rng),
        })
    }

    /// The territory a learned robot's target waypoints keep to (see
    /// `EnvCore::set_territory`); none for a heuristic (its own) or alone.
    pub fn territory(&self) -> Option<Vec<bool>> {
        match self {
            Self::Learned { territory, .. } => territory.clone(),
            Self::Heuristic(_) => None,
        }
    }

    /// The env a mission runs this controller in: a policy's own settings,
    /// a heuristic's `heuristic_env` (its sensor and motion model; compass
    /// moves), with the episode limits lifted (the mission decides when to
    /// stop).
    pub fn mission_env(&self, heuristic_env: &EnvConfig) -> EnvConfig {
        lift_episode(match self {
            Self::Learned { policy, .. } => *policy.env_config(),
            Self::Heuristic(_) => EnvConfig {
                action_set: ActionSet::Compass,
                ..*heuristic_env
            },
        })
    }

    /// The episode a deployment runs: a policy's own (its reward cap and
    /// step limit); a heuristic's, twice the map's free cells in steps.
    pub fn episode(&self, map: &GridMap) -> EpisodeConfig {
        match self {
            Self::Learned { policy, .. } => policy.env_config().episode,
            Self::Heuristic(_) => EpisodeConfig {
                max_steps: crate::fleet::mission::default_budget(map),
                ..EpisodeConfig::unlimited()
            },
        }
    }

    /// Refuses an env this controller cannot run in (a policy's observation
    /// layout and action set must match).
    pub fn check_env(&self, env: &EnvConfig, map: &GridMap) -> anyhow::Result<()> {
        if let Self::Learned { policy, .. } = self {
            policy
                .check_env(env, env.obs_dim(map.rows(), map.cols()))
                .with_context(|| format!("the policy cannot run on map {}", map.name))?;
        }
        Ok(())
    }
}

/// `env` with the episode limits lifted: a mission or a deployment decides
/// when to stop, not the training episode's reward cap or step limit.
pub fn lift_episode(mut env: EnvConfig) -> EnvConfig {
    env.episode = EpisodeConfig::unlimited();
    env
}
