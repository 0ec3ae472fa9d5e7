"""Env steps/s from Python: auditrl's native vector env against
Gymnasium's own SyncVectorEnv over the same MDP (random actions, drawn in
advance so that only stepping is timed).

    python env/python/examples/bench_vector.py [--envs 64] [--steps 20000]
"""

import argparse
import time

import gymnasium as gym
import numpy as np

import auditrl


def rate(env, actions):
    env.reset(seed=0)
    env.step(actions[0])
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    return actions.size / (time.perf_counter() - t0)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--maps", default="paper-1,paper-2,paper-3,paper-4")
    a = p.parse_args()
    native = auditrl.AuditVectorEnv(a.maps, a.envs)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, native.single_action_space.n, size=(a.steps, a.envs))
    maps = a.maps.split(",")
    sync = gym.vector.SyncVectorEnv(
        [lambda m=maps[i % len(maps)]: auditrl.AuditEnv(m) for i in range(a.envs)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    n = rate(native, actions)
    s = rate(sync, actions[: max(1, a.steps // 50)])
    print(f"| vector env, {a.envs} envs, random actions | env steps/s |")
    print("|---|---|")
    print(f"| auditrl.AuditVectorEnv (one native call per step) | {n:,.0f} |")
    print(f"| gymnasium.vector.SyncVectorEnv over auditrl.AuditEnv | {s:,.0f} |")
    print(f"| ratio | {n / s:.0f}x |")


if __name__ == "__main__":
    main()
