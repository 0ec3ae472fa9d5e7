"""An emulated audit robot in Python, on the official Zenoh Python API
(eclipse-zenoh), speaking auditrl's JSON robot protocol: what a bridge to
your own robot stack looks like.

    python env/python/examples/zenoh_robot.py --map MAP --robot NAME \\
        --listen tcp/127.0.0.1:7447 [--speedup 50]
    auditrl deploy --checkpoint RUN --map MAP --robot NAME --connect tcp/127.0.0.1:7447

The protocol (all keys under ``auditrl/robot/<name>/``, JSON payloads):

| key           | from   | payload                                              |
|---------------|--------|------------------------------------------------------|
| ``pose``        | robot  | ``{"x": 1.5, "y": 0.5, "yaw": 0.0, "time": 12.3}``     |
| ``goal``        | deploy | ``{"id": 4, "x": 2.0, "y": 0.5, "yaw": 0.0}``          |
| ``goal_status`` | robot  | ``{"id": 4, "status": "active" / "succeeded" / "failed", "reason": ...}`` |
| ``sample``      | deploy | ``{"id": 4}``: sample where you stand                  |
| ``score``       | robot  | ``{"id": 4, "score": 0.42, "time": 20.1}``             |

Poses are in the map frame (metres, radians), ``time`` the robot's clock
(seconds). A robot publishes its pose while it drives and at least once a
second (robot time) while it stands. This one plans with A* on the map's
grid (``auditrl.Map.path``), drives the cell centres at 0.25 m/s, takes 5 s
per sample and scores its cell's dirt level; its clock runs ``--speedup``
times the wall clock. It prints ``ready`` once it listens, and exits after
``--idle-exit`` wall seconds without a command.
"""

import argparse
import json
import math
import queue
import sys
import time

import zenoh

import auditrl


class Robot:
    def __init__(self, a):
        self.map = auditrl.Map(a.map)
        self.speed, self.per_sample, self.speedup = a.max_speed, a.seconds_per_sample, a.speedup
        row, col = self.map.start()
        self.x, self.y = self.map.centre(row, col)
        self.yaw = 0.0
        self.t0 = time.monotonic()
        self.path = []  # cell centres still to drive
        self.goal = None  # (id, x, y, yaw)
        self.busy_until = None  # robot time a sample ends
        self.sample_id = None
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", json.dumps([a.listen]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        prefix = f"auditrl/robot/{a.robot}"
        self.pub = {k: self.session.declare_publisher(f"{prefix}/{k}") for k in ("pose", "goal_status", "score")}
        self.inbox = queue.Queue()
        self.subs = [
            self.session.declare_subscriber(f"{prefix}/{k}", lambda s, k=k: self.inbox.put((k, s.payload.to_bytes())))
            for k in ("goal", "sample")
        ]

    def now(self):
        return (time.monotonic() - self.t0) * self.speedup

    def send(self, key, msg):
        self.pub[key].put(json.dumps(msg))

    def send_pose(self):
        self.send("pose", {"x": self.x, "y": self.y, "yaw": self.yaw, "time": self.now()})

    def on_goal(self, g):
        gid = int(g["id"])
        here = self.map.cell_of(self.x, self.y)
        there = self.map.cell_of(float(g["x"]), float(g["y"]))
        path = None if there is None or here is None else self.map.path(here, there)
        if path is None:
            reason = "off the map" if there is None else "not reachable"
            self.send("goal_status", {"id": gid, "status": "failed", "reason": reason})
            return
        self.goal = (gid, float(g["x"]), float(g["y"]), float(g.get("yaw", 0.0)))
        self.path = [self.map.centre(r, c) for r, c in path[1:]] + [(self.goal[1], self.goal[2])]
        self.send("goal_status", {"id": gid, "status": "active"})

    def on_sample(self, s):
        self.sample_id = int(s["id"])
        if not self.path:
            self.busy_until = self.now() + self.per_sample

    def advance(self, dt):
        """Drives for `dt` robot seconds along the path; then samples."""
        while dt > 0 and self.path:
            tx, ty = self.path[0]
            d = math.hypot(tx - self.x, ty - self.y)
            if d > 1e-9:
                self.yaw = math.atan2(ty - self.y, tx - self.x)
            step = self.speed * dt
            if step >= d:
                self.x, self.y = tx, ty
                self.path.pop(0)
                dt -= d / self.speed
            else:
                self.x += (tx - self.x) * step / d
                self.y += (ty - self.y) * step / d
                dt = 0
        if not self.path and self.goal is not None:
            self.yaw = self.goal[3]
            self.send("goal_status", {"id": self.goal[0], "status": "succeeded"})
            self.goal = None
            if self.sample_id is not None:
                self.busy_until = self.now() + self.per_sample
        if self.busy_until is not None and self.now() >= self.busy_until:
            row, col = self.map.cell_of(self.x, self.y)
            self.send("score", {"id": self.sample_id, "score": self.map.dirt(row, col), "time": self.now()})
            self.busy_until, self.sample_id = None, None

    def run(self, idle_exit):
        last, last_pose, last_command = self.now(), -math.inf, time.monotonic()
        print("ready", flush=True)
        while time.monotonic() - last_command < idle_exit:
            busy = bool(self.path) or self.busy_until is not None
            period = 0.1 if busy else 1.0
            if self.now() - last_pose >= period:
                self.send_pose()
                last_pose = self.now()
            try:
                key, payload = self.inbox.get(timeout=max(0.0005, min(0.05, period / self.speedup)))
                last_command = time.monotonic()
                try:
                    msg = json.loads(payload)
                    (self.on_goal if key == "goal" else self.on_sample)(msg)
                except (ValueError, KeyError, TypeError) as e:
                    print(f"refused {key}: {e}", file=sys.stderr)
            except queue.Empty:
                pass
            now = self.now()
            self.advance(now - last)
            last = now
        self.session.close()


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--map", required=True)
    p.add_argument("--robot", required=True)
    p.add_argument("--listen", default="tcp/127.0.0.1:7447")
    p.add_argument("--speedup", type=float, default=1.0)
    p.add_argument("--max-speed", type=float, default=0.25)
    p.add_argument("--seconds-per-sample", type=float, default=5.0)
    p.add_argument("--idle-exit", type=float, default=30.0)
    a = p.parse_args()
    Robot(a).run(a.idle_exit)


if __name__ == "__main__":
    main()
