"""The Python package against the ecosystem's own checkers and against the
`auditrl` binary. Run by `.ci/run` (pytest env/python/tests); the binary is
$AUDITRL_BIN, else target/debug/auditrl of this checkout."""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test

import auditrl
from auditrl.fleet import FleetParallelEnv

ROOT = Path(__file__).resolve().parents[3]
BIN = os.environ.get("AUDITRL_BIN", str(ROOT / "target" / "debug" / "auditrl"))
MASKED = {"mask_actions": True, "summary_regions": 2}


def cli(*args):
    return subprocess.run([BIN, *args], capture_output=True, text=True, env={**os.environ, "AUDITRL_LOG": "warn"})


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(map="paper-1"),
        dict(map="gen:12x12:clusters:rooms:dirt=0.15:seed=4", action_set="compass", observation="egocentric:7", config=MASKED),
    ],
)
def test_gymnasium_check_env_passes(kwargs):
    check_env(auditrl.AuditEnv(**kwargs), skip_render_check=True)


@pytest.mark.parametrize(
    "map,flags",
    [
        ("paper-2", []),
        ("gen:10x10:floor:corridors:seed=5", ["--action-set", "compass", "--observation", "egocentric:5"]),
    ],
)
def test_a_seed_gives_the_trajectory_auditrl_env_step_prints(map, flags):
    rng = np.random.default_rng(7)
    kwargs = {}
    if flags:
        kwargs = dict(action_set=flags[1], observation=flags[3])
    env = auditrl.AuditEnv(map, **kwargs)
    actions = rng.integers(0, env.action_space.n, size=120).tolist()
    run = cli("env", "step", map, "--actions", ",".join(map_str(actions)), "--seed", "11", "--obs", *flags)
    assert run.returncode == 0, run.stderr
    lines = [json.loads(l) for l in run.stdout.splitlines()]
    assert len(lines) == len(actions)
    env.reset(seed=11)
    for a, line in zip(actions, lines):
        obs, reward, terminated, truncated, info = env.step(a)
        assert info == line["info"]
        assert reward == pytest.approx(line["reward"], abs=0)
        assert (terminated, truncated) == (line["terminated"], line["truncated"])
        assert np.array_equal(obs, np.array(line["obs"], dtype=np.float32))
        if terminated or truncated:
            env.reset()


def map_str(xs):
    return [str(x) for x in xs]


def test_errors_are_value_errors_with_the_cli_message():
    run = cli("env", "step", "gen:banana", "--actions", "1")
    with pytest.raises(ValueError) as e:
        auditrl.AuditEnv("gen:banana")
    assert str(e.value) in run.stderr
    with pytest.raises(ValueError, match="unknown field `rewrd`"):
        auditrl.AuditEnv("paper-1", config={"rewrd": {"dirt": 1}})
    env = auditrl.AuditEnv("paper-1")
    env.reset(seed=0)
    run = cli("env", "step", "paper-1", "--actions", "8")
    with pytest.raises(ValueError) as e:
        env.step(8)
    assert str(e.value) in run.stderr
    for bad in [-1, 2.5, np.array([1, 2]), "3", True]:
        with pytest.raises(ValueError):
            env.step(bad)
    vec = auditrl.AuditVectorEnv(num_envs=4)
    vec.reset(seed=0)
    for bad in [np.zeros(3, dtype=np.int64), np.zeros(4, dtype=np.float32), np.array([0, 1, 2, 99])]:
        with pytest.raises(ValueError):
            vec.step(bad)
    fleet = FleetParallelEnv("paper-1", 2)
    fleet.reset(seed=0)
    with pytest.raises(ValueError, match="unknown"):
        fleet.step({"robot_0": 1, "robot_1": 1, "robot_9": 1})


def test_the_vector_env_resets_in_the_same_step_and_keeps_the_final_step():
    vec = auditrl.AuditVectorEnv("paper-1,paper-3", num_envs=8)
    obs, _ = vec.reset(seed=3)
    assert obs.shape == (8, vec.single_observation_space.shape[0])
    rng = np.random.default_rng(0)
    returns = np.zeros(8, dtype=np.float64)
    seen_end = False
    for _ in range(400):
        a = rng.integers(0, vec.single_action_space.n, size=8)
        obs, rewards, terms, truncs, infos = vec.step(a)
        returns += rewards
        if infos:
            ended = infos["_final_obs"]
            assert np.array_equal(ended, terms | truncs)
            fi = infos["final_info"]
            for i in np.flatnonzero(ended):
                seen_end = True
                assert fi["episode_reward"][i] == pytest.approx(returns[i], abs=1e-3)
                assert fi["terminated"][i] == terms[i] and fi["truncated"][i] == truncs[i]
                # The returned row is the new episode's first observation.
                assert not np.array_equal(obs[i], infos["final_obs"][i])
                returns[i] = 0.0
        else:
            assert not (terms | truncs).any()
    assert seen_end
    # Views by default; copies on request.
    copied = auditrl.AuditVectorEnv(num_envs=2, copy=True)
    o1, _ = copied.reset(seed=0)
    o2, *_ = copied.step(np.array([1, 1]))
    assert not np.shares_memory(o1, o2)


def test_vector_env_masks_forbid_what_the_env_masks():
    vec = auditrl.AuditVectorEnv("gen:8x8:floor:seed=2", num_envs=3, action_set="compass", config=MASKED)
    vec.reset(seed=1)
    m = vec.action_masks()
    assert m.shape == (3, vec.single_action_space.n) and m.dtype == np.bool_
    assert m.any(axis=1).all() and not m.all()


def test_pettingzoo_parallel_api_and_seed_tests_pass():
    fleet = "gen:10x10:floor:rooms:seed=3"
    parallel_api_test(FleetParallelEnv(fleet, 3, action_set="compass"), num_cycles=300)
    parallel_seed_test(
        lambda: FleetParallelEnv(fleet, 3, action_set="compass", config={"robots_channel": True})
    )


def test_fleet_robots_share_their_samples():
    # paper-1 is 7 x 7; the global layout is obstacles (49), sampled (49),
    # position (2).
    env = FleetParallelEnv("paper-1", 2, action_set="compass")
    _, infos = env.reset(seed=0)
    row, col = infos["robot_0"]["position"]
    stay_and_sample = 1  # 2 * movement 0 (stay) + 1
    obs, rewards, _, _, infos = env.step({"robot_0": stay_and_sample, "robot_1": 0})
    assert infos["robot_0"]["action"] == {"movement": 0, "sample": True}
    assert infos["robot_0"]["unique"]
    sampled = 49 + row * 7 + col
    # Robot 1 did not sample, yet sees robot 0's cell as sampled.
    assert obs["robot_1"][sampled] >= 0.5
    assert obs["robot_0"][sampled] == obs["robot_1"][sampled]
