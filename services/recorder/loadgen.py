"""Load generator for the recorder: deterministic footpath traffic at a set rate.

    python -m services.recorder.loadgen --connect EP --profile mixed --seconds 5
    python -m services.recorder.loadgen --connect EP --profile scan --rate-hz 50000 --count 250000

Profiles:
- `mixed`: five topics (pose, cmd_vel, scan, controller status, path) at `--rate-hz` each plus a
  1 MB occupancy grid at `--grid-hz`, published through real `Node` publishers. Message i of
  each topic is `expected(topic, i)`, so a test can regenerate exactly what was sent.
- `scan`: 1 KB laser scans on one key (a cycle of 1000 distinct pre-encoded payloads) from a
  plain Zenoh publisher, for throughput runs where the generator must cost little CPU.
- `grid`: 1 MB occupancy grids on one key, pre-encoded, at `--rate-hz`.

Publishers use congestion control BLOCK (nothing is dropped on the way), wait until the
recorder's subscription is matched, pace sends on an absolute schedule, and print one JSON line
`{"sent": {key: count}, "seconds": ...}` at the end.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, Final

import numpy as np
import zenoh

from proto import codec, keys
from proto.arrays import Array
from proto.keys import Topic
from proto.messages import (
    ControllerStatus,
    Header,
    LaserScan,
    Message,
    OccupancyGrid,
    Odometry,
    Path,
    Pose2D,
    VelocityCommand,
)
from services.runtime.config import RuntimeConfig
from services.runtime.node import Node, open_session

MIXED_TOPICS: Final[tuple[Topic, ...]] = (
    keys.POSE,
    keys.CMD_VEL,
    keys.SCAN,
    keys.CONTROLLER_STATUS,
    keys.PATH,
)
SCAN_BEAMS: Final = 220  # float32 ranges: a ~1.1 KB msgpack scan
GRID_SIDE: Final = 1000  # int8 cells: a 1 MB grid
STAMP0_NS: Final = 1_000_000_000_000  # deterministic header stamps start here


def _stamp(i: int, rate_hz: float) -> int:
    return STAMP0_NS + int(i * 1e9 / rate_hz)


def scan_message(i: int, stamp_ns: int) -> LaserScan:
    ranges = np.random.default_rng(i).random(SCAN_BEAMS, dtype=np.float32) * 20.0
    return LaserScan(
        header=Header(stamp_ns=stamp_ns, seq=i, frame_id="lidar"),
        angle_min_rad=-math.pi,
        angle_increment_rad=2 * math.pi / SCAN_BEAMS,
        ranges=Array.from_numpy(ranges, dtype="<f4"),
    )


def grid_message(i: int, stamp_ns: int, side: int = GRID_SIDE) -> OccupancyGrid:
    cells = np.random.default_rng(10_000 + i).integers(-1, 101, size=(side, side), dtype=np.int8)
    return OccupancyGrid(
        header=Header(stamp_ns=stamp_ns, seq=i),
        resolution_m=0.05,
        origin=Pose2D(x=-25.0, y=-25.0),
        data=Array.from_numpy(cells, dtype="|i1"),
    )


def expected(topic: Topic, i: int, rate_hz: float) -> Message:
    """Message `i` of `topic` in the mixed profile (header.seq = i, as the publisher stamps)."""
    stamp = _stamp(i, rate_hz)
    h = Header(stamp_ns=stamp, seq=i)
    t = i / rate_hz
    if topic == keys.POSE:
        return Odometry(header=h, x=math.cos(t), y=math.sin(t), yaw=t % 3.0, vx=0.5, wz=0.1 * i % 7)
    if topic == keys.CMD_VEL:
        return VelocityCommand(
            header=Header(stamp_ns=stamp, seq=i, frame_id="base"), vx=0.3 + i % 5
        )
    if topic == keys.SCAN:
        return scan_message(i, stamp)
    if topic == keys.CONTROLLER_STATUS:
        return ControllerStatus(
            header=h, state="following", goal_id=f"g{i // 100}", waypoint_index=i % 40,
            cross_track_m=0.001 * (i % 50), distance_to_goal_m=float(i % 1000),
        )  # fmt: skip
    if topic == keys.PATH:
        pts = np.column_stack([np.linspace(0, 10, 20), np.full(20, 0.01 * i)])
        return Path(header=h, goal_id=f"g{i}", planner="astar", waypoints=Array.from_numpy(pts))
    raise ValueError(f"topic {topic.key()} is not part of the mixed profile")


def expected_grid(i: int, grid_hz: float) -> OccupancyGrid:
    return grid_message(i, _stamp(i, grid_hz))


def _pace(t0: float, due_s: float) -> None:
    delay = t0 + due_s - time.perf_counter()
    if delay > 0:
        time.sleep(delay)


def _wait_matched(matched: Callable[[], bool], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not matched():
        if time.monotonic() > deadline:
            raise TimeoutError(f"no subscriber matched within {timeout_s} s")
        time.sleep(0.01)


def run_mixed(rt: RuntimeConfig, seconds: float, rate_hz: float, grid_hz: float) -> dict[str, int]:
    sent: dict[str, int] = {}
    with Node("loadgen", rt) as node:
        pubs = [node.publisher(t) for t in MIXED_TOPICS]
        grid_pub = node.publisher(keys.GRID) if grid_hz > 0 else None
        every = [*pubs, *([grid_pub] if grid_pub else [])]
        _wait_matched(lambda: all(p.has_subscribers for p in every), 10.0)
        n = int(seconds * rate_hz)
        n_grid = int(seconds * grid_hz)
        t0 = time.perf_counter()
        g = 0
        for i in range(n):
            if node.stopping:  # SIGINT/SIGTERM
                n = i
                break
            _pace(t0, i / rate_hz)
            for topic, pub in zip(MIXED_TOPICS, pubs, strict=True):
                pub.put(expected(topic, i, rate_hz))
            if grid_pub is not None and g < n_grid and i / rate_hz >= g / grid_hz:
                grid_pub.put(expected_grid(g, grid_hz))
                g += 1
        time.sleep(0.5)  # let the transmit queue drain before the session closes
        for pub in pubs:
            sent[pub.key] = n
        if grid_pub is not None:
            sent[grid_pub.key] = g
    return sent


def run_raw(
    rt: RuntimeConfig, topic: Topic, payloads: Sequence[bytes], count: int, rate_hz: float
) -> dict[str, int]:
    """Publish `count` payloads (cycled) as fast as possible (`rate_hz` 0) or paced."""
    batch = max(1, int(rate_hz / 1000)) if rate_hz > 0 else 1
    with open_session(rt) as session:
        pub: Any = session.declare_publisher(
            topic.key(rt.robot),
            encoding=zenoh.Encoding(codec.encoding_for(topic.type)),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        _wait_matched(lambda: bool(pub.matching_status.matching), 10.0)
        m = len(payloads)
        t0 = time.perf_counter()
        for i in range(count):
            if rate_hz > 0 and i % batch == 0:
                _pace(t0, i / rate_hz)
            pub.put(payloads[i % m])
        # A put returns once the sample is queued; closing the session at once can drop the
        # tail of a large one still in the transmit queue (seen with 1 MB grids), so linger.
        time.sleep(0.5)
        pub.undeclare()
    return {topic.key(rt.robot): count}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.recorder.loadgen", description=__doc__)
    p.add_argument("--connect", action="append", required=True, metavar="ENDPOINT")
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    p.add_argument("--profile", choices=("mixed", "scan", "grid"), default="mixed")
    p.add_argument("--seconds", type=float, default=5.0, help="mixed: how long to publish")
    p.add_argument("--rate-hz", type=float, default=1000.0, help="per topic; 0 = flat out")
    p.add_argument("--grid-hz", type=float, default=1.0, help="mixed: 1 MB grids per second")
    p.add_argument("--count", type=int, default=100_000, help="scan/grid: messages to send")
    args = p.parse_args(argv)
    rt = RuntimeConfig(robot=args.robot, connect=tuple(args.connect), diagnostics_period_s=1.0)
    t0 = time.perf_counter()
    if args.profile == "mixed":
        sent = run_mixed(rt, args.seconds, args.rate_hz, args.grid_hz)
    elif args.profile == "scan":
        payloads = [codec.encode(scan_message(i, STAMP0_NS + i)) for i in range(1000)]
        sent = run_raw(rt, keys.SCAN, payloads, args.count, args.rate_hz)
    else:
        payloads = [codec.encode(grid_message(i, STAMP0_NS + i)) for i in range(4)]
        sent = run_raw(rt, keys.GRID, payloads, args.count, args.rate_hz)
    print(json.dumps({"sent": sent, "seconds": time.perf_counter() - t0}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
