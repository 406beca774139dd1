"""Moving obstacles in the live map (voxels.py, "Moving obstacles"): a person walking through a
room, seen by the simulator's real sensors and mapped by the mapper node's own handlers, leaves
no trail, and no static obstacle loses a cell, with the robot standing or walking. The rule on
synthetic rays is tested in test_mapper_voxels.py."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np
import numpy.typing as npt
import pytest

from proto.arrays import Array
from proto.messages import Header, LaserScan, PointCloud, Pose3D
from services.mapper.node import Mapper, MapperConfig
from services.mapper.voxels import VoxelGrid
from sim.core import SimConfig, Simulator
from sim.world import World, load_world, parse_world
from tests.support import NodeStandIn

# A 8 x 6 m room with a door north; the robot stands at its west end looking east. A person
# comes in through the door from the corridor behind the wall (out of sight), walks across the
# room 3 m ahead of the robot, turns at the south wall and walks back out, again and again.
# Static obstacles of every kind the sensors see differently: a low box only the depth camera
# sees, a desk, a bin and a pillar the lidars see.
ROOM = """
name = "room_with_person"
bounds = [-0.5, -0.5, 8.5, 9.0]
[robot]
x = 1.0
y = 3.0
[goal]
x = 7.0
y = 3.0
[[wall]]
start = [0.0, 0.0]
end = [8.0, 0.0]
[[wall]]
start = [8.0, 0.0]
end = [8.0, 6.0]
[[wall]]
start = [0.0, 6.0]
end = [0.0, 0.0]
[[wall]]
start = [0.0, 6.0]
end = [3.3, 6.0]
[[wall]]
start = [4.7, 6.0]
end = [8.0, 6.0]
[[box]]
name = "low_box"
center = [2.5, 2.4]
size = [0.4, 0.4]
height = 0.2
[[box]]
name = "desk"
center = [6.0, 4.6]
size = [1.2, 0.6]
height = 0.75
[[cylinder]]
name = "bin"
center = [5.5, 1.4]
radius = 0.3
height = 0.6
[[cylinder]]
name = "pillar"
center = [6.8, 3.0]
radius = 0.2
height = 2.0
[[person]]
name = "walker"
route = [[4.0, 7.6], [4.0, 0.6]]
speed_mps = 1.0
"""
SCAN_NS = 100_000_000  # the stack's rates: scan and depth at 10 Hz, 3-D lidar at 5 Hz
CLOUD_EVERY = 2
GONE_S = 1.5  # the bar: a cell the person left this long ago is not occupied
Command = Callable[[float], tuple[float, float, float]]  # time (s) -> vx, vy (m/s), wz (rad/s)
Message = tuple[str, LaserScan | PointCloud]  # ("scan" | "cloud" | "depth", message)
Body = tuple[float, float, float]  # a person: centre x, y, radius (m)


def room(person: bool) -> World:
    text = ROOM if person else ROOM[: ROOM.index("[[person]]")]
    return parse_world(text, "room.toml")


@dataclass
class RoomRun:
    """What the mapper made of a world, scan by scan, and where its people had been."""

    grid: VoxelGrid
    occupied: list[npt.NDArray[np.bool_]]  # per tick: occupancy() >= threshold
    last_covered_s: npt.NDArray[np.float64]  # per cell: when the person last covered it
    covered_now: list[npt.NDArray[np.bool_]]  # per tick: cells the person covers
    times_s: list[float]


def cell_centres(g: VoxelGrid) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    xs = g.origin_x + (np.arange(g.width) + 0.5) * g.resolution_m
    ys = g.origin_y + (np.arange(g.height) + 0.5) * g.resolution_m
    return np.meshgrid(xs, ys)


def sensor_messages(
    world: World, seconds: float, command: Command | None = None
) -> Iterator[tuple[int, list[Message], list[list[Body]]]]:
    """The simulator (stepping walker; standing, or walking `command`) with its real sensors at
    the stack's rates: per scan period, the simulated time (ns), the messages the simulator
    node publishes then, built as it builds them (stamped with simulated time), and where the
    simulator had its people after each physics step of the period."""
    sim = Simulator(world, msgspec.structs.replace(SimConfig(), seed=3))
    c = sim.config
    for tick in range(round(seconds * 1e9 / SCAN_NS)):
        people: list[list[Body]] = []
        for _ in range(SCAN_NS // sim.step_ns):
            if command is not None and (sim.time_ns - sim.start_ns) % sim.period_ns == 0:
                sim.set_command(*command(sim.time_ns / 1e9))
            sim.advance(sim.step_ns)
            people.append([(x, y, r) for _, x, y, _, r in sim.people()])
        head = Header(stamp_ns=sim.time_ns)
        lx, ly, lz, lyaw = sim.lidar_pose()
        out: list[Message] = [
            (
                "scan",
                LaserScan(
                    header=head,
                    sensor_pose=Pose3D(x=lx, y=ly, z=lz, yaw=lyaw),
                    angle_min_rad=float(sim.scan_angles[0]),
                    angle_increment_rad=2 * math.pi / c.lidar_beams,
                    range_min_m=c.lidar_range_min_m,
                    range_max_m=c.lidar_range_max_m,
                    ranges=Array.from_numpy(sim.scan(), "<f4"),
                ),
            )
        ]
        if tick % CLOUD_EVERY == 0:
            x, y, z, yaw = sim.cloud_pose()
            cloud = PointCloud(
                header=head,
                sensor_pose=Pose3D(x=x, y=y, z=z, yaw=yaw),
                points=Array.from_numpy(sim.cloud(), "<f4"),
            )
            out.append(("cloud", cloud))
        x, y, z, roll, pitch, yaw = sim.depth_pose()
        depth = PointCloud(
            header=head,
            sensor_pose=Pose3D(x=x, y=y, z=z, roll=roll, pitch=pitch, yaw=yaw),
            points=Array.from_numpy(sim.depth(), "<f4"),
        )
        out.append(("depth", depth))
        yield sim.time_ns, out, people


def live_mapper(extent: tuple[float, float, float, float], **mapper: Any) -> Mapper:
    """The mapper node's `Mapper` without a bus, on a live grid of `extent` = x0, y0, width,
    height (m) and the node's settings otherwise."""
    x0, y0, w, h = extent
    cfg = MapperConfig(width_m=w, height_m=h, origin_x=x0, origin_y=y0, **mapper)
    m = Mapper(NodeStandIn(), cfg, live=True)  # type: ignore[arg-type]
    m.live = cfg.live_grid()
    return m


def insert(m: Mapper, kind: str, msg: LaserScan | PointCloud) -> None:
    """One message through the mapper node's handler for its key."""
    if isinstance(msg, LaserScan):
        m.on_scan(msg, kind)
    elif kind == "cloud":
        m.on_cloud(msg, kind)
    else:
        m.on_depth(msg, kind)


def run_world(
    world: World,
    seconds: float,
    extent: tuple[float, float, float, float],
    command: Command | None = None,
    **mapper: Any,
) -> RoomRun:
    """`sensor_messages`, each inserted by the mapper node's own handlers, the map's
    projection and the cells the world's people cover recorded at every scan."""
    m = live_mapper(extent, **mapper)
    g = m.live
    assert g is not None
    cx, cy = cell_centres(g)
    # A cell is covered when a person's disc reaches its square (and a sensor's noise more).
    slack = g.resolution_m * math.sqrt(0.5) + 0.05
    last = np.full(cx.shape, -np.inf)
    run = RoomRun(g, [], last, [], [])
    step_ns = round(SimConfig().timestep_s * 1e9)
    for t_ns, messages, people in sensor_messages(world, seconds, command):
        covered = np.zeros(cx.shape, bool)
        for i, now in enumerate(people):  # after every physics step of the period
            covered = np.zeros(cx.shape, bool)
            for px, py, r in now:
                covered |= np.hypot(cx - px, cy - py) <= r + slack
            last[covered] = (t_ns - (len(people) - 1 - i) * step_ns) / 1e9
        for kind, msg in messages:
            insert(m, kind, msg)
        run.occupied.append(g.occupancy() >= m.cfg.occupied_threshold)
        run.covered_now.append(covered)  # at the scan's time
        run.times_s.append(t_ns / 1e9)
    return run


def run_room(person: bool, seconds: float, **mapper: Any) -> RoomRun:
    """`ROOM` (with or without its person) around a standing robot."""
    return run_world(room(person), seconds, (-0.5, -0.5, 9.0, 9.5), **mapper)


def trail(run: RoomRun) -> list[tuple[float, int]]:
    """(time, cells) at each tick: occupied cells the person left GONE_S or more before."""
    out = []
    for t, occ, now in zip(run.times_s, run.occupied, run.covered_now, strict=True):
        gone = np.isfinite(run.last_covered_s) & (run.last_covered_s <= t - GONE_S) & ~now
        out.append((t, int((occ & gone).sum())))
    return out


def obstacle_cells(world: World, g: VoxelGrid) -> npt.NDArray[np.bool_]:
    """Cells whose square may meet an obstacle of the world's true geometry."""
    cx, cy = cell_centres(g)
    d = world.distance_to_obstacles(np.column_stack([cx.ravel(), cy.ravel()]))
    return (d <= g.resolution_m * math.sqrt(0.5)).reshape(cx.shape)


SECONDS = 16.0  # the person crosses the room twice (in at 1.6 s, out at 12.4 s) and is back


@pytest.fixture(scope="module")
def runs() -> dict[str, RoomRun]:
    """The room with and without its person, with the rule and without (transient_hold_s=0)."""
    return {
        "person": run_room(True, SECONDS),
        "person, no rule": run_room(True, SECONDS, transient_hold_s=0.0),
        "empty": run_room(False, SECONDS),
        "empty, no rule": run_room(False, SECONDS, transient_hold_s=0.0),
    }


def test_a_person_walking_through_a_room_leaves_no_occupied_cell_1_5_s_after_leaving(
    runs: dict[str, RoomRun],
) -> None:
    """The bar: at every scan, no cell the person left 1.5 s or more before is occupied in
    the projection the planner gets. Without the rule the same run leaves a trail."""
    run = runs["person"]
    assert np.isfinite(run.last_covered_s).sum() > 500  # the person did cross the room
    assert run.grid.transient_cleared > 0 and run.grid.transient_unmarked == 0
    assert [n for _, n in trail(run)] == [0] * len(run.times_s)
    ghosts = max(n for _, n in trail(runs["person, no rule"]))
    assert ghosts > 20


def test_the_static_obstacles_stay_cell_for_cell(runs: dict[str, RoomRun]) -> None:
    """No erosion: apart from the cells the person ever covered, the map with the person and
    the rule is the map of the empty room without the rule, cell for cell, and every obstacle
    cell the robot sees is occupied in it; in the empty room the rule changes nothing."""
    base = runs["empty, no rule"]
    person = runs["person"]
    walked = np.isfinite(person.last_covered_s)
    world = room(False)
    seen = base.occupied[-1] & obstacle_cells(world, base.grid)
    cx, cy = cell_centres(base.grid)
    names = {world.nearest_obstacle((x, y)) for x, y in zip(cx[seen], cy[seen], strict=True)}
    assert {"low_box", "desk", "bin", "pillar"} <= names  # every kind of obstacle is seen
    np.testing.assert_array_equal(person.occupied[-1] & ~walked, base.occupied[-1] & ~walked)
    assert (person.occupied[-1] | walked)[seen].all()
    for with_rule, without in zip(runs["empty"].occupied, base.occupied, strict=True):
        np.testing.assert_array_equal(with_rule, without)


def room_walk(t_s: float) -> tuple[float, float, float]:
    """East towards the person's route (no nearer than 1.5 m to it), a look around, back."""
    if t_s < 1.0:
        return 0.0, 0.0, 0.0
    if t_s < 5.0:
        return 0.3, 0.0, 0.0
    if t_s < 9.0:
        return 0.0, 0.0, 0.25 * math.sin(t_s)
    if t_s < 12.0:
        return -0.2, 0.0, 0.0
    return 0.0, 0.0, 0.0


def test_a_walking_robot_loses_no_cell_of_the_empty_room() -> None:
    """Walking, its rays cross the low box's edges and corners before and after they hit
    them: the map with the rule is the map without it at every scan."""
    extent = (-0.5, -0.5, 9.0, 9.5)
    with_rule = run_world(room(False), SECONDS, extent, room_walk)
    without = run_world(room(False), SECONDS, extent, room_walk, transient_hold_s=0.0)
    for a, b in zip(with_rule.occupied, without.occupied, strict=True):
        np.testing.assert_array_equal(a, b)


def office_walk(t_s: float) -> tuple[float, float, float]:
    """North out of the start, a right turn, then east across the south-west room."""
    if t_s < 2.5:
        return 0.5, 0.0, 0.0
    if t_s < 5.6:
        return 0.0, 0.0, -0.5
    return 0.4, 0.0, 0.0


def test_a_walking_robot_loses_no_cell_of_a_static_office() -> None:
    """While the robot walks, desk and table tops are crossed by rays before they are hit
    (their voxels are marked transient) and wall faces by grazing rays: the map with the rule
    holds every cell the map without it holds, at every scan."""
    world = load_world("office")
    extent = (-0.5, -0.5, 21.0, 15.0)
    with_rule = run_world(world, 12.0, extent, office_walk)
    without = run_world(world, 12.0, extent, office_walk, transient_hold_s=0.0)
    obstacles = obstacle_cells(world, without.grid)
    assert (with_rule.grid.transient().any(axis=2) & obstacles).sum() > 100  # the hazard
    assert (without.occupied[-1] & obstacles).sum() > 1000
    for a, b in zip(with_rule.occupied, without.occupied, strict=True):
        np.testing.assert_array_equal(a, b)


def test_the_rule_runs_on_simulated_time_and_repeats_to_the_bit() -> None:
    a, b = run_room(True, 4.0), run_room(True, 4.0)
    assert a.grid.transient().any()
    np.testing.assert_array_equal(a.grid.q, b.grid.q)
    np.testing.assert_array_equal(a.grid.transient(), b.grid.transient())
    assert a.grid.now_ns == round(4.0 * 1e9)
