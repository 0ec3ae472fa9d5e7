"""`auditrl train` and `auditrl sweep` write TensorBoard event files that
TensorBoard's own reader loads: every metrics.csv column as a scalar at
every update, and the run's hyperparameters."""

import csv
import math
import os
import subprocess
from pathlib import Path

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.plugins.hparams import plugin_data_pb2

ROOT = Path(__file__).resolve().parents[3]
BIN = os.environ.get("AUDITRL_BIN", str(ROOT / "target" / "debug" / "auditrl"))
SMALL = ["--set", "network.hidden=[32, 32]", "--set", "num_envs=4", "--set", "num_steps=32"]


def cli(*args):
    run = subprocess.run(
        [BIN, *args], capture_output=True, text=True, env={**os.environ, "AUDITRL_LOG": "warn"}
    )
    assert run.returncode == 0, run.stderr
    return run


def load(run_dir):
    ea = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    ea.Reload()
    return ea


def hparams(ea):
    content = ea.PluginTagToContent("hparams")["_hparams_/session_start_info"]
    return plugin_data_pb2.HParamsPluginData.FromString(content).session_start_info.hparams


def test_train_logs_every_metrics_column_at_every_update(tmp_path):
    run_dir = tmp_path / "run"
    cli("train", "--maps", "paper-1,paper-2", "--steps", "1024", "--seed", "4", "--out", str(run_dir), "--quiet", *SMALL)
    assert list(run_dir.glob("events.out.tfevents.*"))
    with open(run_dir / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8
    ea = load(run_dir)
    tags = set(ea.Tags()["scalars"])
    assert set(rows[0].keys()) <= tags, set(rows[0].keys()) - tags
    for column in rows[0]:
        events = ea.Scalars(column)
        assert [e.step for e in events] == [int(r["env_steps"]) for r in rows], column
        for e, r in zip(events, rows):
            want = float(r[column])
            if math.isnan(want):
                assert math.isnan(e.value), column
            else:
                assert math.isclose(e.value, want, rel_tol=1e-3, abs_tol=1e-3), (column, e.value, want)
    hp = hparams(ea)
    assert hp["seed"].number_value == 4
    assert hp["algorithm.name"].string_value == "ppo"
    assert hp["network.hidden"].string_value == "[32,32]"


def test_sweep_logs_one_run_directory_per_seed(tmp_path):
    out = tmp_path / "sweep"
    cli("sweep", "--algos", "ppo", "--seeds", "2", "--steps", "256", "--maps", "paper-1", "--episodes", "1", "--out", str(out), *SMALL)
    event_dirs = sorted({p.parent for p in out.rglob("events.out.tfevents.*")})
    assert len(event_dirs) == 2, event_dirs
    seeds = set()
    for d in event_dirs:
        ea = load(d)
        assert ea.Scalars("reward_mean"), d
        seeds.add(hparams(ea)["seed"].number_value)
    assert seeds == {0, 1}
