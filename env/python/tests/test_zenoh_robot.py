"""`auditrl deploy` drives a robot written in Python on the official Zenoh
Python API (env/python/examples/zenoh_robot.py) through a whole trial, and
writes the same report files as with `auditrl sim-robot`."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
BIN = os.environ.get("AUDITRL_BIN", str(ROOT / "target" / "debug" / "auditrl"))
ROBOT = ROOT / "env" / "python" / "examples" / "zenoh_robot.py"
ENV = {**os.environ, "AUDITRL_LOG": "warn"}


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(cmd):
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=ENV)
    line = proc.stdout.readline()
    assert "ready" in line, f"robot said {line!r}"
    return proc


def deploy(run, robot, port, out):
    return subprocess.run(
        [BIN, "deploy", "--checkpoint", str(run), "--map", "paper-1", "--robot", robot,
         "--connect", f"tcp/127.0.0.1:{port}", "--out", str(out)],
        capture_output=True, text=True, env=ENV, timeout=300,
    )


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    run = tmp_path_factory.mktemp("deploy") / "run"
    r = subprocess.run(
        [BIN, "train", "--maps", "paper-1", "--steps", "2048", "--seed", "1",
         "--set", 'env.action_set="compass"', "--out", str(run), "--quiet"],
        capture_output=True, text=True, env=ENV,
    )
    assert r.returncode == 0, r.stderr
    return run


def test_deploy_drives_the_python_robot_as_it_drives_sim_robot(policy, tmp_path):
    reports = {}
    for kind in ["python", "sim-robot"]:
        port, name = free_port(), f"r-{kind}"
        if kind == "python":
            cmd = [sys.executable, str(ROBOT), "--map", "paper-1", "--robot", name,
                   "--listen", f"tcp/127.0.0.1:{port}", "--speedup", "100", "--idle-exit", "20"]
        else:
            cmd = [BIN, "sim-robot", "--map", "paper-1", "--robot", name,
                   "--listen", f"tcp/127.0.0.1:{port}", "--speedup", "100", "--idle-exit", "20"]
        robot = start(cmd)
        try:
            out = tmp_path / kind
            run = deploy(policy, name, port, out)
            assert run.returncode == 0, run.stderr
        finally:
            robot.kill()
            robot.wait()
        files = sorted(p.name for p in out.iterdir())
        report = json.loads((out / "deploy.json").read_text())
        reports[kind] = (files, report)
    (py_files, py), (sim_files, sim) = reports["python"], reports["sim-robot"]
    assert py_files == sim_files
    assert {"deploy.md", "trial.csv", "deploy.json", "config.json", "trial.png", "hotspots.png"} <= set(py_files)
    assert py["complete"] and py["failed_goals"] == 0 and not py["refused"]
    assert sorted(py.keys()) == sorted(sim.keys())
    # The same greedy policy on the same map: the same waypoints, decisions
    # and scores (the robots' clocks differ).
    steps = lambda r: [(w["cell"], w["action"], w["decision"], w["score"]) for w in r["waypoints"]]
    assert steps(py) == steps(sim)
