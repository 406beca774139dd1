"""A synthetic mission written in the recorder's MCAP layout, for tests, benchmarks and demos.

    python -m services.viz.synthetic OUT.mcap [--duration-s 20] [--grid 400]

The robot drives a gentle arc past a field of circular obstacles while every producer
publishes at a typical rate. The layout is the recorder's: one channel per key with the key as
topic, JSON messages (`proto.codec.to_json`) with the hoisted JSON schema, log_time = receive
time (stamp + a small delay); plus a quarantine channel and diagnostics, which viewers skip.
`Mission.expected` tells how many samples of each key were written, so a test can check a
conversion row by row.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from proto import codec, keys
from proto.arrays import Array
from proto.messages import (
    CircleSet,
    Clock,
    ControllerState,
    ControllerStatus,
    CostGrid,
    Diagnostics,
    Header,
    LaserScan,
    Message,
    OccupancyGrid,
    Odometry,
    Pose2D,
    Pose3D,
    PositionGoal,
    VelocityCommand,
)
from proto.messages import Path as PathMsg
from proto.robot import DIGIT

NS = 1_000_000_000
QUARANTINE_TOPIC = f"{keys.ROOT}/_quarantine"


@dataclass(frozen=True)
class MissionSpec:
    """Rates (Hz) and sizes of the synthetic mission."""

    duration_s: float = 10.0
    robot: str = keys.DEFAULT_ROBOT
    grid_cells: int = 200  # the grid is grid_cells x grid_cells
    resolution_m: float = 0.05
    grid_hz: float = 2.0
    grid_changes: bool = True  # False: every grid equals the first (tests skip-unchanged)
    pose_hz: float = 100.0
    clock_hz: float = 100.0
    cmd_hz: float = 50.0
    status_hz: float = 10.0
    scan_hz: float = 10.0
    scan_beams: int = 360
    circles_hz: float = 1.0
    circles: int = 40
    speed_mps: float = 0.5
    chunk_size_bytes: int = 64 * 1024  # small chunks, like a recorder flushing every second


@dataclass
class Mission:
    """What was written: per-key sample counts and the distinct grids among them."""

    path: Path
    spec: MissionSpec
    expected: dict[str, int] = field(default_factory=dict)
    distinct_grids: int = 0
    distinct_circle_sets: int = 0
    last_stamp_ns: int = 0

    def count(self, topic: keys.Topic) -> int:
        return self.expected.get(topic.key(self.spec.robot), 0)


def _ticks(hz: float, duration_s: float) -> list[int]:
    n = math.floor(duration_s * hz + 1e-9)
    return [round(k * NS / hz) for k in range(n)]


def _pose_at(t_s: float, spec: MissionSpec) -> tuple[float, float, float, float, float]:
    """x, y, yaw, v, w of the robot at time t on an arc of radius 20 m."""
    radius_m = 20.0
    w = spec.speed_mps / radius_m
    yaw = w * t_s
    x = 1.0 + radius_m * math.sin(yaw)
    y = 1.0 + radius_m * (1.0 - math.cos(yaw))
    return x, y, yaw, spec.speed_mps, w


def _obstacles(spec: MissionSpec) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(7)
    side_m = spec.grid_cells * spec.resolution_m
    centers = rng.uniform(0.0, side_m, size=(spec.circles, 2))
    radii = rng.uniform(0.05, 0.3, size=spec.circles)
    return centers, radii


def _grids(spec: MissionSpec, k: int) -> tuple[np.ndarray, np.ndarray]:
    n, res = spec.grid_cells, spec.resolution_m
    centers, radii = _obstacles(spec)
    yy, xx = np.mgrid[0:n, 0:n]
    occ = np.zeros((n, n), np.int8)
    occ[: n // 8, :] = -1  # an unexplored strip at the bottom
    for (cx, cy), r in zip(centers, radii, strict=True):
        d2 = ((xx + 0.5) * res - cx) ** 2 + ((yy + 0.5) * res - cy) ** 2
        occ[d2 <= r * r] = 100
    if spec.grid_changes:
        occ[n - 1 - (k % n), : 1 + k % n] = 100  # a growing wall makes every grid differ
    cost = np.where(occ == 100, 254, np.where(occ < 0, 255, 0)).astype(np.uint8)
    return occ, cost


def write_mission(out: str | Path, spec: MissionSpec | None = None) -> Mission:
    """Write the synthetic mission to `out` and return what it holds."""
    spec = spec or MissionSpec()
    mission = Mission(Path(out), spec)
    robot = spec.robot
    samples: list[tuple[int, str, Message]] = []  # (stamp_ns, key, message)

    def add(stamp_ns: int, topic: keys.Topic | str, msg: Message) -> None:
        key = topic.key(robot) if isinstance(topic, keys.Topic) else topic
        samples.append((stamp_ns, key, msg))

    def header(t: int, seq: int, frame: str = "map") -> Header:
        return Header(stamp_ns=t, seq=seq, frame_id=frame)

    for i, t in enumerate(_ticks(spec.clock_hz, spec.duration_s)):
        add(t, keys.CLOCK, Clock(header=header(t, i), step=i))
    for i, t in enumerate(_ticks(spec.pose_hz, spec.duration_s)):
        x, y, yaw, v, w = _pose_at(t / NS, spec)
        add(t, keys.POSE, Odometry(header=header(t, i), x=x, y=y, yaw=yaw, vx=v, wz=w))
    for i, t in enumerate(_ticks(spec.cmd_hz, spec.duration_s)):
        _, _, _, v, w = _pose_at(t / NS, spec)
        add(t, keys.CMD_VEL, VelocityCommand(header=header(t, i, "base"), vx=v * 1.02, wz=w))
    for i, t in enumerate(_ticks(spec.status_hz, spec.duration_s)):
        state: ControllerState = "following" if t < spec.duration_s * NS * 0.9 else "reached"
        add(
            t,
            keys.CONTROLLER_STATUS,
            ControllerStatus(
                header=header(t, i),
                state=state,
                goal_id="g1",
                controller="pd",
                cross_track_m=0.02 * math.sin(t / NS),
                heading_error_rad=0.01,
                distance_to_goal_m=max(0.0, spec.speed_mps * (spec.duration_s - t / NS)),
            ),
        )
    angles = (0.0, 2 * math.pi / spec.scan_beams)
    for i, t in enumerate(_ticks(spec.scan_hz, spec.duration_s)):
        x, y, yaw, _, _ = _pose_at(t / NS, spec)
        ranges = np.full(spec.scan_beams, 4.0, np.float32)
        ranges[::10] = np.inf  # no return
        ranges[1::10] = 20.0  # max range
        add(
            t,
            keys.SCAN,
            LaserScan(
                header=header(t, i),
                sensor_pose=Pose3D(x=x, y=y, z=1.0, yaw=yaw),
                angle_min_rad=angles[0],
                angle_increment_rad=angles[1],
                range_min_m=0.1,
                range_max_m=20.0,
                ranges=Array.from_numpy(ranges, dtype="<f4"),
            ),
        )
    grid_sigs: set[bytes] = set()
    for i, t in enumerate(_ticks(spec.grid_hz, spec.duration_s)):
        occ, cost = _grids(spec, i)
        grid_sigs.add(occ.tobytes())
        origin = Pose2D(x=0.0, y=0.0, yaw=0.0)
        add(
            t,
            keys.GRID,
            OccupancyGrid(
                header=header(t, i),
                resolution_m=spec.resolution_m,
                origin=origin,
                data=Array.from_numpy(occ, dtype="|i1"),
            ),
        )
        add(
            t + 1_000_000,
            keys.COSTMAP,
            CostGrid(
                header=header(t + 1_000_000, i),
                resolution_m=spec.resolution_m,
                origin=origin,
                data=Array.from_numpy(cost, dtype="|u1"),
                source_stamp_ns=t,
            ),
        )
    mission.distinct_grids = len(grid_sigs)
    centers, radii = _obstacles(spec)
    for i, t in enumerate(_ticks(spec.circles_hz, spec.duration_s)):
        add(
            t + 2_000_000,
            keys.CIRCLES,
            CircleSet(
                header=header(t + 2_000_000, i),
                centers=Array.from_numpy(centers, dtype="<f8"),
                radii=Array.from_numpy(radii, dtype="<f8"),
                margin_m=DIGIT.safety_margin_m,
            ),
        )
    mission.distinct_circle_sets = 1 if spec.circles_hz * spec.duration_s >= 1 else 0
    goal_t = 5_000_000
    gx, gy, _, _, _ = _pose_at(spec.duration_s, spec)
    add(goal_t, keys.GOAL, PositionGoal(header=header(goal_t, 0), goal_id="g1", x=gx, y=gy))
    wps = np.array([_pose_at(s, spec)[:2] for s in np.linspace(0.0, spec.duration_s, 30)])
    add(
        goal_t + 20_000_000,
        keys.PATH,
        PathMsg(
            header=header(goal_t + 20_000_000, 0),
            goal_id="g1",
            planner="astar",
            waypoints=Array.from_numpy(wps, dtype="<f8"),
            length_m=spec.speed_mps * spec.duration_s,
        ),
    )
    add(
        NS // 2,
        keys.diagnostics("mapper"),
        Diagnostics(header=header(NS // 2, 0), service="mapper"),
    )

    samples.sort(key=lambda s: (s[0], s[1]))
    with Path(out).open("wb") as fh:
        writer = Writer(fh, chunk_size=spec.chunk_size_bytes, compression=CompressionType.ZSTD)
        writer.start(profile="", library="footpath synthetic mission")
        channels: dict[str, int] = {}
        for stamp, key, msg in samples:
            if key not in channels:
                tp = type(msg)
                sid = writer.register_schema(
                    name=f"footpath.{tp.__name__}",
                    encoding="jsonschema",
                    data=codec.json_schema_bytes(tp),
                )
                channels[key] = writer.register_channel(
                    topic=key, message_encoding="json", schema_id=sid
                )
            log_time = stamp + 300_000  # received 0.3 ms after stamping
            writer.add_message(
                channels[key], log_time=log_time, publish_time=stamp, data=codec.to_json(msg)
            )
            mission.expected[key] = mission.expected.get(key, 0) + 1
            mission.last_stamp_ns = max(mission.last_stamp_ns, stamp)
        qch = writer.register_channel(
            topic=QUARANTINE_TOPIC, message_encoding="application/octet-stream", schema_id=0
        )
        writer.add_message(qch, log_time=NS, publish_time=NS, data=b"\x00garbage")
        mission.expected[QUARANTINE_TOPIC] = 1
        writer.finish()
    return mission


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m services.viz.synthetic", description=__doc__.split("\n")[0]
    )
    p.add_argument("out", help="MCAP file to write")
    p.add_argument("--duration-s", type=float, default=20.0)
    p.add_argument("--grid", type=int, default=400, help="grid cells per side")
    args = p.parse_args(argv)
    m = write_mission(args.out, MissionSpec(duration_s=args.duration_s, grid_cells=args.grid))
    print(f"wrote {m.path}: {sum(m.expected.values())} messages over {args.duration_s} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
