"""A fleet of audit robots on one map as a PettingZoo ``ParallelEnv``.

One agent per robot (``robot_0`` ...). The robots share the sampled set
(a cell one robot sampled reads as sampled to all, and sampling it again is
a repeat), block each other's moves (a collision), and start on the map's
start and its nearest free cells, as ``auditrl fleet`` runs them. With
``config={"robots_channel": True}`` each robot also sees where the others
are. The fleet's episode ends for every robot at once; the agents list is
then empty until ``reset``.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from auditrl import _auditrl, _bind_views, _config_args, _one_action, _observation_space

__all__ = ["FleetParallelEnv"]


class FleetParallelEnv(ParallelEnv):
    """``robots`` robots on ``map`` (any map spec the CLI takes)."""

    metadata = {"name": "auditrl_fleet_v0", "render_modes": []}

    def __init__(
        self,
        map: str = "paper-1",
        robots: int = 2,
        *,
        config: dict | None = None,
        config_file: str | None = None,
        action_set: str | None = None,
        observation: str | None = None,
    ):
        if isinstance(robots, bool) or not isinstance(robots, int) or robots < 1:
            raise ValueError(f"robots: needs an integer of 1 or more, got {robots!r}")
        self._core = _auditrl.VecCore(
            map, 1, robots, **_config_args(config, config_file, action_set, observation)
        )
        self.possible_agents = [f"robot_{i}" for i in range(robots)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.observation_spaces = {
            a: _observation_space(self._core.obs_dim) for a in self.possible_agents
        }
        self.action_spaces = {
            a: spaces.Discrete(self._core.num_actions) for a in self.possible_agents
        }
        _bind_views(self, self._core)
        self._actions = np.zeros(robots, dtype=np.int64)
        self._seed = 0

    def observation_space(self, agent):
        return self.observation_spaces[agent]

    def action_space(self, agent):
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            if seed < 0:
                raise ValueError(f"seed {seed}: needs 0 or more")
            self._seed = int(seed)
        else:
            self._seed += 1
        self._core.reset(self._seed)
        self.agents = list(self.possible_agents)
        positions = self._core.positions()
        obs = {a: self._obs[i].copy() for a, i in self._index.items()}
        infos = {a: {"position": positions[i]} for a, i in self._index.items()}
        return obs, infos

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise ValueError("step: the episode is over; call reset")
        missing = [a for a in self.agents if a not in actions]
        unknown = [a for a in actions if a not in self._index]
        if missing or unknown:
            raise ValueError(f"actions: missing {missing}, unknown {unknown}")
        for a, act in actions.items():
            self._actions[self._index[a]] = _one_action(act)
        done = self._core.step(self._actions)
        # When the episode ended, the native env has already reset: the
        # observations to return are the final ones.
        rows = self._final_obs if done else self._obs
        obs, rewards, terms, truncs, infos = {}, {}, {}, {}, {}
        for a in self.agents:
            i = self._index[a]
            obs[a] = rows[i].copy()
            rewards[a] = float(self._rewards[i])
            terms[a] = bool(self._terminated[i])
            truncs[a] = bool(self._truncated[i])
            infos[a] = json.loads(self._core.info(i))
        if done:
            self.agents = []
        return obs, rewards, terms, truncs, infos

    def close(self):
        pass
