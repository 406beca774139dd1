"""Both trackers drive a kinematic Digit to the goal on straight, L-shaped and zig-zag paths.

The model is a holonomic walker: the body velocity follows the command with a first-order lag
(tau 0.15 s, like a gait settling into a new speed), and the pose integrates the body twist
exactly over each 50 ms control period. Cross-track error is measured against the path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from services.controller.follower import Follower, FollowerConfig
from services.controller.geometry import Polyline, Pose, Twist, integrate_twist, wrap_angle
from services.controller.heading_pd import HeadingPDConfig

PERIOD_S = 0.05
PATHS = {
    "straight": [(0.0, 0.0), (6.0, 0.0)],
    "L": [(0.0, 0.0), (4.0, 0.0), (4.0, 4.0)],
    "zigzag": [(0.0, 0.0), (2.0, 1.0), (4.0, -1.0), (6.0, 1.0), (8.0, -1.0)],
}


@dataclass
class Run:
    state: str
    time_s: float
    mean_ct_m: float
    max_ct_m: float
    pose: Pose


def drive(
    follower: Follower,
    waypoints: list[tuple[float, float]],
    start: Pose,
    goal_yaw: float | None = None,
    tau_s: float = 0.15,
    limit_s: float = 120.0,
) -> Run:
    follower.set_path(waypoints, 0, "g", goal_yaw)
    poly = Polyline(waypoints)
    pose, vel = start, Twist()
    errors: list[float] = []
    alpha = 1.0 - math.exp(-PERIOD_S / tau_s)
    state = "following"
    k = 0
    for k in range(int(limit_s / PERIOD_S)):
        now = k * 50_000_000
        d = follower.step(pose, now, now)
        state = d.state
        if state == "reached":
            break
        vel = Twist(*(v + alpha * (c - v) for v, c in zip(vel, d.twist, strict=True)))
        pose = Pose(*integrate_twist(pose, vel, PERIOD_S)[0])
        errors.append(abs(poly.project(pose.x, pose.y).cross_track_m))
    return Run(state, k * PERIOD_S, float(np.mean(errors)), float(np.max(errors)), pose)


@pytest.mark.parametrize("shape", sorted(PATHS))
@pytest.mark.parametrize("controller", ["heading_pd", "pursuit"])
def test_controller_reaches_the_goal(controller: str, shape: str) -> None:
    wps = PATHS[shape]
    run = drive(Follower(FollowerConfig(controller=controller)), wps, Pose(0.0, 0.0, 0.0))  # type: ignore[arg-type]
    assert run.state == "reached", f"{controller} on {shape}: {run}"
    gx, gy = wps[-1]
    assert math.hypot(run.pose.x - gx, run.pose.y - gy) <= 0.25
    # The thesis controller cuts corners by up to its switching radius; pursuit stays close.
    bound = 0.30 if controller == "heading_pd" else 0.15
    assert run.max_ct_m < bound, f"{controller} on {shape}: max cross-track {run.max_ct_m:.3f} m"
    if controller == "pursuit":
        assert run.mean_ct_m <= 0.05, f"pursuit on {shape}: mean cross-track {run.mean_ct_m:.3f} m"


@pytest.mark.parametrize("shape", ["L", "zigzag"])
def test_pursuit_tracks_better_than_the_thesis_controller(shape: str) -> None:
    pd = drive(Follower(FollowerConfig(controller="heading_pd")), PATHS[shape], Pose(0, 0, 0))
    pp = drive(Follower(FollowerConfig(controller="pursuit")), PATHS[shape], Pose(0, 0, 0))
    assert pp.mean_ct_m < pd.mean_ct_m
    assert pp.max_ct_m < pd.max_ct_m


@pytest.mark.parametrize("controller", ["heading_pd", "pursuit"])
def test_final_heading_is_reached_within_tolerance(controller: str) -> None:
    f = Follower(FollowerConfig(controller=controller))  # type: ignore[arg-type]
    run = drive(f, PATHS["L"], Pose(0.0, 0.0, 0.0), goal_yaw=-2.0)
    assert run.state == "reached"
    assert abs(wrap_angle(run.pose.yaw + 2.0)) <= 0.25


@pytest.mark.parametrize("controller", ["heading_pd", "pursuit"])
def test_start_facing_away_from_the_path(controller: str) -> None:
    # Starting off the path and facing backwards still ends at the goal.
    f = Follower(FollowerConfig(controller=controller))  # type: ignore[arg-type]
    run = drive(f, PATHS["straight"], Pose(0.1, 0.15, math.pi))
    assert run.state == "reached"
    assert math.hypot(run.pose.x - 6.0, run.pose.y) <= 0.25


def test_thesis_controller_walks_at_constant_speed_v0() -> None:
    f = Follower(FollowerConfig(controller="heading_pd", heading_pd=HeadingPDConfig(v0_mps=0.3)))
    run = drive(f, PATHS["straight"], Pose(0.0, 0.0, 0.0), tau_s=1e-6)
    # 6 m at 0.3 m/s is 20 s (less the 0.05 m stop radius and the first accelerating ticks).
    assert 19.0 <= run.time_s <= 21.5


@pytest.mark.parametrize("controller", ["heading_pd", "pursuit"])
def test_single_waypoint_path_walks_to_the_point(controller: str) -> None:
    f = Follower(FollowerConfig(controller=controller))  # type: ignore[arg-type]
    run = drive(f, [(2.0, -1.0)], Pose(0.0, 0.0, 0.5))
    assert run.state == "reached"
    assert math.hypot(run.pose.x - 2.0, run.pose.y + 1.0) <= 0.25


@pytest.mark.parametrize("controller", ["heading_pd", "pursuit"])
def test_dense_staircase_path_like_raw_grid_cells(controller: str) -> None:
    # An 8-connected cell chain (5 cm cells) approximating a 30 degree line: many tiny steps.
    cells = [(k * 0.05, (k // 2) * 0.05) for k in range(120)]
    run = drive(Follower(FollowerConfig(controller=controller)), cells, Pose(0.0, 0.0, 0.0))  # type: ignore[arg-type]
    assert run.state == "reached"
    assert run.max_ct_m < 0.1
