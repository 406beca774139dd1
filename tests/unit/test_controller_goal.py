"""Goal reached with tolerances and hysteresis; blocked when progress stops."""

from __future__ import annotations

import math

import pytest

from services.controller.follower import Follower, FollowerConfig
from services.controller.geometry import Polyline, Pose, Twist, integrate_twist
from services.controller.goal import GoalChecker, GoalConfig, ProgressMonitor


def test_reached_has_hysteresis() -> None:
    g = GoalChecker(0.25, 0.25, GoalConfig(hysteresis_m=0.1))
    assert not g.update(0.30, None, tracker_at_end=True)
    assert not g.update(0.20, None, tracker_at_end=False)  # still approaching
    assert g.update(0.20, None, tracker_at_end=True)
    assert g.update(0.33, None, tracker_at_end=False)  # sway inside the band: still reached
    assert not g.update(0.36, None, tracker_at_end=False)  # pushed away: follow again
    assert not g.update(0.24, None, tracker_at_end=False)


def test_yaw_tolerance_when_the_goal_has_a_heading() -> None:
    g = GoalChecker(0.25, 0.25, GoalConfig(hysteresis_rad=0.1))
    assert not g.update(0.01, 0.4, tracker_at_end=True)
    assert g.update(0.01, -0.2, tracker_at_end=True)
    assert g.update(0.01, 0.3, tracker_at_end=True)
    assert not g.update(0.01, 0.36, tracker_at_end=True)


def test_stalled_inside_the_tolerance_counts_as_reached() -> None:
    g = GoalChecker(0.25, 0.25, GoalConfig(stalled_reached_s=2.0))
    assert not g.update(0.2, None, tracker_at_end=False, stalled_s=1.0)
    assert g.update(0.2, None, tracker_at_end=False, stalled_s=2.5)


def test_progress_monitor_reports_blocked_after_the_configured_time() -> None:
    m = ProgressMonitor(blocked_after_s=3.0, min_progress_m=0.1)
    s = 1_000_000_000
    assert not m.update(0.0, 0)
    assert not m.update(0.05, 2 * s)  # too little to count
    assert not m.update(0.15, int(2.5 * s))  # progress: the timer restarts
    assert not m.update(0.2, int(5.4 * s))
    assert m.update(0.2, int(5.5 * s))
    assert m.stalled_s(int(5.5 * s)) == pytest.approx(3.0)


def test_follower_reports_blocked_then_recovers_on_a_new_path() -> None:
    f = Follower(FollowerConfig(goal=GoalConfig(blocked_after_s=2.0)))
    f.set_path([(0.0, 0.0), (5.0, 0.0)], 0, "g1")
    states = []
    for k in range(60):  # the robot does not move at all (held by something)
        now = k * 50_000_000
        states.append(f.step(Pose(0.0, 0.0, 0.0), now, now).state)
    assert states[0] == "following"
    assert states[-1] == "blocked"
    assert states.index("blocked") == pytest.approx(40, abs=1)  # 2 s of 50 ms ticks
    f.set_path([(0.0, 0.0), (0.0, 5.0)], 60 * 50_000_000, "g1")
    now = 61 * 50_000_000
    assert f.step(Pose(0.0, 0.0, 0.0), now, now).state == "following"


def test_follower_holds_still_once_reached() -> None:
    f = Follower(FollowerConfig(controller="pursuit"))
    f.set_path([(0.0, 0.0), (2.0, 0.0)], 0, "g")
    pose, poly = Pose(0.0, 0.0, 0.0), Polyline([(0.0, 0.0), (2.0, 0.0)])
    d = None
    for k in range(400):
        now = k * 50_000_000
        d = f.step(pose, now, now)
        if d.state == "reached":
            break
        pose = Pose(*integrate_twist(pose, d.twist, 0.05)[0])
    assert d is not None and d.state == "reached"
    assert math.hypot(pose.x - 2.0, pose.y) < 0.1
    assert abs(poly.project(pose.x, pose.y).cross_track_m) < 0.01
    # Small sway at the goal keeps it reached and the command at rest.
    for j in range(20):
        now = (k + 1 + j) * 50_000_000
        sway = Pose(pose.x + 0.1 * math.sin(j), pose.y + 0.05, pose.yaw)
        d = f.step(sway, now, now)
        assert d.state == "reached"
    assert d.twist == Twist()
