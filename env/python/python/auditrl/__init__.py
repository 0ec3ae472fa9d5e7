"""auditrl's dirt-exploration environment, from Python.

- ``AuditEnv``: one robot, a ``gymnasium.Env``.
- ``AuditVectorEnv``: N envs stepped in one native call, a
  ``gymnasium.vector.VectorEnv`` (autoreset in the same step, as
  ``AutoresetMode.SAME_STEP`` defines it: the final observation is in
  ``infos["final_obs"]``).
- ``FleetParallelEnv`` (in ``auditrl.fleet``): a fleet of robots sharing
  their samples, a PettingZoo ``ParallelEnv``.

Maps are the CLI's map specs (``paper-1``, ``gen:20x20:floor:dirt=0.1:seed=7``,
a map file, a ROS ``.yaml``); the env config is the CLI's ``--env-config``
file (``config_file``), a dict of the same fields (``config``), and
``action_set`` / ``observation`` as ``--action-set`` / ``--observation``.
Every error the CLI names is raised as a ``ValueError`` with its message.
"""

from __future__ import annotations

import copy
import json
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from auditrl import _auditrl

__all__ = ["AuditEnv", "AuditVectorEnv", "Map", "__version__"]
__version__ = _auditrl.__version__

#: A map with its dirt and metric frame (``Map("paper-1").dirt(row, col)``,
#: ``cell_of(x, y)``, ``centre(row, col)``, ``path(start, goal)``: A*).
Map = _auditrl.Map


def _config_args(config: dict | None, config_file: str | None, action_set, observation):
    return dict(
        config_file=None if config_file is None else str(config_file),
        config_json=None if config is None else json.dumps(config),
        action_set=action_set,
        observation=observation,
    )


def _bind_views(env, core) -> None:
    """The native buffers' numpy views, bound once: every step updates them
    in place."""
    env._obs = core.observations()
    env._final_obs = core.final_observations()
    env._rewards = core.rewards()
    env._terminated = core.terminated()
    env._truncated = core.truncated()


def _observation_space(obs_dim: int) -> spaces.Box:
    # Every channel, summary and position value lies in [0, 1].
    return spaces.Box(0.0, 1.0, shape=(obs_dim,), dtype=np.float32)


class AuditEnv(gym.Env):
    """One audit robot on one map: the MDP of ``auditrl env step``.

    ``step`` returns the info ``auditrl env step`` prints (waypoint, action,
    collided, score, unique, truly_dirty, seconds, reward terms, ...), and
    ``action_masks()`` the actions allowed now (every one unless the config
    sets ``mask_actions``). The same seed gives the same trajectory as
    ``auditrl env step MAP --seed S``.
    """

    metadata = {"render_modes": ["ansi"]}

    def __init__(
        self,
        map: str = "paper-1",
        *,
        config: dict | None = None,
        config_file: str | None = None,
        action_set: str | None = None,
        observation: str | None = None,
        render_mode: str | None = None,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}: known: ansi")
        self._core = _auditrl.Env(map, **_config_args(config, config_file, action_set, observation))
        self.render_mode = render_mode
        self.observation_space = _observation_space(self._core.obs_dim)
        self.action_space = spaces.Discrete(self._core.num_actions)
        self.config = json.loads(self._core.config_json)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None and seed < 0:
            raise ValueError(f"seed {seed}: needs 0 or more")
        obs = self._core.reset(seed)
        return obs, {"position": self._core.position}

    def step(self, action):
        a = _one_action(action)
        obs, reward, terminated, truncated, info = self._core.step(a)
        return obs, float(reward), terminated, truncated, json.loads(info)

    def action_masks(self) -> np.ndarray:
        return self._core.action_masks()

    def render(self):
        if self.render_mode == "ansi":
            return self._core.render_text()
        return None


def _one_action(action) -> int:
    if isinstance(action, (bool, np.bool_)):
        raise ValueError(f"action {action!r}: needs an integer")
    if isinstance(action, np.ndarray):
        if action.shape != () or not np.issubdtype(action.dtype, np.integer):
            raise ValueError(
                f"action: needs one integer, got an array of shape {action.shape} and dtype {action.dtype}"
            )
        return int(action)
    if isinstance(action, (int, np.integer)):
        return int(action)
    raise ValueError(f"action {action!r}: needs an integer")


class AuditVectorEnv(VectorEnv):
    """``num_envs`` envs stepped in one native call.

    Envs cycle through ``maps`` (a comma-separated list of specs, seed
    ranges and suites as ``--maps`` takes). With ``copy=False`` (the
    default) the observations, rewards, terminations and truncations
    returned are views of the native buffers, overwritten in place by the
    next ``step``: copy what you keep. An env whose episode ends is reset in
    the same step; its final observation is row ``i`` of
    ``infos["final_obs"]`` (an ``num_envs x obs_dim`` array; the mask
    ``infos["_final_obs"]`` says which rows are final) and its last step's
    info is in ``infos["final_info"]``, one array per field of the info
    ``auditrl env step`` prints (``final_info["episode_reward"][i]``,
    ``final_info["terms"]["dirt"][i]``; ``score`` is NaN where the step did
    not sample). A step in which no episode ended returns ``{}``.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        maps: str = "paper-1,paper-2,paper-3,paper-4",
        num_envs: int = 64,
        *,
        config: dict | None = None,
        config_file: str | None = None,
        action_set: str | None = None,
        observation: str | None = None,
        copy: bool = False,
        robots: int = 1,
    ):
        self._core = _auditrl.VecCore(
            maps, num_envs, robots, **_config_args(config, config_file, action_set, observation)
        )
        self.num_envs = self._core.num_envs
        self.copy = copy
        self.single_observation_space = _observation_space(self._core.obs_dim)
        self.single_action_space = spaces.Discrete(self._core.num_actions)
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, self.num_envs
        )
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        _bind_views(self, self._core)
        self._ended = self._core.ended()
        self._infos = self._final_infos()
        self._seed = 0

    def _final_infos(self) -> dict[str, Any]:
        """The infos of a step in which episodes ended: built once, of
        views the native step fills (Gymnasium's vector-info layout: one
        array per field, and a mask ``_field`` of the envs that have it)."""
        info: dict[str, Any] = {}
        for name, column in self._core.info_columns().items():
            *parents, leaf = name.split(".")
            node = info
            for p in parents:
                node = node.setdefault(p, {})
                info[f"_{p}"] = self._ended
            node[leaf] = column
            node[f"_{leaf}"] = self._ended
        return {
            "final_obs": self._final_obs,
            "_final_obs": self._ended,
            "final_info": info,
            "_final_info": self._ended,
        }

    def reset(self, *, seed: int | list | None = None, options: dict | None = None):
        if isinstance(seed, (list, tuple)):
            raise ValueError("seed: one integer seeds every env (env i from (seed, i))")
        if seed is not None:
            if seed < 0:
                raise ValueError(f"seed {seed}: needs 0 or more")
            self._seed = int(seed)
        else:
            self._seed += 1
        self._core.reset(self._seed)
        return self._out(self._obs), {}

    def step(self, actions):
        a = np.asarray(actions)
        if a.shape != (self.num_envs,) or a.dtype.kind not in "iu":
            raise ValueError(
                f"actions: needs {self.num_envs} integers, got shape {a.shape} and dtype {a.dtype}"
            )
        done = self._core.step(a if a.dtype == np.int64 else a.astype(np.int64))
        if done:
            infos = copy.deepcopy(self._infos) if self.copy else self._infos
        else:
            infos = {}
        return (
            self._out(self._obs),
            self._out(self._rewards),
            self._out(self._terminated),
            self._out(self._truncated),
            infos,
        )

    def action_masks(self) -> np.ndarray:
        return self._out(self._core.action_masks())

    def _out(self, a: np.ndarray) -> np.ndarray:
        return a.copy() if self.copy else a
