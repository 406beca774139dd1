"""What a launch needs beyond the stack file: a run folder, per-run overrides, worlds and goals.

`overrides_for` turns a launch's choices (world, live or static map, lockstep, controller,
start pose) into `--set` overrides per process, so the stack file stays the single description
of the processes and their defaults.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import cv2
import msgspec
import numpy as np

from proto import graph, keys
from proto.messages import PositionGoal
from services.mapper.maps import save_ros_map
from services.runtime.node import Node
from services.stack.stackfile import StackFile, StackSettings
from services.stack.supervise import free_port
from services.viz.convert import mcap_to_rrd
from sim import world as sim_world

MCAP_NAME = "recording.mcap"
RRD_NAME = "recording.rrd"
STATIC_MAP_NAME = "world_map.yaml"
STATIC_MAP_RESOLUTION_M = 0.05
# With a live map the controller stops while the map's content is older than this (stack s):
# four of the mapper's 0.5 s publishing periods.
LIVE_MAX_MAP_AGE_S = 2.0


def new_run_dir(stack: StackFile, kind: str) -> Path:
    """A fresh `runs/<kind>-<UTC timestamp>` folder; `runs/latest` points at it."""
    root = stack.run_dir()
    root.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    run = root / f"{kind}-{stamp}-{time.time_ns() % 1_000_000:06d}"
    run.mkdir()
    latest = root / "latest"
    if latest.is_symlink() or not latest.exists():
        latest.unlink(missing_ok=True)
        latest.symlink_to(run.name)
    return run


def mcap_path(run_dir: Path) -> Path:
    return run_dir / MCAP_NAME


def on_free_port(stack: StackFile) -> StackFile:
    """The same stack with its router on a free loopback port."""
    port = free_port(stack.stack.host)
    settings: StackSettings = msgspec.structs.replace(stack.stack, port=port)
    return msgspec.structs.replace(stack, stack=settings)


def load_world(world: str) -> Any:
    """The simulator's world (name in sim/worlds, a world file, or a map file)."""
    return sim_world.load_world(world)


def world_goal(
    world: Any, clearance_m: float = 0.6, resolution_m: float = 0.1
) -> tuple[float, float]:
    """The world's default goal; a world built from a map file has none, so its goal is the
    free point farthest from the start among those reachable with `clearance_m` to spare."""
    if world.goal is not None:
        gx, gy = world.goal[:2]
        return float(gx), float(gy)
    dist, (ox, oy) = world.distance_field(resolution_m, clearance_m + resolution_m)
    free = (dist >= clearance_m).astype(np.uint8)
    _, labels = cv2.connectedComponents(free, connectivity=8)
    sx, sy = world.start[:2]
    start_label = labels[int((sy - oy) / resolution_m), int((sx - ox) / resolution_m)]
    if start_label == 0:
        raise ValueError(f"world {world.name}: the start has less than {clearance_m} m clearance")
    iy, ix = np.nonzero(labels == start_label)
    x, y = ox + (ix + 0.5) * resolution_m, oy + (iy + 0.5) * resolution_m
    far = int(np.argmax(np.hypot(x - sx, y - sy)))
    return float(x[far]), float(y[far])


def default_goal(world: Any, goal_id: str) -> PositionGoal:
    gx, gy = world_goal(world)
    return PositionGoal(goal_id=goal_id, x=gx, y=gy)


def overrides_for(
    stack: StackFile,
    run_dir: Path,
    *,
    world: str,
    the_world: Any,
    map_mode: str,
    lockstep: bool,
    viz: bool,
    start: tuple[float, float, float] | None = None,
    controller: str | None = None,
    joining: tuple[str, ...] = (),
) -> dict[str, list[str]]:
    """`--set` overrides per process for one launch (`world` as the simulator is told it,
    `the_world` the same world loaded). In lockstep the barrier waits for the declared
    participants among the stack's processes and for the clients named in `joining`."""
    sim = [f'world="{world}"']
    if lockstep:
        sim.append('mode="lockstep"')
        names = [p.name for p in stack.processes if graph.lockstep_timeout_s(p.name) > 0.0]
        sim.append(f"lockstep_participants={json.dumps([*names, *joining])}")
    if start is not None:
        sim.append(f"start=[{start[0]}, {start[1]}, {start[2]}]")
    mapper: list[str] = []
    ctl: list[str] = [f'controller="{controller}"'] if controller else []
    if map_mode == "live":  # the live grid spans the world with 2 m to spare on every side
        ctl.append(f"max_map_age_s={LIVE_MAX_MAP_AGE_S}")
        xmin, ymin, xmax, ymax = the_world.bounds()
        mapper += [
            f"origin_x={xmin - 2.0}",
            f"origin_y={ymin - 2.0}",
            f"width_m={xmax - xmin + 4.0}",
            f"height_m={ymax - ymin + 4.0}",
        ]
    if map_mode == "static":  # the mapper serves the world as the simulator builds it
        grid_file = run_dir / STATIC_MAP_NAME
        write_static_map(the_world, grid_file)
        mapper.append(f'map_file="{grid_file}"')
    over: dict[str, list[str]] = {
        "sim": sim,
        "mapper": mapper,
        "recorder": [f'path="{mcap_path(run_dir)}"'],
        "controller": ctl,
    }
    if viz:
        over["viz"] = [f'rrd_path="{run_dir / RRD_NAME}"']
    return over


def write_static_map(world: Any, path: Path) -> None:
    """Rasterise the world into a ROS map for a static-map mapper."""
    save_ros_map(world.to_grid(STATIC_MAP_RESOLUTION_M), path)


def publish_goal_when_ready(node: Node, goal: PositionGoal, timeout_s: float = 30.0) -> None:
    """Publish `goal` once the planner listens and the robot's pose and a costmap exist."""
    pose = node.subscribe(keys.POSE)
    # Latched: a planner that restarts mid-mission fetches the goal it was working on.
    pub = node.publisher(keys.GOAL)
    deadline = time.monotonic() + timeout_s
    have_map = False
    while time.monotonic() < deadline:
        node.spin_once(0.05)
        if not have_map:
            have_map = node.fetch(keys.COSTMAP, timeout_s=0.5) is not None
        if have_map and pose.latest is not None and pub.has_subscribers:
            break
    pub.put(goal)


def convert_to_rrd(mcap: Path, notes: list[str]) -> str:
    """Convert a mission's MCAP to .rrd beside it; returns the path ('' if it failed)."""
    rrd = mcap.with_suffix(".rrd")
    try:
        mcap_to_rrd(mcap, rrd, progress=False)
    except Exception as exc:  # a failed conversion must not hide the mission's own result
        notes.append(f"rrd conversion failed: {type(exc).__name__}: {exc}")
        return ""
    return str(rrd)
