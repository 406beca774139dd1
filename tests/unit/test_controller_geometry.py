"""Controller geometry: exact twist integration, frames, and path projection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.controller.geometry import (
    PathError,
    Polyline,
    Pose,
    Twist,
    body_to_map,
    integrate_twist,
    map_to_body,
)


def test_straight_twist_moves_along_the_rotated_body_axes() -> None:
    # Facing north, 0.5 m/s forward and 0.2 m/s left for 2 s: 1 m north, 0.4 m west.
    p = integrate_twist(Pose(1.0, 1.0, math.pi / 2), Twist(0.5, 0.2, 0.0), 2.0)[0]
    assert p == pytest.approx([0.6, 2.0, math.pi / 2])


def test_turning_twist_follows_a_circle() -> None:
    # v = 1 m/s, w = 1 rad/s: a circle of radius 1 m about (0, 1); a quarter turn in pi/2 s
    # ends at (1, 1) facing north, half a turn at (0, 2) facing west.
    p = integrate_twist(Pose(0.0, 0.0, 0.0), Twist(1.0, 0.0, 1.0), [math.pi / 2, math.pi])
    assert p[0] == pytest.approx([1.0, 1.0, math.pi / 2])
    assert p[1] == pytest.approx([0.0, 2.0, math.pi], abs=1e-12)
    # Matches fine Euler integration of the same motion with a sideways component.
    t = Twist(0.3, -0.2, 0.7)
    pose = np.array([0.5, -0.5, 0.3])
    dt = 1e-4
    for _ in range(int(1.5 / dt)):
        vx, vy = body_to_map(t.vx, t.vy, pose[2] + 0.5 * t.wz * dt)
        pose += [vx * dt, vy * dt, t.wz * dt]
    assert integrate_twist(Pose(0.5, -0.5, 0.3), t, 1.5)[0] == pytest.approx(pose, abs=1e-6)


def test_frame_rotations_are_inverse() -> None:
    vx, vy = map_to_body(0.3, -0.4, 2.0)
    assert body_to_map(vx, vy, 2.0) == pytest.approx((0.3, -0.4))
    assert map_to_body(0.0, 1.0, math.pi / 2) == pytest.approx((1.0, 0.0))


def test_projection_signs_cross_track_left_positive() -> None:
    line = Polyline([(0.0, 0.0), (4.0, 0.0), (4.0, 4.0)])
    left = line.project(2.0, 0.3)
    assert left.s_m == pytest.approx(2.0) and left.cross_track_m == pytest.approx(0.3)
    right = line.project(4.2, 1.0)
    assert right.s_m == pytest.approx(5.0) and right.cross_track_m == pytest.approx(-0.2)
    assert line.length_m == pytest.approx(8.0)
    assert line.point_at(6.0) == pytest.approx((4.0, 2.0))


def test_projection_window_keeps_to_the_current_leg() -> None:
    # A hairpin whose two legs are 0.4 m apart: near the first leg's middle, a global search
    # and a windowed one from the start agree; from far along the return leg the window keeps
    # the return leg although the first leg is just as close.
    hairpin = Polyline([(0.0, 0.0), (5.0, 0.0), (5.0, 0.4), (0.0, 0.4)])
    p = hairpin.project(2.5, 0.21, s_hint_m=8.0, window_m=1.0)
    assert p.segment == 2 and p.s_m == pytest.approx(7.9)
    q = hairpin.project(2.5, 0.19, s_hint_m=2.4, window_m=1.0)
    assert q.segment == 0


def test_duplicate_waypoints_are_merged_and_bad_ones_refused() -> None:
    line = Polyline([(0.0, 0.0), (0.0, 0.0), (1.0, 0.0)])
    assert line.n_points == 2
    with pytest.raises(PathError, match="shape"):
        Polyline(np.zeros((3, 3)))
    with pytest.raises(PathError, match="NaN"):
        Polyline([(0.0, 0.0), (math.nan, 1.0)])
