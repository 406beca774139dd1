"""Footstep planning: exact sole checks against an independent rasterisation, step limits on
every pair, swing clearance over steppable strips, lattice optimality against an exhaustive
search, typed failures; and the robot table's stepping limits."""

from __future__ import annotations

import heapq
import math
from dataclasses import replace
from itertools import count

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from proto.robot import DIGIT, Envelope, RobotSpec, RobotSpecError, Stepping
from services.planner.errors import PlanningError, StartInCollision
from services.planner.footsteps import (
    HEIGHT_TOL_M,
    LEFT,
    RIGHT,
    FootMap,
    FootstepOptions,
    FootstepPlan,
    NoFootholds,
    StartSoleNotAdmissible,
    follow_path,
    search_lattice,
    stance_at,
)
from services.planner.plan import path_prefix

RES = 0.05
ST = DIGIT.stepping
ENV = DIGIT.envelope
HL, HW = ENV.sole_length_m / 2, ENV.sole_width_m / 2
APEX_LIMIT = ST.step_over_apex_m - FootstepOptions().swing_clearance_m

Pose = tuple[float, float, float]


# ---------------------------------------------------------------------------------- reference
def _rect_corners(x: float, y: float, yaw: float) -> npt.NDArray[np.float64]:
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[HL, HW], [-HL, HW], [-HL, -HW], [HL, -HW]])  # counter-clockwise
    return np.array([x, y]) + local @ np.array([[c, s], [-s, c]])


def _point_segment(
    p: npt.NDArray[np.float64], a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Distances from points p (..., 2) to segments a-b (..., 2), broadcast."""
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-300), 0.0, 1.0)
    q = a + t[..., None] * ab
    return np.asarray(np.hypot(*(p - q).transpose(-1, *range(p.ndim - 1))))


def _cross(
    o: npt.NDArray[np.float64], a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    return np.asarray(
        (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1])
        - (a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])
    )


def ref_distances(
    rect: npt.NDArray[np.float64], cells: npt.NDArray[np.int64]
) -> npt.NDArray[np.float64]:
    """Exact distances between a convex quadrilateral (4, 2, counter-clockwise) and the squares
    of grid cells (K, 2) of (row, col): edge-pair segment distances, zero on a crossing or a
    vertex inside the other polygon. Independent of the core's formulation."""
    k = len(cells)
    if k == 0:
        return np.zeros(0)
    x0, y0 = cells[:, 1] * RES, cells[:, 0] * RES
    sq = np.stack(
        [
            np.stack([x0, y0], -1),
            np.stack([x0 + RES, y0], -1),
            np.stack([x0 + RES, y0 + RES], -1),
            np.stack([x0, y0 + RES], -1),
        ],
        1,
    )  # (K, 4, 2), counter-clockwise
    ra, rb = rect, np.roll(rect, -1, 0)  # rectangle edges (4, 2)
    sa, sb = sq, np.roll(sq, -1, 1)  # square edges (K, 4, 2)
    # All 16 edge pairs: (K, 4 square edges, 4 rect edges, 2).
    A = sa[:, :, None, :]
    B = sb[:, :, None, :]
    C = np.broadcast_to(ra[None, None], (k, 4, 4, 2))
    D = np.broadcast_to(rb[None, None], (k, 4, 4, 2))
    d1, d2 = _cross(C, D, A), _cross(C, D, B)
    d3, d4 = _cross(A, B, C), _cross(A, B, D)
    # Collinear pairs are left to the endpoint distances (zero when they overlap).
    crossing = ((d1 * d2) <= 0) & ((d3 * d4) <= 0) & ~((d1 == 0) & (d2 == 0))
    pairs = np.minimum.reduce(
        [
            _point_segment(A, C, D),
            _point_segment(B, C, D),
            _point_segment(C, A, B),
            _point_segment(D, A, B),
        ]
    )
    dist = pairs.reshape(k, -1).min(1)
    dist[crossing.reshape(k, -1).any(1)] = 0.0
    # A vertex of one inside the other (containment without crossing edges).
    rect_in_sq = np.all(
        _cross(sa[:, None], sb[:, None], np.broadcast_to(rect[None, :, None], (k, 4, 4, 2))) >= 0,
        -1,
    )
    sq_in_rect = np.all(_cross(ra[None, None], rb[None, None], sq[:, :, None, :]) >= 0, -1)
    dist[rect_in_sq.any(1) | sq_in_rect.any(1)] = 0.0
    return dist


def _near(cells: npt.NDArray[np.int64], pose: Pose, reach_m: float) -> npt.NDArray[np.int64]:
    """The cells whose centres are within the sole's circumradius + `reach_m` of its centre
    (a square farther than that is farther than `reach_m` - a half diagonal from the sole)."""
    cx, cy = (cells[:, 1] + 0.5) * RES, (cells[:, 0] + 0.5) * RES
    keep = np.hypot(cx - pose[0], cy - pose[1]) <= math.hypot(HL, HW) + reach_m
    return cells[keep]


def ref_sole_distance(
    heights: npt.NDArray[np.float32],
    unknown: npt.NDArray[np.bool_] | None,
    pose: Pose,
    limit: float = 0.0,
) -> float:
    """Least distance (m) from the sole at `pose` to any cell higher than `limit` (or unknown,
    for the sole check `limit` = 0) and to the outside of the grid; the test's own check."""
    blocked = heights > limit
    if unknown is not None:
        blocked = blocked | unknown
    rect = _rect_corners(*pose)
    cells = _near(np.argwhere(blocked), pose, ST.sole_margin_m + RES)
    d = float(ref_distances(rect, cells).min()) if len(cells) else math.inf
    # The outside of the grid: a rectangle's distance to it is its corners' least distance
    # to the boundary (negative when a corner is out).
    h_m, w_m = heights.shape[0] * RES, heights.shape[1] * RES
    edge = np.minimum.reduce([rect[:, 0], w_m - rect[:, 0], rect[:, 1], h_m - rect[:, 1]])
    return min(d, max(float(edge.min()), 0.0))


def ref_admissible(
    heights: npt.NDArray[np.float32], unknown: npt.NDArray[np.bool_] | None, pose: Pose
) -> bool:
    return ref_sole_distance(heights, unknown, pose) > ST.sole_margin_m


def ref_swing_clear(heights: npt.NDArray[np.float32], a: Pose, b: Pose) -> bool:
    """The swept sole (sampled every 5 mm of motion) touches no cell above the apex limit."""
    dyaw = math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2]))
    travel = math.hypot(b[0] - a[0], b[1] - a[1]) + abs(dyaw) * math.hypot(HL, HW)
    n = max(2, math.ceil(travel / 0.005))
    tall = np.argwhere(heights > APEX_LIMIT + HEIGHT_TOL_M)
    for s in np.linspace(0.0, 1.0, n + 1):
        pose = (a[0] + (b[0] - a[0]) * s, a[1] + (b[1] - a[1]) * s, a[2] + dyaw * s)
        near = _near(tall, pose, RES)
        if len(near) and ref_distances(_rect_corners(*pose), near).min() <= 0.0:
            return False
    return True


def stance_offsets(stance: Pose, new: Pose, new_side: int) -> tuple[float, float, float]:
    """(forward, lateral towards the new sole's own side, yaw change) in the stance frame."""
    c, s = math.cos(stance[2]), math.sin(stance[2])
    dx, dy = new[0] - stance[0], new[1] - stance[1]
    lat = -s * dx + c * dy
    dyaw = math.atan2(math.sin(new[2] - stance[2]), math.cos(new[2] - stance[2]))
    return c * dx + s * dy, lat if new_side == LEFT else -lat, dyaw


def assert_plan_valid(
    heights: npt.NDArray[np.float32],
    plan: FootstepPlan,
    left: Pose,
    right: Pose,
    unknown: npt.NDArray[np.bool_] | None = None,
) -> None:
    """Every sole admissible by the test's own check, every pair within the step limits, every
    swing clear, sides alternating, touchdown times on the step period."""
    feet = {LEFT: left, RIGHT: right}
    prev_side = -1
    for i, r in enumerate(plan.steps):
        side = int(r["side"])
        new = (float(r["x"]), float(r["y"]), float(r["yaw"]))
        assert side != prev_side, f"step {i}: sides must alternate"
        assert r["time_s"] == pytest.approx((i + 1) * ST.step_period_s)
        stance = feet[1 - side]
        fwd, lat, dyaw = stance_offsets(stance, new, side)
        assert -ST.step_length_back_m - 1e-9 <= fwd <= ST.step_length_max_m + 1e-9, (i, fwd)
        assert ST.step_width_min_m - 1e-9 <= lat <= ST.step_width_max_m + 1e-9, (i, lat)
        assert abs(dyaw) <= ST.turn_per_step_max_rad + 1e-9, (i, dyaw)
        assert ref_admissible(heights, unknown, new), f"step {i}: sole {new} not admissible"
        assert ref_swing_clear(heights, feet[side], new), f"step {i}: swing hits a tall cell"
        feet[side] = new
        prev_side = side


def corridor(length_m: float, width_m: float = 1.6) -> npt.NDArray[np.float32]:
    """A corridor along x, walls (1 m tall) one cell thick on every side."""
    h = np.zeros((round(width_m / RES), round(length_m / RES)), np.float32)
    h[0, :] = h[-1, :] = 1.0
    h[:, 0] = h[:, -1] = 1.0
    return h


# ---------------------------------------------------------------------------------- robot table
def test_the_stepping_limits_live_in_the_robot_table_with_the_walkers_values() -> None:
    assert (ST.step_period_s, ST.step_width_m, ST.step_width_min_m, ST.step_width_max_m) == (
        0.4,
        0.28,
        0.14,
        0.5,
    )
    assert (ST.step_length_max_m, ST.step_length_back_m, ST.turn_per_step_max_rad) == (
        0.45,
        0.35,
        0.4,
    )
    assert (ST.step_over_apex_m, ST.step_over_height_m, ST.sole_margin_m) == (0.12, 0.1, 0.03)


def test_stepping_limits_that_cannot_describe_a_gait_are_refused() -> None:
    with pytest.raises(RobotSpecError, match="step_width_min_m < step_width_m"):
        Stepping(step_width_min_m=0.3)
    with pytest.raises(RobotSpecError, match="positive"):
        Stepping(sole_margin_m=0.0)
    with pytest.raises(RobotSpecError, match="soles would overlap"):
        RobotSpec(envelope=Envelope(sole_width_m=0.15))


# ---------------------------------------------------------------------------------- sole check
def _edge_map(seed: int) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
    """1.5 m x 1.5 m: random boxes of cells, low and tall, and a few unknown cells."""
    rng = np.random.default_rng(seed)
    h = np.zeros((30, 30), np.float32)
    for _ in range(4):
        i, j = rng.integers(0, 28, 2)
        di, dj = rng.integers(1, 5, 2)
        h[i : i + di, j : j + dj] = rng.choice([0.03, 0.06, 0.5])
    unknown = rng.random(h.shape) < 0.01
    return h, unknown


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 20),
    x=st.floats(0.0, 1.5),
    y=st.floats(0.0, 1.5),
    yaw=st.floats(-math.pi, math.pi),
)
def test_sole_check_agrees_with_an_independent_rasterisation(
    seed: int, x: float, y: float, yaw: float
) -> None:
    h, unk = _edge_map(seed)
    d = ref_sole_distance(h, unk, (x, y, yaw))
    assume(abs(d - ST.sole_margin_m) >= 1e-9)  # on the margin to rounding: either answer holds
    fm = FootMap(h, RES, unknown=unk)
    assert fm.sole_admissible(x, y, yaw) == (d > ST.sole_margin_m), d


def test_sole_check_is_exact_near_the_margin_on_many_poses() -> None:
    """Thousands of poses whose distance to a blocked cell lies within a cell of the margin:
    the core's answer is the reference's on every one, both answers occur."""
    rng = np.random.default_rng(7)
    agree = near = admissible = 0
    for seed in range(6):
        h, unk = _edge_map(seed)
        fm = FootMap(h, RES, unknown=unk)
        for _ in range(600):
            pose = (
                float(rng.uniform(0, 1.5)),
                float(rng.uniform(0, 1.5)),
                float(rng.uniform(-math.pi, math.pi)),
            )
            d = ref_sole_distance(h, unk, pose)
            if abs(d - ST.sole_margin_m) > RES or abs(d - ST.sole_margin_m) < 1e-9:
                continue
            near += 1
            ok = d > ST.sole_margin_m
            admissible += ok
            agree += fm.sole_admissible(*pose) == ok
    assert near > 300 and 0 < admissible < near
    assert agree == near


def test_a_sole_off_the_grid_or_on_unknown_is_not_a_foothold() -> None:
    h = np.zeros((20, 20), np.float32)
    unk = np.zeros_like(h, dtype=bool)
    unk[10, 10] = True
    fm = FootMap(h, RES, unknown=unk)
    assert fm.sole_admissible(0.25, 0.25, 0.0)
    assert not fm.sole_admissible(0.5, 0.5, 0.0)  # the unknown cell is under it
    assert not fm.sole_admissible(0.12, 0.25, 0.0)  # 2 cm from the grid's edge, margin 3 cm
    assert fm.sole_admissible(0.135, 0.25, 0.0)  # 3.5 cm from it
    assert not fm.sole_admissible(-1.0, 0.25, 0.0)


# ---------------------------------------------------------------------------------- plans
def _scenarios() -> list[
    tuple[
        str,
        npt.NDArray[np.float32],
        Pose,
        tuple[float, float, float | None],
        npt.NDArray[np.float64],
    ]
]:
    """(name, heights, start CoM pose, goal, CoM path)."""
    out: list[
        tuple[
            str,
            npt.NDArray[np.float32],
            Pose,
            tuple[float, float, float | None],
            npt.NDArray[np.float64],
        ]
    ] = []
    h = corridor(6.0)
    out.append(
        ("straight", h, (0.6, 0.8, 0.0), (5.0, 0.8, 0.0), np.array([[0.6, 0.8], [5.0, 0.8]]))
    )
    strip = corridor(6.0)
    strip[1:-1, 60:63] = 0.05  # 5 cm high, 15 cm deep, wall to wall
    out.append(
        ("strip", strip, (0.6, 0.8, 0.0), (5.0, 0.8, 0.0), np.array([[0.6, 0.8], [5.0, 0.8]]))
    )
    room = np.zeros((80, 80), np.float32)
    room[0, :] = room[-1, :] = room[:, 0] = room[:, -1] = 1.0
    room[:50, 38:42] = 1.0  # a wall to turn around
    path = np.array([[1.0, 1.0], [1.0, 3.2], [3.0, 3.2], [3.0, 1.0]])
    out.append(("u_turn", room, (1.0, 1.0, math.pi / 2), (3.0, 1.0, -math.pi / 2), path))
    clutter = corridor(5.0, 2.0)
    rng = np.random.default_rng(3)
    for _ in range(14):
        i, j = int(rng.integers(4, 36)), int(rng.integers(20, 90))
        clutter[i : i + 2, j : j + 2] = rng.choice([0.03, 0.05])
    out.append(
        ("clutter", clutter, (0.5, 1.0, 0.0), (4.4, 1.0, 0.0), np.array([[0.5, 1.0], [4.4, 1.0]]))
    )
    return out


@pytest.mark.parametrize("name", ["straight", "strip", "u_turn", "clutter"])
def test_every_plan_is_admissible_within_limits_and_reaches_the_goal(name: str) -> None:
    (_, h, start, goal, path) = next(s for s in _scenarios() if s[0] == name)
    fm = FootMap(h, RES)
    left, right = stance_at(*start)
    for plan in (
        search_lattice(fm, left, right, goal),
        follow_path(fm, path, left, right, goal[2]),
    ):
        assert len(plan) > 0
        assert_plan_valid(h, plan, left, right)
        last = {int(r["side"]): (float(r["x"]), float(r["y"]), float(r["yaw"])) for r in plan.steps}
        feet = {LEFT: last.get(LEFT, left), RIGHT: last.get(RIGHT, right)}
        mid = ((feet[LEFT][0] + feet[RIGHT][0]) / 2, (feet[LEFT][1] + feet[RIGHT][1]) / 2)
        assert (
            math.hypot(mid[0] - goal[0], mid[1] - goal[1])
            <= FootstepOptions().goal_tolerance_m + 1e-9
        )
        gyaw = goal[2]
        assert gyaw is not None
        for f in feet.values():
            assert (
                abs(math.remainder(f[2] - gyaw, 2 * math.pi))
                <= FootstepOptions().goal_tolerance_rad + 1e-9
            )


def test_path_following_walks_at_its_stride_and_nominal_width() -> None:
    h = corridor(6.0)
    fm = FootMap(h, RES)
    left, right = stance_at(0.6, 0.8, 0.0)
    plan = follow_path(fm, np.array([[0.6, 0.8], [5.0, 0.8]]), left, right)
    assert plan.method == "follow"
    xs, ys = plan.steps["x"], plan.steps["y"]
    # Each sole lands a stride ahead of the stance sole until the end.
    assert np.allclose(np.diff(xs)[:-2], FootstepOptions().follow_stride_m)
    long = follow_path(
        FootMap(h, RES, options=FootstepOptions(follow_stride_m=1.0)),
        np.array([[0.6, 0.8], [5.0, 0.8]]),
        left,
        right,
    )
    assert np.allclose(np.diff(long.steps["x"])[:-2], ST.step_length_max_m)  # at most the limit
    assert np.allclose(np.abs(np.diff(ys)), ST.step_width_m)
    assert plan.steps["x"][-1] == pytest.approx(5.0) and plan.steps["x"][-2] == pytest.approx(5.0)


def test_a_step_that_cannot_be_repaired_locally_is_searched_past_and_following_resumes() -> None:
    """A tall box on the path, too wide for a step shifted sideways by the repair's shifts:
    the lattice searches round it and path following carries on to the goal."""
    h = corridor(6.0)
    h[10:22, 48:54] = 0.5  # x in [2.4, 2.7] m, y in [0.5, 1.1] m
    fm = FootMap(h, RES)
    left, right = stance_at(0.6, 0.8, 0.0)
    plan = follow_path(fm, np.array([[0.6, 0.8], [5.0, 0.8]]), left, right)
    assert plan.method == "follow+lattice" and plan.expansions > 0
    assert_plan_valid(h, plan, left, right)
    xs = plan.steps["x"]
    assert xs.min() < 2.4 and xs[-1] == pytest.approx(5.0)
    assert not np.any((xs > 2.3) & (xs < 2.8) & (plan.steps["y"] > 0.4) & (plan.steps["y"] < 1.2))
    # Following resumed: a stride again before the soles square up at the goal.
    assert xs[-3] - xs[-4] == pytest.approx(FootstepOptions().follow_stride_m)


def test_stepping_over_a_steppable_strip_puts_soles_either_side_and_swings_over() -> None:
    h = corridor(6.0)
    h[1:-1, 60:63] = 0.05  # x in [3.0, 3.15] m, 5 cm high
    fm = FootMap(h, RES)
    left, right = stance_at(0.6, 0.8, 0.0)
    path = np.array([[0.6, 0.8], [5.0, 0.8]])
    for plan in (
        search_lattice(fm, left, right, (5.0, 0.8, 0.0)),
        follow_path(fm, path, left, right),
    ):
        xs = plan.steps["x"]
        assert xs.min() < 3.0 and xs.max() > 3.15  # it crosses
        for r in plan.steps:
            # No sole on the strip or within the margin of it: the sole's far edge stays
            # clear of [3.0, 3.15] m by more than the margin (the soles point along x here).
            reach = HL * abs(math.cos(r["yaw"])) + HW * abs(math.sin(r["yaw"]))
            assert (
                r["x"] + reach < 3.0 - ST.sole_margin_m or r["x"] - reach > 3.15 + ST.sole_margin_m
            )
        assert_plan_valid(h, plan, left, right)


def test_a_strip_too_tall_to_swing_over_blocks_and_a_gap_lets_the_soles_round_it() -> None:
    h = corridor(6.0)
    h[1:-1, 60:63] = 0.2
    fm = FootMap(h, RES)
    left, right = stance_at(0.6, 0.8, 0.0)
    with pytest.raises(NoFootholds, match="no footholds"):
        search_lattice(fm, left, right, (5.0, 0.8, 0.0))
    with pytest.raises(NoFootholds):
        follow_path(fm, np.array([[0.6, 0.8], [5.0, 0.8]]), left, right)
    h[16:, 60:63] = 0.0  # a gap of 0.75 m at the corridor's top
    fm = FootMap(h, RES)
    plan = search_lattice(fm, left, right, (5.0, 0.8, 0.0))
    assert_plan_valid(h, plan, left, right)
    # Every swing across the strip passes through the gap: the sole's centre, over the
    # strip's middle, is in the gap by more than half a sole's width.
    feet = {LEFT: left, RIGHT: right}
    crossings = 0
    for r in plan.steps:
        a = feet[int(r["side"])]
        if min(a[0], r["x"]) < 3.0 and max(a[0], r["x"]) > 3.15:
            crossings += 1
            t = (3.075 - a[0]) / (r["x"] - a[0])
            assert a[1] + t * (r["y"] - a[1]) > 0.8 + HW
        feet[int(r["side"])] = (float(r["x"]), float(r["y"]), float(r["yaw"]))
    assert crossings == 2  # each foot once


def test_a_goal_on_an_obstacle_or_enclosed_has_no_footholds() -> None:
    h = corridor(6.0, 3.0)
    h[20:40, 80:90] = 0.5  # a box
    fm = FootMap(h, RES)
    left, right = stance_at(0.6, 1.5, 0.0)
    with pytest.raises(NoFootholds, match="on an obstacle") as err:
        search_lattice(fm, left, right, (4.2, 1.5, None))
    assert err.value.reason == err.value.status == "no_footholds"
    assert isinstance(err.value, PlanningError)
    pen = corridor(6.0, 3.0)
    pen[15:45, 80] = pen[15:45, 110] = pen[15, 80:111] = pen[45, 80:111] = 0.5  # a closed pen
    with pytest.raises(NoFootholds, match="enclosed"):
        search_lattice(FootMap(pen, RES), left, right, (4.7, 1.5, None))
    with pytest.raises(NoFootholds, match="outside the map"):
        search_lattice(fm, left, right, (9.0, 1.5, None))


def test_a_start_ringed_by_a_strip_too_deep_to_step_over_exhausts_the_lattice() -> None:
    """Low clutter (5 cm, so it can be swung over) 0.6 m deep all round the start's pocket:
    no step clears it, the goal beyond is reachable by no footstep sequence."""
    h = np.full((30, 40), 0.05, np.float32)  # 2 m x 1.5 m
    h[9:21, 4:16] = 0.0  # the start's pocket, 0.6 m square
    h[5:25, 28:38] = 0.0  # the goal's room
    fm = FootMap(h, RES, options=FootstepOptions(weights=(3.0,)))
    left, right = stance_at(0.5, 0.75, 0.0)
    with pytest.raises(NoFootholds, match="exhausted"):
        search_lattice(fm, left, right, (1.65, 0.75, None))


def test_a_start_sole_on_a_steppable_cell_is_refused() -> None:
    h = corridor(4.0)
    fm_h = h.copy()
    fm_h[18:20, 10:14] = 0.04
    fm = FootMap(fm_h, RES)
    left, right = stance_at(0.6, 0.8, 0.0)  # the left sole at y = 0.94
    with pytest.raises(StartSoleNotAdmissible, match="start left sole") as err:
        search_lattice(fm, left, right, (3.0, 0.8, 0.0))
    assert isinstance(err.value, StartInCollision)
    with pytest.raises(StartSoleNotAdmissible):
        follow_path(fm, np.array([[0.6, 0.8], [3.0, 0.8]]), left, right)


def test_a_planted_sole_within_the_margin_of_a_cell_seen_since_may_step_away() -> None:
    """A cable mapped only after the sole landed, 1-2 cm from it (inside the 3 cm margin but
    not under it): the plan starts from there, and every new sole keeps the margin."""
    h = corridor(4.0)
    h[20:22, 10:14] = 0.04  # y in [1.0, 1.1]: 1 cm beside the left sole's edge (y <= 0.99)
    fm = FootMap(h, RES)
    left, right = stance_at(0.6, 0.8, 0.0)
    assert not fm.sole_admissible(*left) and fm.sole_clear(*left)
    plan = follow_path(fm, np.array([[0.6, 0.8], [3.0, 0.8]]), left, right)
    assert all(
        fm.sole_admissible(float(s["x"]), float(s["y"]), float(s["yaw"])) for s in plan.steps
    )


# ---------------------------------------------------------------------------------- optimality
def dijkstra(
    fm: FootMap, left: Pose, right: Pose, goal: tuple[float, float, float | None]
) -> tuple[float, int]:
    """Plain Dijkstra (no heuristic) over the lattice's transitions from both start stances:
    the optimal cost and how many states it settled. Also checks the search's heuristic is
    consistent on every edge it relaxes and never above the optimum."""
    tie = count()
    heap: list[tuple[float, int, int, Pose, Pose]] = []
    for side, s, o in ((LEFT, left, right), (RIGHT, right, left)):
        heap.append((0.0, next(tie), side, s, o))
    heapq.heapify(heap)
    h0 = fm.heuristic(goal, left, right)
    done: set[int] = set()
    best: dict[int, float] = {}
    while heap:
        g, _, side, s, o = heapq.heappop(heap)
        key = fm.state_key(side, s, o) if g > 0 else -1 - side
        if key in done:
            continue
        done.add(key)
        if fm.at_goal(goal, s, o):
            assert h0 <= g + 1e-9
            return g, len(done)
        check = len(done) <= 2000  # the heuristic's consistency, on the first states
        hs = fm.heuristic(goal, s, o) if check else 0.0
        for new, c in fm.successors(side, s, o):
            assert not check or hs <= c + fm.heuristic(goal, new, s) + 1e-9  # consistent
            k = fm.state_key(1 - side, new, s)
            if k in done or best.get(k, math.inf) <= g + c:
                continue
            best[k] = g + c
            heapq.heappush(heap, (g + c, next(tie), 1 - side, new, s))
    raise AssertionError("no plan")


@pytest.mark.parametrize(
    ("case", "goal"),
    [
        ("open", (1.0, 0.6, None)),
        ("turn", (0.5, 0.6, math.pi / 4)),
        ("strip", (0.95, 0.6, None)),
        ("post", (0.95, 0.6, None)),
    ],
)
def test_lattice_search_is_optimal_for_its_cost_on_small_cases(
    case: str, goal: tuple[float, float, float | None]
) -> None:
    h = np.zeros((24, 34), np.float32)  # 1.7 m x 1.2 m
    h[0, :] = h[-1, :] = h[:, 0] = h[:, -1] = 1.0
    if case == "strip":
        h[1:-1, 11:14] = 0.05  # 5 cm high, 15 cm deep, wall to wall
    if case == "post":
        h[10:14, 11:13] = 0.5  # 10 cm x 20 cm, tall, in the way
    opt = FootstepOptions(weights=(1.0,), path_heuristic=False)  # the admissible heuristic
    fm = FootMap(h, RES, options=opt)
    left, right = stance_at(0.3, 0.6, 0.0)  # on the lattice: 2 cm cells, 5-degree bins
    plan = search_lattice(fm, left, right, goal)
    best, settled = dijkstra(fm, left, right, goal)
    assert plan.optimal and plan.weight == 1.0
    assert plan.cost == pytest.approx(best, abs=1e-9)
    assert settled > plan.expansions  # the heuristic prunes
    assert_plan_valid(h, plan, left, right)
    # The anytime series ends no worse than its first run and within its weight of optimal.
    any_plan = search_lattice(
        FootMap(
            h,
            RES,
            options=replace(
                opt, weights=(3.0, 1.5, 1.0), time_budget_s=60.0, refine_expansions=10**6
            ),
        ),
        left,
        right,
        goal,
    )
    assert any_plan.runs[0][1] <= 3.0 * best + 1e-9
    assert any_plan.cost == pytest.approx(best, abs=1e-9) and any_plan.optimal


def test_plan_output_is_sides_poses_and_touchdown_times() -> None:
    h = corridor(4.0)
    fm = FootMap(h, RES)
    left, right = stance_at(0.6, 0.8, 0.0)
    plan = search_lattice(fm, left, right, (2.5, 0.8, 0.0))
    assert plan.steps.dtype.names == ("side", "x", "y", "yaw", "time_s")
    assert set(plan.steps["side"].tolist()) == {LEFT, RIGHT}
    assert np.allclose(plan.steps["time_s"], ST.step_period_s * np.arange(1, len(plan) + 1))
    assert plan.method == "lattice" and plan.cost > 0


def test_a_swing_clears_a_low_strip_but_not_one_above_the_apex_less_its_clearance() -> None:
    h = corridor(3.0)
    # Heights are upper bounds (voxel tops): one at the apex less the clearance (0.10 m,
    # the step-over height) holds nothing that tall, and is swung over.
    h[1:-1, 30:33] = 0.10
    a, b = (1.3, 0.8, 0.0), (1.85, 0.8, 0.0)
    assert FootMap(h, RES).swing_clear(a, b) and ref_swing_clear(h, a, b)
    h[1:-1, 30:33] = 0.11
    assert not FootMap(h, RES).swing_clear(a, b) and not ref_swing_clear(h, a, b)
    # A swing beside the strip, not over it, is clear whatever its height.
    assert FootMap(h, RES).swing_clear((0.5, 0.8, 0.0), (1.35, 0.8, 0.3))


def test_path_following_backs_up_when_clutter_boxes_a_sole_in() -> None:
    """Dense low clutter (the footstep bench's, 30 steps): following at its stride walks into
    a stance with no step on, and the repair starts again from a few steps back instead of
    failing; the plan is admissible throughout and reaches the goal."""
    d = 29 * 0.44
    h = corridor(d + 1.5, 2.4)
    rng = np.random.default_rng(11)
    for _ in range(round(d * 2.4 / 0.4)):
        x, y = rng.uniform(1.0, d + 0.2), rng.uniform(0.2, 2.2)
        if abs(x - (0.6 + d)) < 0.6:
            continue
        size = round(rng.uniform(0.1, 0.2) / RES)
        i, j = round(y / RES), round(x / RES)
        h[i : i + size, j : j + size] = rng.uniform(0.03, 0.06)
    fm = FootMap(h, RES, options=FootstepOptions(weights=(1.5,)))
    left, right = stance_at(0.6, 1.2, 0.0)
    plan = follow_path(fm, np.array([[0.6, 1.2], [0.6 + d, 1.2]]), left, right, 0.0)
    assert plan.method == "follow+lattice"
    assert_plan_valid(h, plan, left, right)
    assert plan.steps["x"][-1] == pytest.approx(0.6 + d, abs=0.1)


def test_a_path_prefix_is_cut_at_its_length() -> None:
    p = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]])
    np.testing.assert_allclose(path_prefix(p, 2.0), np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]))
    np.testing.assert_allclose(path_prefix(p, 1.0), np.array([[0.0, 0.0], [1.0, 0.0]]))  # a vertex
    np.testing.assert_allclose(path_prefix(p, 0.25), np.array([[0.0, 0.0], [0.25, 0.0]]))
    assert path_prefix(p, 9.0) is not None and np.array_equal(path_prefix(p, 9.0), p)
