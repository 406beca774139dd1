"""Missions end to end: real processes under supervisord, in lockstep, on every shipped world.

Each mission starts the whole stack (router, simulator, mapper, planner, controller, recorder)
on a free port, sends one goal and watches the bus. A* missions map live from the lidar
(planning optimistically through unknown space and replanning as walls appear, as `make up`
does); RRT* missions plan among the circles of the known map. Every report must show success,
no contact events, and a walked clearance, against the world's true geometry, of at least the
margin less the tracking allowance. The `warehouse` and `storeroom` worlds put obstacles
0.1-0.45 m high (below the 2D lidar's plane, some in the 3D lidar's near blind zone) across
the route; a contact with anything fails a mission.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from proto import keys
from proto.messages import HeightGrid, Odometry
from services.recorder.reader import iter_records
from services.stack.mission import MissionReport, run_mission
from tests.support import SHARED_DATA

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

MARGIN_M = 0.35  # deploy/stack.toml
TRACKING_ALLOWANCE_M = 0.05  # what the walked trajectory may lose to the margin
HOUSE = SHARED_DATA / "rosmaps" / "aws_small_house" / "map.yaml"
HOUSE_START = (-6.25, -3.0, 0.0)  # living room (left) ...
HOUSE_GOAL = (6.5, -3.0)  # ... to the room on the right, through the hall

PLANS = [("astar", "live"), ("rrtstar", "static")]


def lockstep_mission(
    world: str, goal: tuple[float, float] | None, run_dir: Path, **kw: Any
) -> MissionReport:
    """One lockstep mission as every test here runs it (kw: planner, map_mode, start, ...)."""
    kw.setdefault("timeout_s", 300)
    kw.setdefault("convert_rrd", False)
    return run_mission(world, goal, lockstep=True, run_dir=run_dir, **kw)


def assert_safe_success(report: MissionReport) -> None:
    assert report.success, report.json()
    assert report.contacts == 0, report.json()
    assert report.min_clearance_m >= MARGIN_M - TRACKING_ALLOWANCE_M, report.json()
    assert report.final_distance_m <= 0.3, report.json()
    # The suite walks the default robot, the biped: every sole landed clear of every obstacle.
    assert report.walker == "stepping", report.json()
    assert report.footsteps > 10, report.json()
    assert 0.0 < report.min_feet_clearance_m < math.inf, report.json()


@pytest.mark.parametrize(("planner", "map_mode"), PLANS)
@pytest.mark.parametrize("world", ["forest", "maze"])
def test_mission_succeeds_safely(world: str, planner: str, map_mode: str, tmp_path: Path) -> None:
    report = lockstep_mission(world, None, tmp_path, planner=planner, map_mode=map_mode)
    assert_safe_success(report)


@pytest.mark.parametrize(("planner", "map_mode"), PLANS)
def test_mission_on_a_world_built_from_a_real_ros_map(
    planner: str, map_mode: str, tmp_path: Path
) -> None:
    if not HOUSE.exists():
        pytest.skip(f"shared data {HOUSE} is absent")
    report = lockstep_mission(
        str(HOUSE), HOUSE_GOAL, tmp_path, start=HOUSE_START, planner=planner, map_mode=map_mode
    )
    assert_safe_success(report)


@pytest.mark.parametrize(("planner", "map_mode"), PLANS)
@pytest.mark.parametrize("world", ["warehouse", "storeroom"])
def test_mission_among_low_obstacles_succeeds_safely(
    world: str, planner: str, map_mode: str, tmp_path: Path
) -> None:
    report = lockstep_mission(world, None, tmp_path, planner=planner, map_mode=map_mode)
    assert_safe_success(report)
    # The mapper's height grid was on the bus and saw the low things for what they are.
    if map_mode == "live":
        heights = [m for _, _, _, m in iter_records(report.mcap, include=[keys.HEIGHT.key()])]
        assert heights, "no height grid recorded"
        last = heights[-1]
        assert isinstance(last, HeightGrid)
        top = last.heights_m()
        assert 0.05 < float(top[(top > 0) & (top < 0.5)].max(initial=0.0)) < 0.5


PLATE = """
name = "plate"
bounds = [-1.0, -2.0, 9.0, 2.0]
[robot]
x = 0.0
y = 0.0
yaw_deg = 0.0
[goal]
x = 7.0
y = 0.0
[[box]]
name = "wall_south"
center = [4.0, -1.8]
size = [10.0, 0.2]
height = 1.0
[[box]]
name = "wall_north"
center = [4.0, 1.8]
size = [10.0, 0.2]
height = 1.0
[[box]]
name = "hidden_plate"
center = [3.5, 0.0]
size = [0.6, 3.4]
height = 0.03
"""


@pytest.mark.parametrize("walker", ["stepping", "cylinder"])
def test_a_mission_with_a_contact_fails_with_reason_collision(walker: str, tmp_path: Path) -> None:
    # A 3 cm plate across the corridor lies below the mapper's obstacle band: nothing maps it,
    # the robot strikes it, and the mission fails however far it gets.
    world = tmp_path / "plate.toml"
    world.write_text(PLATE)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "services",
            "mission",
            "--world",
            str(world),
            "--walker",
            walker,
            "--lockstep",
            "--stop-on-collision",
            "--no-rrd",
            "--json",
            "--timeout",
            "120",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 1, proc.stdout + proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["walker"] == walker
    assert report["success"] is False
    assert report["reason"].startswith("collision: "), report["reason"]
    assert report["contacts"] >= 1
    first = report["collisions"][0]
    assert first["other"] == "hidden_plate"
    assert first["t_s"] > 1.0
    if walker == "cylinder":
        assert first["part"] == "body"
        assert 3.2 - 0.3 <= first["x"] <= 3.2 + 0.05  # the plate's west face, x = 3.2
        # The body (0.25 m in radius) touched it: its centre came within a radius of the plate.
        assert report["min_clearance_m"] <= 0.25 + 0.005
        assert report["min_clearance_to"] == "hidden_plate"
        assert report["footsteps"] == 0
    else:
        # A sole swings over the 3 cm plate (apex 0.1 m) and lands on it, or a leg meets it
        # first: the part is named, the place is on the plate, at most its height up.
        assert first["part"].endswith(("_foot", "_shin")), first
        assert 3.2 - 0.05 <= first["x"] <= 3.8 + 0.05, first
        assert first["z"] <= 0.03 + 0.005, first
        assert report["footsteps"] > 5
        assert report["min_feet_clearance_to"] == "hidden_plate"
        assert report["min_feet_clearance_m"] < 0.05


def test_office_rrtstar_mission(tmp_path: Path) -> None:
    report = lockstep_mission("office", None, tmp_path, planner="rrtstar", map_mode="static")
    assert_safe_success(report)


def test_office_astar_mission_records_every_key_and_converts_to_rrd(
    office_live_mission: MissionReport,
) -> None:
    report = office_live_mission  # lockstep, live map, A*, converted to .rrd
    assert_safe_success(report)
    with open(report.mcap, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    topics = {ch.topic for ch in summary.channels.values()}
    published = [
        keys.CLOCK,
        keys.POSE,
        keys.SCAN,
        keys.GRID,
        keys.COSTMAP,
        keys.CIRCLES,
        keys.PATH,
        keys.CMD_VEL,
        keys.CONTROLLER_STATUS,
        keys.GOAL,
    ]
    for topic in published:
        assert topic.key() in topics, f"{topic.key()} missing from {sorted(topics)}"
    for service in ("sim", "mapper", "planner", "controller", "recorder", "mission"):
        assert keys.diagnostics(service).key() in topics
    counts = summary.statistics.channel_message_counts
    assert all(counts[cid] > 0 for cid in summary.channels)
    assert report.rrd and Path(report.rrd).stat().st_size > 0
    # The controller's idle commands from before the join are not of the run: the simulator
    # does not wait for them (each wait would be 2 s of a lost command).
    sim_log = (Path(report.run_dir) / "logs" / "sim.log").read_text()
    assert "released but never came" not in sim_log


SEALED = """
name = "sealed"
bounds = [-1.0, -1.0, 13.0, 9.0]
[robot]
x = 1.0
y = 1.0
yaw_deg = 0.0
[goal]
x = 9.0
y = 5.0
[[wall]]
start = [7.0, 3.0]
end = [11.0, 3.0]
[[wall]]
start = [11.0, 3.0]
end = [11.0, 7.0]
[[wall]]
start = [11.0, 7.0]
end = [7.0, 7.0]
[[wall]]
start = [7.0, 7.0]
end = [7.0, 3.0]
"""


def test_a_goal_in_a_sealed_room_fails_clearly_within_its_timeout(tmp_path: Path) -> None:
    world = tmp_path / "sealed.toml"
    world.write_text(SEALED)
    report = lockstep_mission(str(world), None, tmp_path, map_mode="static", timeout_s=60)
    assert not report.success
    assert report.reason.startswith("planner: no_path"), report.reason
    assert report.wall_time_s < 60


@pytest.mark.parametrize(
    ("goal", "status"),
    [((9.0, 3.0), "goal_in_collision"), ((-40.0, 2.0), "invalid_request")],
    ids=["inside-a-wall", "outside-the-map"],
)
def test_impossible_goals_fail_with_their_status(
    goal: tuple[float, float], status: str, tmp_path: Path
) -> None:
    world = tmp_path / "sealed.toml"
    world.write_text(SEALED)
    report = lockstep_mission(str(world), goal, tmp_path, map_mode="static", timeout_s=60)
    assert not report.success
    assert report.reason.startswith(f"planner: {status}"), report.reason


def _trajectory(mcap: str) -> list[tuple[int, float, float, float, float, float, float]]:
    """Every recorded pose of the robot (stamp, x, y, yaw, vx, vy, wz), in stamp order."""
    poses = {}
    for _, _, _, m in iter_records(mcap, include=[keys.POSE.key()]):
        assert isinstance(m, Odometry)
        poses[m.header.stamp_ns] = (m.header.stamp_ns, m.x, m.y, m.yaw, m.vx, m.vy, m.wz)
    return [poses[t] for t in sorted(poses)]


@pytest.mark.parametrize("map_mode", ["live", "static"])
def test_a_lockstep_mission_repeats_to_the_bit_on_a_loaded_machine(
    tmp_path: Path, map_mode: str, request: pytest.FixtureRequest
) -> None:
    # The same A* mission twice, the second with two CPU burners beside the stack: the
    # lockstep barrier keeps wall-clock latency (mapping, planning, a slow process) out of
    # simulated time, so the walked trajectory is the same to the last bit. With the live map
    # the mapper and planner are participants too: every scan is integrated, every map
    # published and every replan answered at the same step of both runs.
    a: MissionReport = (
        request.getfixturevalue("office_live_mission")  # the idle run, shared with replay
        if map_mode == "live"
        else lockstep_mission("office", None, tmp_path / "a", planner="astar", map_mode=map_mode)
    )
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        b = lockstep_mission("office", None, tmp_path / "b", planner="astar", map_mode=map_mode)
    finally:
        for p in burners:
            p.kill()
            p.wait()
    assert_safe_success(a)
    assert_safe_success(b)
    ta, tb = _trajectory(a.mcap), _trajectory(b.mcap)
    end = min(ta[-1][0], tb[-1][0])  # the runs stop at different wall moments after arrival
    ta, tb = [p for p in ta if p[0] <= end], [p for p in tb if p[0] <= end]
    assert len(ta) > 1000  # the whole walk, at 100 Hz
    assert [p[0] for p in ta] == [p[0] for p in tb], "the runs recorded different pose stamps"
    first_diff = next((i for i, (p, q) in enumerate(zip(ta, tb, strict=True)) if p != q), None)
    assert first_diff is None, f"trajectories part at {ta[first_diff]} vs {tb[first_diff]}"
    # The goal landed at the same simulated instant and the robot arrived at the same one.
    assert a.time_s == b.time_s
