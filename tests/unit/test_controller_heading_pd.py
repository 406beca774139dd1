"""The thesis controller (section 3.3) against equations 3.1-3.6 computed by hand."""

from __future__ import annotations

import math

import pytest

from services.controller.geometry import Pose, wrap_angle
from services.controller.heading_pd import HeadingPD, HeadingPDConfig, pd_terms


def test_first_step_diagonal_target_matches_equations() -> None:
    # Robot at the origin facing +x, waypoint at (1, 1): theta_d = pi/4 (3.1),
    # v = 0.4 (cos, sin)(pi/4) = (0.28284, 0.28284) (3.2, 3.3), e = pi/4 (3.4),
    # no previous error so de = 0 (3.5), omega = 2 * pi/4 = 1.5708 (3.6).
    t = pd_terms(
        Pose(0.0, 0.0, 0.0), (1.0, 1.0), v0_mps=0.4, kp=2.0, kd=0.5, e_prev=None, dt_s=0.05
    )
    assert t.theta_d == pytest.approx(0.785398, abs=1e-6)
    assert t.vx_map == pytest.approx(0.282843, abs=1e-6)
    assert t.vy_map == pytest.approx(0.282843, abs=1e-6)
    assert t.e_yaw == pytest.approx(0.785398, abs=1e-6)
    assert t.e_yaw_dot == 0.0
    assert t.omega == pytest.approx(1.570796, abs=1e-6)
    # Facing +x, the body frame is the map frame.
    assert (t.vx_body, t.vy_body) == pytest.approx((0.282843, 0.282843), abs=1e-6)


def test_derivative_term_and_body_frame_rotation() -> None:
    # Robot at (1, 2) facing north (pi/2), waypoint due west at (-2, 2): theta_d = pi,
    # e = pi - pi/2 = 1.570796; with e_prev = 0.5 and dt = 0.1 s, de = 10.70796 rad/s;
    # omega = 1.0 * 1.570796 + 0.1 * 10.70796 = 2.641593. The map velocity (-0.4, 0) is the
    # robot's left: body (0, +0.4).
    t = pd_terms(
        Pose(1.0, 2.0, math.pi / 2), (-2.0, 2.0), 0.4, kp=1.0, kd=0.1, e_prev=0.5, dt_s=0.1
    )
    assert t.theta_d == pytest.approx(math.pi, abs=1e-9)
    assert (t.vx_map, t.vy_map) == pytest.approx((-0.4, 0.0), abs=1e-9)
    assert t.e_yaw == pytest.approx(1.570796, abs=1e-6)
    assert t.e_yaw_dot == pytest.approx(10.707963, abs=1e-6)
    assert t.omega == pytest.approx(2.641593, abs=1e-6)
    assert (t.vx_body, t.vy_body) == pytest.approx((0.0, 0.4), abs=1e-9)


def test_yaw_error_is_wrapped_to_the_short_way_round() -> None:
    # Heading 3.0 rad, target direction -3.0 rad: raw error -6.0 wraps to 2 pi - 6 = 0.283185,
    # a small left turn, not a 6 rad right one.
    target = (math.cos(-3.0), math.sin(-3.0))
    t = pd_terms(Pose(0.0, 0.0, 3.0), target, 0.4, kp=1.0, kd=0.0, e_prev=None, dt_s=0.05)
    assert t.theta_d == pytest.approx(-3.0, abs=1e-9)
    assert t.e_yaw == pytest.approx(2 * math.pi - 6.0, abs=1e-9)
    assert t.omega == pytest.approx(0.283185, abs=1e-6)
    assert wrap_angle(math.pi) == pytest.approx(math.pi)  # (-pi, pi]: +pi stays
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)


def test_stateful_controller_takes_dt_from_pose_stamps() -> None:
    cfg = HeadingPDConfig(v0_mps=0.5, kp=1.2, kd=0.3, waypoint_radius_m=0.2)
    pd = HeadingPD(cfg)
    pd.reset([(0.0, 0.0), (0.0, 3.0)])
    first = pd.step(Pose(0.0, 0.0, 0.0), stamp_ns=1_000_000_000)
    # Waypoint 0 is under the robot, so it targets (0, 3): theta_d = pi/2, e = pi/2.
    assert pd.last_terms is not None and pd.last_terms.e_yaw == pytest.approx(math.pi / 2)
    assert first.twist.wz == pytest.approx(1.2 * math.pi / 2)
    assert first.waypoint_index == 1
    # 80 ms later the robot has turned 0.4 rad: e = pi/2 - 0.4, de = -0.4 / 0.08 = -5 rad/s.
    second = pd.step(Pose(0.0, 0.04, 0.4), stamp_ns=1_080_000_000)
    e2 = math.pi / 2 - 0.4
    assert pd.last_terms.e_yaw == pytest.approx(e2)
    assert pd.last_terms.e_yaw_dot == pytest.approx(-5.0)
    assert second.twist.wz == pytest.approx(1.2 * e2 + 0.3 * -5.0)
    # The walking velocity is v0 towards the waypoint, expressed in the turned body frame.
    assert math.hypot(second.twist.vx, second.twist.vy) == pytest.approx(0.5)
    assert second.twist.vx == pytest.approx(0.5 * math.cos(e2))
    assert second.twist.vy == pytest.approx(0.5 * math.sin(e2))
    # A repeated pose (same stamp) keeps the last derivative instead of dividing by zero.
    again = pd.step(Pose(0.0, 0.04, 0.4), stamp_ns=1_080_000_000)
    assert again.twist.wz == pytest.approx(second.twist.wz)


def test_waypoint_switch_at_radius_and_stop_at_goal() -> None:
    pd = HeadingPD(HeadingPDConfig(waypoint_radius_m=0.3, goal_radius_m=0.05))
    pd.reset([(0.0, 0.0), (2.0, 0.0), (2.0, 2.0)])
    assert pd.step(Pose(0.0, 0.0, 0.0), 0).waypoint_index == 1
    assert pd.step(Pose(1.6, 0.0, 0.0), 50_000_000).waypoint_index == 1  # 0.4 m away: keep
    out = pd.step(Pose(1.75, 0.0, 0.0), 100_000_000)  # 0.25 m away: next waypoint
    assert out.waypoint_index == 2
    assert pd.last_terms is not None
    assert pd.last_terms.theta_d == pytest.approx(math.atan2(2.0, 0.25))
    stop = pd.step(Pose(2.0, 1.97, 0.0), 150_000_000)
    assert stop.at_end and stop.twist.is_zero


def test_final_turn_to_goal_heading_uses_the_pd_law() -> None:
    pd = HeadingPD(HeadingPDConfig(kp=1.5, kd=0.0, goal_radius_m=0.05))
    pd.reset([(0.0, 0.0), (1.0, 0.0)], goal_yaw_rad=1.0)
    out = pd.step(Pose(1.0, 0.01, 0.2), 0)
    assert out.at_end
    assert (out.twist.vx, out.twist.vy) == (0.0, 0.0)
    assert out.twist.wz == pytest.approx(1.5 * 0.8)
    assert out.heading_error_rad == pytest.approx(0.8)


def test_bad_gains_are_refused_with_the_field_named() -> None:
    with pytest.raises(ValueError, match="v0_mps"):
        HeadingPDConfig(v0_mps=0.0)
