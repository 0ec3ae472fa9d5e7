"""Stable-Baselines3 PPO on auditrl's environment, through Gymnasium: the
paper's setting (the four paper maps, Table 2's PPO settings where SB3 has
them), trained from Python. Not run by CI (SB3 brings PyTorch).

    pip install ./env/python stable-baselines3
    python env/python/examples/sb3_ppo.py [--steps 300000] [--out runs/sb3]

Writes OUT/curve.csv (env steps, mean episode reward of the last 100
episodes) and OUT/curve.png, and prints the wall time.
"""

import argparse
import csv
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

import auditrl

MAPS = ["paper-1", "paper-2", "paper-3", "paper-4"]


class Curve(BaseCallback):
    """The mean reward of the last 100 episodes at each rollout's end."""

    def __init__(self):
        super().__init__()
        self.rows = []

    def _on_step(self):
        return True

    def _on_rollout_end(self):
        buf = self.model.ep_info_buffer
        if buf:
            self.rows.append((self.num_timesteps, float(np.mean([e["r"] for e in buf]))))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=300_000)
    p.add_argument("--envs", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/sb3")
    a = p.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    env = VecMonitor(DummyVecEnv([lambda m=MAPS[i % 4]: auditrl.AuditEnv(m) for i in range(a.envs)]))
    # Table 2: lr 5e-4, gamma 0.99, 64-step rollouts, minibatch 128, 16
    # epochs; Fig. 3's 512-512-512 tanh layers (SB3 gives the policy and
    # the value their own copy; auditrl's network shares them).
    model = PPO(
        "MlpPolicy", env, learning_rate=5e-4, n_steps=64, batch_size=128, n_epochs=16,
        gamma=0.99, gae_lambda=0.95, clip_range=0.2, ent_coef=0.01, vf_coef=0.5,
        max_grad_norm=0.5, seed=a.seed, device="cpu",
        policy_kwargs=dict(net_arch=[512, 512, 512], activation_fn=torch.nn.Tanh),
    )
    curve = Curve()
    t0 = time.perf_counter()
    model.learn(total_timesteps=a.steps, callback=curve)
    took = time.perf_counter() - t0
    with open(out / "curve.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_steps", "reward_mean"])
        w.writerows(curve.rows)
    try:
        import matplotlib.pyplot as plt

        xs, ys = zip(*curve.rows)
        plt.plot(xs, ys)
        plt.xlabel("env steps")
        plt.ylabel("mean episode reward (last 100)")
        plt.title("SB3 PPO on auditrl, paper maps")
        plt.savefig(out / "curve.png", dpi=100)
    except ImportError:
        pass
    last = curve.rows[-1][1] if curve.rows else float("nan")
    print(f"trained {a.steps} env steps in {took:.0f} s ({a.steps / took:.0f} steps/s); final mean reward {last:.2f}")


if __name__ == "__main__":
    main()
