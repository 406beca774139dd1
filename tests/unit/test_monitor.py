"""The collision monitor's core: scans to points, stop / slowdown zones, approach by time to
collision against a brute-force forward simulation, and gating that never speeds up."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from proto.arrays import Array
from proto.messages import LaserScan
from proto.robot import Mount, RobotSpec
from services.monitor.core import (
    MonitorConfig,
    MonitorConfigError,
    ScanPoints,
    approach_scale,
    check_command,
    gate_latest,
    ranges_to_points,
    scan_points,
    stop_length,
)
from sim.core import SimConfig, Simulator
from sim.world import load_world

SPEC = RobotSpec()
CFG = MonitorConfig()
R = SPEC.footprint_radius_m
STOP_REACH = R + CFG.stop_margin_m
SLOW_REACH = R + CFG.slowdown_margin_m


def pts(*xy: tuple[float, float]) -> npt.NDArray[np.float64]:
    return np.array(xy, dtype=np.float64).reshape(-1, 2)


def brute_force_contact(
    q: tuple[float, float], vx: float, vy: float, wz: float, horizon_s: float, dt: float = 1e-4
) -> float:
    """First time the centre comes within R of q, by integrating the body twist in the frame of
    the check (heading wz·t, trapezoid rule) at fine time steps; inf when not within the horizon."""
    t = np.arange(0.0, horizon_s, dt)
    th = wz * t
    wx = vx * np.cos(th) - vy * np.sin(th)
    wy = vx * np.sin(th) + vy * np.cos(th)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (wx[1:] + wx[:-1]) * dt)])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (wy[1:] + wy[:-1]) * dt)])
    inside = np.flatnonzero(np.hypot(x - q[0], y - q[1]) <= R)
    return float(t[inside[0]]) if len(inside) else math.inf


# ------------------------------------------------------------------------------ scans
def test_scan_ranges_follow_rep_117_and_bad_values_are_counted_not_fatal() -> None:
    mount = SPEC.mounts.lidar
    ranges = [1.0, math.nan, math.inf, -math.inf, 0.05, 20.0, 25.0, 2.0]
    n = len(ranges)
    inc = 2 * math.pi / n
    out = ranges_to_points(ranges, -math.pi, inc, 0.1, 20.0, mount)
    assert out.invalid == 3  # NaN, -inf, below range_min
    assert out.no_return == 3  # +inf, at range_max, beyond it
    assert out.points.shape == (2, 2)
    a0, a7 = -math.pi, -math.pi + 7 * inc
    expect = [
        [mount.x_m + 1.0 * math.cos(a0), mount.y_m + 1.0 * math.sin(a0)],
        [mount.x_m + 2.0 * math.cos(a7), mount.y_m + 2.0 * math.sin(a7)],
    ]
    np.testing.assert_allclose(out.points, expect, atol=1e-12)
    assert np.isfinite(out.points).all()


def test_scan_points_apply_the_mount_offset() -> None:
    mount = Mount(x_m=0.1, y_m=-0.05, z_m=0.5)
    scan = LaserScan(
        angle_min_rad=0.0,
        angle_increment_rad=math.pi / 2,
        range_min_m=0.1,
        range_max_m=20.0,
        ranges=Array.from_numpy(np.array([1.0, 2.0, math.nan, math.inf], np.float32), "<f4"),
    )
    out = scan_points(scan, mount)
    np.testing.assert_allclose(out.points, [[1.1, -0.05], [0.1, 1.95]], atol=1e-6)
    assert (out.invalid, out.no_return) == (1, 1)


def test_an_all_invalid_scan_gives_no_points_and_passes_the_command() -> None:
    out = ranges_to_points([math.nan] * 5 + [math.inf] * 5, 0.0, 0.1, 0.1, 20.0, SPEC.mounts.lidar)
    assert out.points.shape == (0, 2)
    assert (out.invalid, out.no_return) == (5, 5)
    c = check_command(out.points, 0.5, 0.1, 0.2, 0.3, SPEC, CFG)
    assert (c.vx, c.vy, c.wz, c.action) == (0.5, 0.1, 0.2, "none")


# ------------------------------------------------------------------------------ zones
def test_empty_scan_passes_the_command_through() -> None:
    c = check_command(np.zeros((0, 2)), 0.7, -0.2, 0.4, 0.4, SPEC, CFG)
    assert (c.vx, c.vy, c.wz, c.scale, c.action) == (0.7, -0.2, 0.4, 1.0, "none")
    assert math.isinf(c.time_to_collision_s) and math.isinf(c.clearance_m)
    assert math.isnan(c.nearest_x)


def test_a_point_in_the_stop_zone_stops_the_robot() -> None:
    d_stop = 0.4
    length = stop_length(0.5, d_stop, SPEC)
    assert length == d_stop  # the walker's stop is longer than the braking distance here
    # Ahead, within the stop reach of the path's end.
    c = check_command(pts((length + STOP_REACH - 0.02, 0.0)), 0.5, 0.0, 0.0, d_stop, SPEC, CFG)
    assert (c.vx, c.vy, c.wz, c.action) == (0.0, 0.0, 0.0, "stop")
    # Beside the path, ahead of the centre.
    c = check_command(pts((0.2, STOP_REACH - 0.01)), 0.5, 0.0, 0.0, d_stop, SPEC, CFG)
    assert c.action == "stop"
    # Sideways walking: the zone turns with the command.
    c = check_command(pts((0.0, 0.5)), 0.0, 0.3, 0.0, d_stop, SPEC, CFG)
    assert c.action == "stop"


def test_the_stop_zone_follows_the_arc_of_a_turning_command() -> None:
    """Turning left on a 0.5 m radius: a point near where the centre comes to rest on the arc
    stops the robot, though it is outside the zone of the straight command; turning right
    passes it by."""
    v, wz, d_stop = 0.5, 1.0, 0.4
    th = d_stop * wz / v  # turned over the stopping length
    end = (0.5 * math.sin(th), 0.5 - 0.5 * math.cos(th))
    q = (end[0] + 0.25 * math.cos(th), end[1] + 0.25 * math.sin(th))
    assert check_command(pts(q), v, 0.0, wz, d_stop, SPEC, CFG).action == "stop"
    assert check_command(pts(q), v, 0.0, 0.0, d_stop, SPEC, CFG).action != "stop"
    assert check_command(pts(q), v, 0.0, -wz, d_stop, SPEC, CFG).action == "none"


def test_the_stop_zone_keeps_the_margin_at_rest() -> None:
    """A point just beyond R + stop margin of where the walker comes to rest does not stop it."""
    d_stop = 0.4
    c = check_command(pts((d_stop + STOP_REACH + 0.01, 0.0)), 0.5, 0.0, 0.0, d_stop, SPEC, CFG)
    assert c.action != "stop"
    assert c.scale > 0.0


def test_the_stop_length_grows_with_a_command_faster_than_the_gait() -> None:
    v = 1.0
    braking = v * v / (2 * SPEC.max_accel_mps2)
    assert stop_length(v, 0.1, SPEC) == braking
    c = check_command(pts((braking + STOP_REACH - 0.02, 0.0)), v, 0.0, 0.0, 0.1, SPEC, CFG)
    assert c.action == "stop"


def test_a_point_behind_a_forward_moving_robot_does_not_stop_it() -> None:
    # Within the stop reach, even touching the body, but the robot walks away from it.
    for x in (-(STOP_REACH - 0.02), -(R - 0.05)):
        c = check_command(pts((x, 0.0), (x, 0.05)), 0.6, 0.0, 0.0, 0.5, SPEC, CFG)
        assert (c.vx, c.vy, c.wz, c.action) == (0.6, 0.0, 0.0, "none")
        assert math.isinf(c.time_to_collision_s)
    # Walking backwards towards it stops.
    c = check_command(pts((-(STOP_REACH - 0.02), 0.0)), -0.3, 0.0, 0.0, 0.3, SPEC, CFG)
    assert c.action == "stop"


def test_a_turn_in_place_is_never_gated() -> None:
    c = check_command(pts((0.2, 0.0), (0.0, -0.26)), 0.0, 0.0, 0.8, 0.3, SPEC, CFG)
    assert (c.vx, c.vy, c.wz, c.action) == (0.0, 0.0, 0.8, "none")


def test_a_zero_command_passes_as_zero() -> None:
    c = check_command(pts((0.1, 0.0), (0.3, 0.0)), 0.0, 0.0, 0.0, 0.5, SPEC, CFG)
    assert (c.vx, c.vy, c.wz) == (0.0, 0.0, 0.0)


def test_slowdown_scales_the_command_by_the_factor() -> None:
    d_stop = 0.3
    # Beside the path within the slowdown reach, outside the stop reach, never touched.
    y = 0.5 * (STOP_REACH + SLOW_REACH)
    c = check_command(pts((0.2, y)), 0.6, 0.1, 0.2, d_stop, SPEC, CFG)
    assert c.action == "slowdown"
    f = CFG.slowdown_factor
    assert (c.vx, c.vy, c.wz, c.scale) == pytest.approx((0.6 * f, 0.1 * f, 0.2 * f, f))
    cfg = MonitorConfig(slowdown_factor=0.25)
    c = check_command(pts((0.2, y)), 0.6, 0.0, 0.0, d_stop, SPEC, cfg)
    assert c.action == "slowdown"
    assert c.vx == pytest.approx(0.15)


def test_the_nearest_point_and_its_clearance_are_reported() -> None:
    c = check_command(pts((3.0, 0.0), (-0.5, 0.5), (0.0, 2.0)), 0.5, 0.0, 0.0, 0.2, SPEC, CFG)
    assert (c.nearest_x, c.nearest_y) == (-0.5, 0.5)
    assert c.clearance_m == pytest.approx(math.hypot(0.5, 0.5) - R)


# ------------------------------------------------------------------------------ approach
@pytest.mark.parametrize(
    ("q", "v"),
    [
        ((2.0, 0.0), (0.5, 0.0)),
        ((3.0, 0.2), (0.8, 0.0)),
        ((1.5, -0.9), (0.6, -0.3)),
        ((-2.0, 0.1), (-0.4, 0.0)),
        ((0.3, 2.5), (0.1, 0.9)),
    ],
)
def test_straight_line_time_to_collision_is_the_quadratic_root(
    q: tuple[float, float], v: tuple[float, float]
) -> None:
    (qx, qy), (vx, vy) = q, v
    qv, v2, q2 = qx * vx + qy * vy, vx * vx + vy * vy, qx * qx + qy * qy
    closed = (qv - math.sqrt(qv * qv - v2 * (q2 - R * R))) / v2
    c = check_command(pts(q), vx, vy, 0.0, 0.0, SPEC, CFG)
    assert c.time_to_collision_s == pytest.approx(closed, rel=1e-12)
    brute = brute_force_contact(q, vx, vy, 0.0, closed + 1.0)
    assert abs(brute - closed) <= 2e-4


def trajectory_point(
    vx: float, vy: float, wz: float, t_s: float, dt: float = 1e-4
) -> tuple[float, float]:
    """Where the centre is after t_s at the command, by the same fine integration."""
    n = round(t_s / dt)
    t = np.arange(n + 1) * dt
    th = wz * t
    wx = vx * np.cos(th) - vy * np.sin(th)
    wy = vx * np.sin(th) + vy * np.cos(th)
    return float(np.trapezoid(wx, t)), float(np.trapezoid(wy, t))


@pytest.mark.parametrize(
    ("cmd", "t_s", "offset"),
    [
        ((0.5, 0.0, 0.4), 2.0, (0.0, 0.2)),
        ((0.6, 0.0, -0.5), 3.0, (0.1, -0.1)),
        ((0.4, 0.2, 0.8), 1.5, (-0.15, 0.1)),
        ((0.3, 0.0, 0.6), 8.0, (0.0, 0.0)),  # most of a turn: the point is behind the start
        ((1.0, 0.0, 1e-3), 2.0, (0.0, 0.05)),  # nearly straight
        ((-0.4, 0.1, 0.3), 2.5, (0.2, 0.0)),  # backwards on an arc
    ],
)
def test_arc_time_to_collision_matches_the_forward_simulation(
    cmd: tuple[float, float, float], t_s: float, offset: tuple[float, float]
) -> None:
    """A point near where the command takes the centre after t_s: the closed-form contact time
    equals the first contact of a brute-force forward simulation at 0.1 ms steps."""
    vx, vy, wz = cmd
    px, py = trajectory_point(vx, vy, wz, t_s)
    q = (px + offset[0], py + offset[1])
    c = check_command(pts(q), vx, vy, wz, 0.0, SPEC, CFG)
    brute = brute_force_contact(q, vx, vy, wz, t_s + 0.5)
    assert 0.0 < brute <= t_s
    assert abs(c.time_to_collision_s - brute) <= 5e-4


def test_an_arc_that_misses_the_point_has_no_collision() -> None:
    # Turning left on a 1 m radius: a point 0.6 m right of the start is never within R.
    q = (0.0, -0.6)
    c = check_command(pts(q), 0.5, 0.0, 0.5, 0.0, SPEC, CFG)
    assert math.isinf(c.time_to_collision_s)
    assert math.isinf(brute_force_contact(q, 0.5, 0.0, 0.5, 2 * math.pi / 0.5))


def test_approach_scales_so_the_walker_can_stop_before_the_time_runs_out() -> None:
    d_stop, v = 0.3, 0.8
    # Beyond the slowdown zone (L = 0.32 m, the braking distance at 0.8 m/s), reached within
    # T_b and the stop.
    q = (1.2, 0.0)
    c = check_command(pts(q), v, 0.0, 0.0, d_stop, SPEC, CFG)
    assert c.action == "approach"
    s_c = q[0] - R
    assert c.time_to_collision_s == pytest.approx(s_c / v)
    v_g = c.vx
    assert 0.0 < v_g < v
    # The gated speed walks on for T_b and then stops exactly in time.
    t_b = CFG.time_before_collision_s
    need = v_g * t_b + max(d_stop, v_g * v_g / (2 * SPEC.max_accel_mps2))
    assert need == pytest.approx(s_c)
    # Time to collision at the gated command = T_b + the stop's distance at that speed.
    assert s_c / v_g >= t_b + d_stop / v_g - 1e-9


def test_approach_scale_formula() -> None:
    t_b = 1.0
    assert approach_scale(0.5, math.inf, 0.3, SPEC, t_b) == 1.0
    assert approach_scale(0.0, 1.0, 0.3, SPEC, t_b) == 1.0
    assert approach_scale(0.5, 0.5, 0.3, SPEC, t_b) == 0.0  # 0.25 m left, the stop needs 0.3
    # s_c = 1 m: 0.8 m/s would leave the walker's 0.2 m, but braking from 0.8 m/s at 1 m/s²
    # takes 0.32 m, so the braking term decides: k² / 2 + k = 1.
    k = approach_scale(1.0, 1.0, 0.2, SPEC, t_b)
    assert k == pytest.approx(math.sqrt(3.0) - 1.0)
    v_g = k * 1.0
    assert v_g * t_b + max(0.2, v_g * v_g / (2 * SPEC.max_accel_mps2)) <= 1.0 + 1e-12


# ------------------------------------------------------------------------------ properties
coord = st.floats(-4.0, 4.0, allow_nan=False)
points_st = st.lists(st.tuples(coord, coord), min_size=0, max_size=40)


@settings(max_examples=400, deadline=None)
@given(
    points=points_st,
    vx=st.floats(-0.5, 1.0),
    vy=st.floats(-0.3, 0.3),
    wz=st.one_of(st.just(0.0), st.floats(-0.8, 0.8)),
    d_stop=st.floats(0.0, 0.8),
)
def test_gating_never_speeds_up_nor_turns_the_command(
    points: list[tuple[float, float]], vx: float, vy: float, wz: float, d_stop: float
) -> None:
    c = check_command(pts(*points), vx, vy, wz, d_stop, SPEC, CFG)
    for g, u in ((c.vx, vx), (c.vy, vy), (c.wz, wz)):
        assert abs(g) <= abs(u)
        assert g * u >= 0.0
        if u == 0.0:
            assert g == 0.0
    assert 0.0 <= c.scale <= 1.0
    assert (c.vx, c.vy, c.wz) == (vx * c.scale, vy * c.scale, wz * c.scale)
    assert (c.action == "none") == (c.scale == 1.0)
    if c.action == "approach" and c.scale > 0.0:
        # The gated command keeps T_b and the stop before the first contact.
        speed = math.hypot(vx, vy)
        s_c = speed * c.time_to_collision_s
        v_g = c.scale * speed
        need = v_g * CFG.time_before_collision_s + max(
            d_stop, v_g * v_g / (2 * SPEC.max_accel_mps2)
        )
        assert need <= s_c + 1e-9


@settings(max_examples=200, deadline=None)
@given(points=points_st, vx=st.floats(-0.5, 1.0), wz=st.floats(-0.8, 0.8))
def test_a_point_inside_the_stop_reach_that_the_motion_nears_always_stops(
    points: list[tuple[float, float]], vx: float, wz: float
) -> None:
    """Adding a point just ahead of the centre along the command stops any moving command."""
    assume(abs(vx) >= 1e-3)
    ahead = (math.copysign(STOP_REACH - 0.01, vx), 0.0)
    c = check_command(pts(*points, ahead), vx, 0.0, wz, 0.2, SPEC, CFG)
    assert (c.vx, c.vy, c.wz) == (0.0, 0.0, 0.0)


def test_bad_settings_are_refused() -> None:
    with pytest.raises(MonitorConfigError):
        MonitorConfig(slowdown_factor=1.5)
    with pytest.raises(MonitorConfigError):
        MonitorConfig(slowdown_factor=0.0)
    with pytest.raises(MonitorConfigError):
        MonitorConfig(stop_margin_m=0.3, slowdown_margin_m=0.2)
    with pytest.raises(MonitorConfigError):
        MonitorConfig(time_before_collision_s=0.0)
    with pytest.raises(MonitorConfigError):
        MonitorConfig(max_invalid_fraction=0.0)
    with pytest.raises(ValueError):
        check_command(pts((1.0, 0.0)), math.nan, 0.0, 0.0, 0.2, SPEC, CFG)


@settings(max_examples=80, deadline=None)
@given(
    qx=coord,
    qy=coord,
    vx=st.floats(-0.5, 1.0),
    vy=st.floats(-0.3, 0.3),
    wz=st.one_of(st.just(0.0), st.floats(-0.8, 0.8)),
)
def test_time_to_collision_is_the_first_contact_of_the_integrated_path(
    qx: float, qy: float, vx: float, vy: float, wz: float
) -> None:
    """For a point outside the body, the integrated path is exactly R from it at the reported
    time and nowhere nearer than R before (nor within the horizon when none is reported)."""
    assume(math.hypot(qx, qy) > R + 0.01 and math.hypot(vx, vy) > 0.01)
    horizon, dt = 6.0, 1e-3
    t_c = check_command(pts((qx, qy)), vx, vy, wz, 0.0, SPEC, CFG).time_to_collision_s
    t = np.arange(0.0, min(t_c, horizon), dt)
    th = wz * t
    wx = vx * np.cos(th) - vy * np.sin(th)
    wy = vx * np.sin(th) + vy * np.cos(th)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (wx[1:] + wx[:-1]) * dt)])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (wy[1:] + wy[:-1]) * dt)])
    assert (np.hypot(x - qx, y - qy) >= R - 1e-6).all()
    if t_c <= horizon:
        px, py = trajectory_point(vx, vy, wz, t_c, dt=t_c / max(1, round(t_c / 1e-4)))
        assert math.hypot(px - qx, py - qy) == pytest.approx(R, abs=1e-6)


# ------------------------------------------------------------------------------ freshness
NS = 1_000_000_000


def scan_of(*xy: tuple[float, float], invalid: int = 0, no_return: int = 0) -> ScanPoints:
    return ScanPoints(pts(*xy), invalid=invalid, no_return=no_return)


FAR = scan_of((3.0, 0.0), invalid=1, no_return=5)


@pytest.mark.parametrize(
    ("scan", "scan_ns", "d_stop", "walker_ns", "reason"),
    [
        (None, 0, 0.3, 10 * NS, "no scan yet"),
        (FAR, 9 * NS, 0.3, 10 * NS, "scan 1.00 s old"),
        (FAR, 11 * NS, 0.3, 10 * NS, "scan stamped 1.00 s ahead of the clock"),
        (FAR, 10 * NS, None, 0, "no walker state yet"),
        (FAR, 10 * NS, 0.3, 9 * NS, "walker state 1.00 s old"),
        (
            scan_of((3.0, 0.0), invalid=4),
            10 * NS,
            0.3,
            10 * NS,
            "scan blind: 4 of its beams invalid",
        ),
    ],
)
def test_missing_stale_or_blind_inputs_stop_the_robot(
    scan: ScanPoints | None,
    scan_ns: int,
    d_stop: float | None,
    walker_ns: int,
    reason: str,
) -> None:
    c = gate_latest(scan, scan_ns, d_stop, walker_ns, 10 * NS, 0.5, 0.1, 0.2, SPEC, CFG)
    assert (c.vx, c.vy, c.wz, c.action, c.scale, c.reason) == (0.0, 0.0, 0.0, "stop", 0.0, reason)


def test_fresh_inputs_are_checked() -> None:
    now = 10 * NS
    fresh = now - int(0.9 * CFG.max_scan_age_s * NS)
    sc = scan_of((1.2, 0.0), (0.0, 3.0), invalid=1, no_return=2)  # a quarter invalid: seen
    c = gate_latest(sc, fresh, 0.3, now, now, 0.8, 0.0, 0.0, SPEC, CFG)
    assert c == check_command(sc.points, 0.8, 0.0, 0.0, 0.3, SPEC, CFG)
    assert c.reason == ""
    # Open space all round: no returns, nothing in the way.
    c = gate_latest(scan_of(no_return=360), now, 0.3, now, now, 0.8, 0.0, 0.3, SPEC, CFG)
    assert (c.vx, c.vy, c.wz, c.action) == (0.8, 0.0, 0.3, "none")


# ------------------------------------------------------------------------------ the simulator
def test_a_simulated_scan_lands_on_the_world_and_stops_the_robot_before_a_pole() -> None:
    """The simulator's scan (default 2-D lidar), turned into `base` points with the robot's
    mount, lies on the forest's true obstacle surfaces; walking at the nearest pole stops."""
    world = load_world("forest")
    c = SimConfig()
    x0, y0, yaw = 15.0, 15.0, 2.0
    sim = Simulator(world, c, start=(x0, y0, yaw))
    sp = ranges_to_points(
        sim.scan(),
        float(sim.scan_angles[0]),
        2 * math.pi / c.lidar_beams,
        c.lidar_range_min_m,
        c.lidar_range_max_m,
        c.robot.mounts.lidar,
    )
    assert len(sp.points) + sp.invalid + sp.no_return == c.lidar_beams
    assert len(sp.points) > 100
    cy, sy = math.cos(yaw), math.sin(yaw)
    in_map = np.column_stack(
        [
            x0 + cy * sp.points[:, 0] - sy * sp.points[:, 1],
            y0 + sy * sp.points[:, 0] + cy * sp.points[:, 1],
        ]
    )
    surface = world.distance_to_obstacles(in_map)
    assert np.abs(surface).max() <= 5 * c.lidar_noise_m + 1e-3
    true_clearance = float(world.distance_to_obstacles([[x0, y0]])[0]) - R
    check = check_command(sp.points, 0.1, 0.0, 0.0, 0.3, SPEC, CFG)
    assert check.clearance_m == pytest.approx(true_clearance, abs=0.03)
    # Walking straight at the nearest point, at Digit's top speed, stops; walking straight
    # away from it, with only that pole's points in the scan, does not.
    near = np.array([check.nearest_x, check.nearest_y])
    u = near / np.linalg.norm(near) * SPEC.max_vx_mps
    toward = check_command(sp.points, float(u[0]), float(u[1]), 0.0, 0.3, SPEC, CFG)
    assert (toward.vx, toward.vy, toward.wz, toward.action) == (0.0, 0.0, 0.0, "stop")
    pole = sp.points[np.hypot(*(sp.points - near).T) < 0.2]
    away = check_command(pole, float(-u[0]), float(-u[1]), 0.0, 0.3, SPEC, CFG)
    assert away.action == "none"
