"""`auditrl export --onnx` checked by ONNX Runtime: a policy trained by the
binary, exported with 1,000 reference observations from real episodes;
ONNX Runtime's logits within 1e-5 of candle's and the same greedy action
on every one."""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

ROOT = Path(__file__).resolve().parents[3]
BIN = os.environ.get("AUDITRL_BIN", str(ROOT / "target" / "debug" / "auditrl"))


def cli(*args):
    run = subprocess.run(
        [BIN, *args], capture_output=True, text=True, env={**os.environ, "AUDITRL_LOG": "warn"}
    )
    return run


@pytest.fixture(scope="module", params=[False, True], ids=["one-trunk", "separate-critic"])
def run_dir(request, tmp_path_factory):
    """A trained run, the value a row of the policy's head or a network of its own."""
    d = tmp_path_factory.mktemp("onnx")
    run = cli(
        "train", "--maps", "gen:9x9:floor:rooms:dirt=0.2:seed=1,gen:11x11:clusters:seed=2",
        "--steps", "2048", "--out", str(d / "run"), "--quiet",
        "--set", "network.hidden=[64, 48]", "--set", "num_envs=4", "--set", "num_steps=64",
        "--set", f"network.separate_critic={str(request.param).lower()}",
        "--set", 'env.action_set="compass"', "--set", 'env.observation="egocentric:7"',
        "--set", "env.mask_actions=true", "--set", "env.summary_regions=2",
    )
    assert run.returncode == 0, run.stderr
    return d


def test_onnx_runtime_matches_candle_on_1000_observations(run_dir):
    model, ref = run_dir / "policy.onnx", run_dir / "ref.json"
    run = cli("export", "--checkpoint", str(run_dir / "run"), "--onnx", str(model), "--reference", str(ref))
    assert run.returncode == 0, run.stderr
    r = json.loads(ref.read_text())
    obs = np.array(r["obs"], dtype=np.float32)
    assert obs.shape[0] >= 1000
    session = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
    meta = session.get_modelmeta().custom_metadata_map
    assert meta["observation"] == "egocentric:7" and meta["action_set"] == "compass"
    assert int(meta["obs_dim"]) == obs.shape[1] and meta["mask_actions"] == "true"
    logits, value = session.run(["logits", "value"], {"obs": obs})
    assert np.abs(logits - np.array(r["logits"], dtype=np.float32)).max() <= 1e-5
    assert np.abs(value[:, 0] - np.array(r["value"], dtype=np.float32)).max() <= 1e-5
    greedy = np.where(np.array(r["mask"]), logits, -np.inf).argmax(axis=1)
    assert (greedy == np.array(r["greedy"])).all()
    # One observation at a time, as a robot's node runs it.
    one, _ = session.run(None, {"obs": obs[:1]})
    assert one.shape == (1, logits.shape[1])


def test_a_corrupt_checkpoint_is_refused_by_name(run_dir, tmp_path):
    ckpt = run_dir / "run" / "checkpoints"
    latest = (ckpt / "latest").read_text().strip()
    bad = tmp_path / "bad"
    subprocess.run(["cp", "-r", str(ckpt / latest), str(bad)], check=True)
    (bad / "model.safetensors").write_bytes(b"not a safetensors file")
    run = cli("export", "--checkpoint", str(bad), "--onnx", str(tmp_path / "p.onnx"))
    assert run.returncode != 0
    assert "model.safetensors" in run.stderr, run.stderr
    assert not (tmp_path / "p.onnx").exists()
