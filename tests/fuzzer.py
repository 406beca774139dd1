"""A hostile publisher for fault tests: bad samples on every key the stack subscribes to.

    python -m tests.fuzzer --connect tcp/127.0.0.1:7447 --rate 200 --duration 30

Each round sends, on every subscribed key, one sample of each kind: garbage bytes, a truncated
message, an oversized blob, wrong field types, NaN and inf values, a grid whose bytes do not
match its shape, a zero-sized grid, and goals inside an obstacle and off the map. None of them
is a plausible message (a valid pose or command would steer the robot), so every service must
refuse them all, count them, and carry on. At the end it prints one JSON line with how many
samples of each kind it sent.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence

import msgspec
import numpy as np
import zenoh

from proto import codec, keys
from proto.arrays import Array
from proto.messages import CircleSet, CostGrid, OccupancyGrid, PositionGoal
from services.runtime.config import RuntimeConfig
from services.runtime.node import open_session

# Keys some service subscribes to (the simulator, mapper, planner and controller inputs).
TARGETS = (
    keys.CMD_VEL,
    keys.GOTO,
    keys.SCAN,
    keys.CLOUD,
    keys.POSE,
    keys.CLOCK,
    keys.GRID,
    keys.COSTMAP,
    keys.CIRCLES,
    keys.PATH,
    keys.GOAL,
    keys.CONTROLLER_STATUS,
)

BadSample = Callable[[keys.Topic, int], bytes]


def garbage(topic: keys.Topic, i: int) -> bytes:
    return bytes((i * 7 + k * 13) % 256 for k in range(1 + i % 64))


def truncated(topic: keys.Topic, i: int) -> bytes:
    return codec.encode(PositionGoal(goal_id=f"fuzz{i}", x=1.0, y=1.0))[: 5 + i % 10]


def oversized(topic: keys.Topic, i: int) -> bytes:
    return (
        b"\xc6" + (4 * 1024 * 1024).to_bytes(4, "big") + b"\x00" * 1024
    )  # claims 4 MiB, holds 1 KiB


def wrong_types(topic: keys.Topic, i: int) -> bytes:
    return msgspec.msgpack.encode({"header": "now", "x": "east", "data": [1, 2, 3], "ranges": 7})


# Per topic, an otherwise well-formed sample with one float that is not finite ("?").
NON_FINITE: dict[str, dict[str, object]] = {
    "cmd_vel": {"vx": 0.0, "wz": "?"},
    "goto": {"x": "?", "y": 1.0},
    "goal": {"x": 1.0, "y": "?"},
    "pose": {"x": "?", "y": 0.0, "yaw": 0.0},
    "clock": {"speed_factor": "?"},
    "status": {"cross_track_m": "?"},
}


def non_finite(topic: keys.Topic, i: int) -> bytes:
    value = math.nan if i % 2 else math.inf
    fields = NON_FINITE.get(topic.name, {"resolution_m": "?"})
    return msgspec.msgpack.encode({k: value if v == "?" else v for k, v in fields.items()})


def mismatched_grid(topic: keys.Topic, i: int) -> bytes:
    bad = {"dtype": "<u1", "shape": [100_000, 100_000], "data": b"\x00" * 64}
    return msgspec.msgpack.encode({"resolution_m": 0.05, "data": bad, "centers": bad, "radii": bad})


def zero_grid(topic: keys.Topic, i: int) -> bytes:
    empty = Array.from_numpy(np.zeros((0, 0), np.uint8))
    if topic is keys.COSTMAP:
        return codec.encode(CostGrid(data=empty))
    if topic is keys.GRID:
        return codec.encode(OccupancyGrid(data=Array.from_numpy(np.zeros((0, 0), np.int8))))
    if topic is keys.CIRCLES:
        return codec.encode(
            CircleSet(
                centers=Array.from_numpy(np.zeros((0, 3))),
                radii=Array.from_numpy(np.zeros(2)),
                margin_m=0.35,
            )
        )
    # elsewhere: fields that break their constraints (a tolerance of 0, a negative range)
    return msgspec.msgpack.encode(
        {"position_tolerance_m": 0.0, "range_max_m": -1.0, "header": {"seq": -5}}
    )


KINDS: dict[str, BadSample] = {
    "garbage": garbage,
    "truncated": truncated,
    "oversized": oversized,
    "wrong_types": wrong_types,
    "non_finite": non_finite,
    "mismatched_grid": mismatched_grid,
    "zero_grid": zero_grid,
}


def impossible_goals(
    i: int, inside: tuple[float, float], off_map: tuple[float, float]
) -> list[PositionGoal]:
    return [
        PositionGoal(goal_id=f"fuzz-inside-{i}", x=inside[0], y=inside[1]),
        PositionGoal(goal_id=f"fuzz-offmap-{i}", x=off_map[0], y=off_map[1]),
    ]


def run(
    rt: RuntimeConfig,
    rate_hz: float,
    duration_s: float,
    inside: tuple[float, float],
    off_map: tuple[float, float],
    goal_period_s: float = 2.0,
) -> Counter[str]:
    """Send bad samples for `duration_s`; returns counts per kind."""
    sent: Counter[str] = Counter()
    with open_session(rt) as session:
        pubs = {
            t.key(rt.robot): session.declare_publisher(
                t.key(rt.robot), congestion_control=zenoh.CongestionControl.BLOCK
            )
            for t in TARGETS
        }
        goal_pub = pubs[keys.GOAL.key(rt.robot)]
        t_end = time.monotonic() + duration_s
        next_goal = time.monotonic()
        i = 0
        while time.monotonic() < t_end:
            t_round = time.monotonic()
            for topic in TARGETS:
                pub = pubs[topic.key(rt.robot)]
                for kind, make in KINDS.items():
                    pub.put(make(topic, i))
                    sent[kind] += 1
            for query in (b"", b"\x01\x02", msgspec.msgpack.encode({"start": "here"})):
                for _ in session.get(keys.PLAN.key(rt.robot), payload=query, timeout=0.2):
                    pass
                sent["bad_plan_request"] += 1
            if time.monotonic() >= next_goal:
                for goal in impossible_goals(i, inside, off_map):
                    goal_pub.put(codec.encode(goal))
                    sent["impossible_goal"] += 1
                next_goal += goal_period_s
            i += 1
            time.sleep(max(0.0, 1.0 / rate_hz - (time.monotonic() - t_round)))
        for pub in pubs.values():
            pub.undeclare()
    return sent


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.fuzzer", description=__doc__)
    p.add_argument("--connect", required=True)
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    p.add_argument("--rate", type=float, default=100.0, help="rounds per second")
    p.add_argument("--duration", type=float, default=20.0, help="seconds")
    p.add_argument("--inside", default="0,0", help="X,Y of a point inside an obstacle")
    p.add_argument("--off-map", default="-1000,-1000", help="X,Y far off the map")
    a = p.parse_args(argv)
    inside = tuple(float(v) for v in a.inside.split(","))
    off_map = tuple(float(v) for v in a.off_map.split(","))
    rt = RuntimeConfig(robot=a.robot, connect=(a.connect,))
    sent = run(rt, a.rate, a.duration, inside, off_map)  # type: ignore[arg-type]
    print(json.dumps(dict(sent)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
