"""The mission report's figures from what the watcher saw, against the world's true geometry."""

from __future__ import annotations

import math

import pytest

from proto.messages import FootSide, Footstep, Header
from services.stack.mission import MissionReport, _fill, _Watch
from sim.world import parse_world

# One box: x in [2, 3], y in [-1, 1], 0.5 m high; the robot's start and goal are beside it.
WORLD = """
name = "one_box"
bounds = [-2.0, -3.0, 6.0, 3.0]
[robot]
x = 0.0
y = 0.0
yaw_deg = 0.0
[goal]
x = 4.5
y = 2.5
[[box]]
name = "crate"
center = [2.5, 0.0]
size = [1.0, 2.0]
height = 0.5
"""


def _step(side: FootSide, x: float, y: float, yaw: float) -> Footstep:
    return Footstep(header=Header(stamp_ns=1), side=side, x=x, y=y, yaw=yaw)


def test_feet_clearance_is_the_least_sole_outline_distance_at_touchdown() -> None:
    world = parse_world(WORLD)
    watch = _Watch(goal_id="g", outcome=(True, "reached"))
    # A sole along x ends 0.1 m ahead of its centre: 2.0 - (1.0 + 0.1) = 0.9 m from the box.
    watch.footsteps.append(_step("left", 1.0, 0.0, 0.0))
    # Turned 90°, its half-width (0.05 m) faces the box: 2.0 - (1.6 + 0.05) = 0.35 m.
    watch.footsteps.append(_step("right", 1.6, 0.5, math.pi / 2))
    report = MissionReport(True, "reached", "one_box", "astar", "default", (4.5, 2.5))
    _fill(report, watch, world)
    assert report.footsteps == 2
    assert report.min_feet_clearance_m == pytest.approx(0.35, abs=1e-9)
    assert report.min_feet_clearance_to == "crate"


def test_a_walker_without_feet_reports_no_feet_clearance() -> None:
    world = parse_world(WORLD)
    report = MissionReport(True, "reached", "one_box", "astar", "default", (4.5, 2.5))
    _fill(report, _Watch(goal_id="g", outcome=(True, "reached")), world)
    assert report.footsteps == 0
    assert math.isinf(report.min_feet_clearance_m)
    assert '"min_feet_clearance_m": null' in report.json()


def test_the_least_distance_to_a_person_is_taken_where_they_were_at_each_pose() -> None:
    # Alice walks east along y = 1.5 at 1 m/s, at x = t; the robot stands at (3, -2) until
    # t = 3 s and is then at (3, 1) (a pose with no people state at its stamp is not paired).
    world = parse_world(WORLD)
    watch = _Watch(goal_id="g", outcome=(True, "reached"))
    watch.poses += [(round(t * 1e9), 3.0, -2.0) for t in (0.0, 1.0, 2.0, 3.0)]
    watch.poses.append((round(3.5e9), 3.0, 1.0))
    watch.people += [
        (round(t * 1e9), [("alice", t, 1.5, 0.25), ("bob", -5.0, -2.0, 0.3)])
        for t in (0.0, 1.0, 2.0, 3.0, 4.0)
    ]
    report = MissionReport(True, "reached", "one_box", "astar", "default", (4.5, 2.5))
    _fill(report, watch, world)
    # At t = 3 s she is at (3, 1.5): 3.5 m from the robot's centre, less her 0.25 m radius.
    assert report.min_person_distance_m == pytest.approx(3.5 - 0.25, abs=1e-9)
    assert report.min_person_distance_to == "alice"
    bare = MissionReport(True, "reached", "one_box", "astar", "default", (4.5, 2.5))
    _fill(bare, _Watch(goal_id="g", outcome=(True, "reached"), poses=watch.poses), world)
    assert math.isinf(bare.min_person_distance_m)


def test_on_footstep_plans_the_centre_clearance_skips_what_the_soles_step_over() -> None:
    """A walk across a 7 cm cable beside the crate: the centre passes over the cable, so its
    clearance is to the crate (taller than the step-over height); without that height every
    obstacle counts and the walk is inside the cable. The soles' clearance counts everything."""
    world = parse_world(
        WORLD + '[[box]]\nname = "cable"\ncenter = [0.5, 0.0]\nsize = [0.1, 2.0]\nheight = 0.07\n'
    )
    watch = _Watch(goal_id="g", outcome=(True, "reached"))
    watch.poses += [(i, 0.1 * i, 0.5) for i in range(11)]  # (0, 0.5) .. (1, 0.5)
    watch.footsteps.append(_step("left", 0.2, 0.5, 0.0))
    over = MissionReport(True, "reached", "one_box", "astar", "default", (4.5, 2.5))
    _fill(over, watch, world, passes_over_m=0.1)
    assert over.min_clearance_to == "crate"
    assert over.min_clearance_m == pytest.approx(1.0, abs=1e-9)  # from (1, 0.5) to x = 2
    every = MissionReport(True, "reached", "one_box", "astar", "default", (4.5, 2.5))
    _fill(every, watch, world)
    assert every.min_clearance_to == "cable" and every.min_clearance_m < 0.0
    # The sole at x = 0.2 ends 0.1 m ahead: 0.45 - 0.3 = 0.15 m from the cable, either way.
    assert over.min_feet_clearance_m == every.min_feet_clearance_m == pytest.approx(0.15, abs=1e-9)
    assert over.min_feet_clearance_to == "cable"


def test_the_time_stopped_counts_the_slow_intervals_between_goal_and_end() -> None:
    world = parse_world(WORLD)
    watch = _Watch(goal_id="g", outcome=(True, "reached"))
    # 0.1 s poses: walking at 0.5 m/s for 1 s, standing (1 mm sway) for 2 s, walking 1 s.
    t, x = 0, 0.0
    for speed, n in ((0.5, 10), (0.01, 20), (0.5, 10)):
        for _ in range(n):
            watch.poses.append((t, x, -2.0))
            t, x = t + 100_000_000, x + speed * 0.1
    watch.t_goal_ns, watch.t_end_ns = 0, t
    report = MissionReport(True, "reached", "one_box", "astar", "default", (4.5, 2.5))
    _fill(report, watch, world)
    assert report.stopped_s == pytest.approx(2.0, abs=1e-9)


def test_poses_after_the_end_do_not_count() -> None:
    """The watch collects a moment more of poses after the outcome; the figures stop at it."""
    world = parse_world(WORLD)
    watch = _Watch(goal_id="g", outcome=(True, "reached"))
    watch.poses += [(i * 100_000_000, 0.1 * i, -2.0) for i in range(21)]  # 0 .. 2 m
    watch.t_goal_ns, watch.t_end_ns = 0, 1_000_000_000  # reached at 1 s, at x = 1 m
    report = MissionReport(True, "reached", "one_box", "astar", "default", (1.0, -2.0))
    _fill(report, watch, world)
    assert report.walked_length_m == pytest.approx(1.0, abs=1e-9)
    assert report.final_distance_m == pytest.approx(0.0, abs=1e-9)
