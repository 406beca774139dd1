"""The safety gate: staleness, speed/acceleration limits, and the look-ahead against costs."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from proto.messages import INSCRIBED_INFLATED_OBSTACLE, LETHAL_OBSTACLE
from proto.robot import DIGIT, RobotSpec
from services.controller.follower import Follower, FollowerConfig
from services.controller.gate import (
    CostLookup,
    GateConfig,
    GridError,
    gate,
    limit_accel,
    limit_speed,
    lookahead_scale,
)
from services.controller.geometry import ZERO, Pose, Twist, integrate_twist

RES = 0.05


def wall_grid(x_wall_m: float = 3.0, cost: int = LETHAL_OBSTACLE) -> CostLookup:
    """A 6 m x 5 m free grid with a wall of `cost` from x = x_wall_m on."""
    data = np.zeros((100, 120), dtype=np.uint8)
    data[:, round(x_wall_m / RES) :] = cost
    return CostLookup(data, RES)


def test_cost_lookup_rows_start_at_the_bottom_and_origin_is_a_corner() -> None:
    data = np.zeros((4, 6), dtype=np.uint8)
    data[0, 5] = 200  # bottom row, last column
    data[3, 0] = 100  # top row, first column
    g = CostLookup(data, 0.5, origin_x=-1.0, origin_y=2.0)
    assert g.cost_at_point(-1.0 + 2.75, 2.0 + 0.25) == 200
    assert g.cost_at_point(-1.0 + 0.25, 2.0 + 1.75) == 100
    assert g.cost_at_point(-1.01, 2.1) == 255  # off the grid: unknown
    with pytest.raises(GridError, match="uint8"):
        CostLookup(np.zeros((3, 3), dtype=np.int8), 0.05)


def test_command_into_lethal_cost_is_stopped() -> None:
    cfg = GateConfig()
    costs = wall_grid()
    r = gate(
        Twist(0.5, 0.0, 0.0),
        Twist(0.5, 0.0, 0.0),
        0.05,
        Pose(2.95, 2.5, 0.0),
        costs,
        cfg,
        DIGIT,
        0.0,
    )
    assert r.stopped
    assert (r.twist.vx, r.twist.vy) == (0.0, 0.0)


def test_command_towards_lethal_cost_is_slowed_in_proportion() -> None:
    cfg = GateConfig()
    # A body far narrower than a cell: only the cells themselves block.
    thin = RobotSpec(footprint_radius_m=0.001)
    costs = wall_grid()
    # 0.5 m/s from x = 2.6: the arc reaches the wall at x = 3.0 after 0.8 s.
    k = lookahead_scale(Pose(2.6, 2.5, 0.0), Twist(0.5, 0.0, 0.0), costs, cfg, thin)
    expected = 0.8 - (cfg.stop_margin_m + 0.5 * RES) / 0.5
    assert k == pytest.approx(expected, abs=0.03)
    # Walking along the wall, or away from it, is untouched.
    assert (
        lookahead_scale(Pose(2.6, 2.5, math.pi / 2), Twist(0.5, 0.0, 0.0), costs, cfg, thin) == 1.0
    )
    assert lookahead_scale(Pose(2.6, 2.5, 0.0), Twist(-0.3, 0.2, 0.0), costs, cfg, thin) == 1.0


def test_body_footprint_keeps_its_radius_from_lethal_cells() -> None:
    cfg = GateConfig()
    assert DIGIT.footprint_radius_m == 0.25
    costs = wall_grid()
    # The body's edge meets the wall when its centre reaches x = 2.75: after 0.3 s from 2.6.
    k = lookahead_scale(Pose(2.6, 2.5, 0.0), Twist(0.5, 0.0, 0.0), costs, cfg, DIGIT)
    assert k == pytest.approx(0.3 - (cfg.stop_margin_m + 0.5 * RES) / 0.5, abs=0.03)
    assert costs.clearance_at([2.72], [2.5])[0] == pytest.approx(0.275, abs=1e-6)  # cell centre
    assert costs.clearance_at([3.01], [2.5])[0] == 0.0
    # Side-stepping along the wall at 0.3 m clearance is fine.
    assert lookahead_scale(Pose(2.7, 2.5, 0.0), Twist(0.0, 0.3, 0.0), costs, cfg, DIGIT) == 1.0


def test_curving_arc_into_the_wall_is_caught() -> None:
    # Facing north beside the wall while turning right: the arc bends into the wall.
    costs = wall_grid()
    start = Pose(2.5, 1.0, math.pi / 2)
    assert lookahead_scale(start, Twist(0.6, 0.0, -1.5), costs, GateConfig(), DIGIT) < 1.0
    assert lookahead_scale(start, Twist(0.6, 0.0, 1.5), costs, GateConfig(), DIGIT) == 1.0


def test_closed_loop_driving_at_a_wall_stops_before_the_body_touches() -> None:
    cfg = GateConfig()
    costs = wall_grid()
    pose, last = Pose(1.0, 2.5, 0.0), ZERO
    for _ in range(400):  # 20 s of asking for full speed straight at the wall
        r = gate(Twist(0.8, 0.0, 0.0), last, 0.05, pose, costs, cfg, DIGIT, 0.0)
        last = r.twist
        pose = Pose(*integrate_twist(pose, r.twist, 0.05)[0])
        assert 3.0 - pose.x >= DIGIT.footprint_radius_m  # the body never reaches the wall
    assert 3.0 - pose.x < DIGIT.footprint_radius_m + 0.15  # it walked up close before stopping
    assert last.vx < 0.02


def test_a_walkers_stopping_distance_is_kept_free_ahead() -> None:
    cfg = GateConfig()
    thin = RobotSpec(footprint_radius_m=0.001)
    costs = wall_grid()
    # 0.5 m/s from x = 2.0 meets the wall after 2 m; with a 1 s horizon it is untouched, unless
    # stopping takes longer than the arc leaves: then the arc ends 0.6 m (+ margins) short.
    pose, t = Pose(2.0, 2.5, 0.0), Twist(0.5, 0.0, 0.0)
    assert lookahead_scale(pose, t, costs, cfg, thin) == 1.0
    k = lookahead_scale(pose, t, costs, cfg, thin, stop_distance_m=0.6)
    expected = (1.0 - 0.6 - cfg.stop_margin_m - 0.5 * RES) / 0.5  # (wall - stops) / speed / 1 s
    assert k == pytest.approx(expected, abs=0.03)
    # Closed loop: a walker that coasts its reported stopping distance after every command
    # (at worst) still never brings its body to the wall.
    pose, last = Pose(1.0, 2.5, 0.0), ZERO
    for _ in range(400):
        stop_m = last.vx**2 / (2 * 1.0) + 0.1  # a capture stop: braking plus a step
        r = gate(Twist(0.8, 0.0, 0.0), last, 0.05, pose, costs, cfg, DIGIT, 0.0, 0.0, stop_m)
        last = r.twist
        pose = Pose(*integrate_twist(pose, r.twist, 0.05)[0])
        coast_x = pose.x + (stop_m if last.vx > 0.0 else 0.0)
        assert 3.0 - coast_x >= DIGIT.footprint_radius_m  # stopping now would still be clear
    assert last.vx < 0.02


def test_lethal_by_default_and_inscribed_on_request() -> None:
    costs = wall_grid(cost=INSCRIBED_INFLATED_OBSTACLE)
    pose, t = Pose(2.9, 2.5, 0.0), Twist(0.5, 0.0, 0.0)
    assert lookahead_scale(pose, t, costs, GateConfig(), DIGIT) == 1.0  # no lethal cell anywhere
    assert (
        lookahead_scale(pose, t, costs, GateConfig(stop_cost=INSCRIBED_INFLATED_OBSTACLE), DIGIT)
        < 0.05
    )


def test_robot_inside_stop_cost_may_walk_out_but_not_deeper() -> None:
    data = np.zeros((100, 120), dtype=np.uint8)
    data[:, 60:] = INSCRIBED_INFLATED_OBSTACLE
    data[:, 66:] = LETHAL_OBSTACLE
    costs = CostLookup(data, RES)
    inside = Pose(3.1, 2.5, 0.0)
    assert lookahead_scale(inside, Twist(-0.4, 0.0, 0.0), costs, GateConfig(), DIGIT) == 1.0
    assert lookahead_scale(inside, Twist(0.4, 0.0, 0.0), costs, GateConfig(), DIGIT) == 0.0
    # Along the wall inside the inscribed band never leaves it within the horizon: stop.
    along = Pose(3.1, 2.5, math.pi / 2)
    assert lookahead_scale(along, Twist(0.4, 0.0, 0.0), costs, GateConfig(), DIGIT) == 0.0


def test_stale_pose_and_stale_path_give_zero() -> None:
    cfg = GateConfig(pose_timeout_s=0.3, path_timeout_s=5.0)
    t = Twist(0.4, 0.1, 0.2)
    stale = gate(t, t, 0.05, Pose(0, 0, 0), None, cfg, DIGIT, pose_age_s=0.31)
    assert stale.stopped and stale.twist == ZERO and "pose" in stale.reason
    old_path = gate(t, t, 0.05, Pose(0, 0, 0), None, cfg, DIGIT, pose_age_s=0.0, path_age_s=6.0)
    assert old_path.stopped and old_path.twist == ZERO and "path" in old_path.reason
    fresh = gate(t, t, 0.05, Pose(0, 0, 0), None, cfg, DIGIT, pose_age_s=0.1, path_age_s=1.0)
    assert fresh.twist == t and not fresh.stopped


def test_follower_gives_zero_at_once_on_a_stale_pose() -> None:
    f = Follower(FollowerConfig(gate=GateConfig(pose_timeout_s=0.5)))
    f.set_path([(0.0, 0.0), (5.0, 0.0)], 0)
    for k in range(20):  # get walking
        now = k * 50_000_000
        d = f.step(Pose(0.02 * k, 0.0, 0.0), now, now)
    assert d.state == "following" and d.twist.vx > 0.3
    now = 20 * 50_000_000
    d = f.step(Pose(0.4, 0.0, 0.0), now - 600_000_000, now)  # pose stamped 0.6 s ago
    assert d.twist == ZERO and d.state == "stopped_by_gate"


def test_speed_limits_keep_the_direction_of_travel() -> None:
    cfg = GateConfig(max_vx_mps=0.8)
    robot = RobotSpec(max_vy_mps=0.2, max_wz_radps=0.5)
    out = limit_speed(Twist(0.4, 0.4, 2.0), cfg, robot)
    assert out.vy == pytest.approx(0.2)
    assert out.vx == pytest.approx(0.2)  # scaled with vy, not clipped alone
    assert out.wz == pytest.approx(0.5)
    back = limit_speed(Twist(-1.0, 0.0, -3.0), cfg, robot)
    assert back.vx == pytest.approx(-cfg.max_vx_reverse_mps)
    assert back.wz == pytest.approx(-0.5)
    # The lower of the gate's cap and the robot's limit applies.
    slow = RobotSpec(max_vx_mps=0.6)
    assert limit_speed(Twist(1.0, 0.0, 0.0), cfg, slow).vx == pytest.approx(0.6)


def test_acceleration_limits_per_axis() -> None:
    robot = RobotSpec(max_accel_mps2=1.0, max_yaw_accel_radps2=2.0)
    out = limit_accel(Twist(0.8, 0.0, 1.0), ZERO, 0.1, robot)
    assert out.vx == pytest.approx(0.1) and out.wz == pytest.approx(0.2)
    side = limit_accel(Twist(0.0, 0.5, 0.0), ZERO, 0.1, RobotSpec(max_accel_mps2=0.5))
    assert side.vy == pytest.approx(0.05)
    still = limit_accel(Twist(1.0, 1.0, 1.0), Twist(0.2, 0.0, 0.0), 0.0, robot)
    assert still == Twist(0.2, 0.0, 0.0)


def test_follower_holds_while_a_service_is_down_and_walks_on_after() -> None:
    """A hold brakes within the acceleration limits, keeps the path, and is not 'blocked'."""
    cfg = FollowerConfig(gate=GateConfig(pose_timeout_s=0.5))
    f = Follower(cfg)
    f.set_path([(0.0, 0.0), (20.0, 0.0)], 0, goal_id="g")
    x, k = 0.0, 0
    for k in range(40):  # get walking
        d = f.step(Pose(x, 0.0, 0.0), k * 50_000_000, k * 50_000_000)
        x += d.twist.vx * 0.05
    assert d.state == "following" and d.twist.vx > 0.3
    f.hold("waiting for mapper: not running")
    speeds = []
    for k in range(40, 40 + 200):  # 10 s on hold: longer than the 'blocked' timeout
        d = f.step(Pose(x, 0.0, 0.0), k * 50_000_000, k * 50_000_000)
        x += d.twist.vx * 0.05
        speeds.append(d.twist.vx)
    assert d.state == "stopped_by_gate" and "mapper" in d.message
    assert speeds[-1] == 0.0
    decel = max(a - b for a, b in itertools.pairwise(speeds))
    assert decel <= cfg.robot.max_accel_mps2 * 0.05 + 1e-9  # a normal stop, not a jolt
    assert f.path is not None and f.goal_id == "g"
    f.hold("")
    for k in range(240, 280):
        d = f.step(Pose(x, 0.0, 0.0), k * 50_000_000, k * 50_000_000)
        x += d.twist.vx * 0.05
    assert d.state == "following" and d.twist.vx > 0.3
