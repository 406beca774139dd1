"""Sampling planners among circles: exact strict safety, typed failures, determinism, and the
compiled planners measured against OMPL (the reference) on small worlds."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from services.planner.errors import (
    GoalInCollision,
    InvalidRequest,
    NoPath,
    StartInCollision,
    Timeout,
)
from services.planner.sampling import (
    ENGINES,
    SAMPLING_PLANNERS,
    CircleIndex,
    SamplingOptions,
    path_clearance,
    plan_among_circles,
)

MARGIN = 0.35


def _world(seed: int, n: int = 70, size: float = 12.0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    c = rng.uniform(0, size, (n, 2))
    r = rng.uniform(0.1, 0.5, n)
    keep = (np.hypot(*(c - 0.8).T) > r + MARGIN + 0.1) & (
        np.hypot(*(c - (size - 0.8)).T) > r + MARGIN + 0.1
    )
    return c[keep], r[keep]


def _brute_clearance(wp: np.ndarray, c: np.ndarray, r: np.ndarray) -> float:
    """Independent check: each segment densely sampled (1 mm) plus its exact endpoints."""
    best = math.inf
    for a, b in itertools.pairwise(wp):
        n = max(2, int(np.linalg.norm(b - a) / 0.001) + 1)
        pts = a + np.linspace(0, 1, n)[:, None] * (b - a)
        for k in range(0, len(pts), 4000):
            d = np.linalg.norm(pts[k : k + 4000, None, :] - c[None], axis=2) - r[None]
            best = min(best, float(d.min()))
    return best


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("planner", SAMPLING_PLANNERS)
def test_every_planner_returns_strictly_safe_paths_on_random_worlds(
    planner: str, engine: str
) -> None:
    for seed in range(2):
        c, r = _world(seed)
        index = CircleIndex(c, r, MARGIN, (0.0, 0.0, 12.0, 12.0))
        opts = SamplingOptions(  # a generous budget: a loaded machine must not fail this
            planner=planner, seed=seed, time_limit_s=2.0, range_m=1.5, engine=engine
        )
        if engine == "compiled":  # seed-determined, and no JIT time inside the budget
            opts = SamplingOptions(
                planner=planner, seed=seed, time_limit_s=60.0, range_m=1.5, max_iterations=4000
            )
        res = plan_among_circles(index, (0.8, 0.8), (11.2, 11.2), opts)
        for wp in (res.waypoints, res.raw_waypoints):  # every edge, before and after shortcuts
            assert tuple(wp[0]) == (0.8, 0.8) and tuple(wp[-1]) == (11.2, 11.2)
            exact = path_clearance(wp, c, r)
            assert exact >= MARGIN
            assert _brute_clearance(wp, c, r) >= MARGIN - 1e-12
            assert np.all(wp >= 0.0) and np.all(wp <= 12.0)
        assert res.min_clearance_m == pytest.approx(path_clearance(res.waypoints, c, r))
        assert res.length_m <= res.raw_length_m + 1e-9


def test_segment_check_is_exact_against_brute_force() -> None:
    c, r = _world(3, n=200)
    index = CircleIndex(c, r, MARGIN, (0.0, 0.0, 12.0, 12.0))
    rng = np.random.default_rng(0)
    for _ in range(400):
        a, b = rng.uniform(0, 12, 2), rng.uniform(0, 12, 2)
        if rng.random() < 0.3:
            b = a + rng.normal(0, 0.3, 2)
        exact = path_clearance(np.array([a, b]), c, r)
        assert index.segment_free(a[0], a[1], b[0], b[1]) == (exact >= MARGIN)


def test_typed_failures_and_fast_disconnection_proof() -> None:
    ring = np.array([[6 + 2 * math.cos(t), 6 + 2 * math.sin(t)] for t in np.arange(0, 6.283, 0.2)])
    radii = np.full(len(ring), 0.2)
    index = CircleIndex(ring, radii, MARGIN, (0.0, 0.0, 12.0, 12.0))
    with pytest.raises(NoPath, match="different free regions"):
        plan_among_circles(index, (1.0, 1.0), (6.0, 6.0), SamplingOptions(time_limit_s=30.0))
    with pytest.raises(StartInCollision):
        plan_among_circles(index, (8.0, 6.0), (1.0, 1.0))
    with pytest.raises(GoalInCollision, match="margin"):
        plan_among_circles(index, (1.0, 1.0), (6.0 + 2.0, 6.0 + 0.3))
    with pytest.raises(InvalidRequest):
        plan_among_circles(index, (-1.0, 1.0), (1.0, 2.0))
    with pytest.raises(InvalidRequest, match="unknown sampling planner"):
        SamplingOptions(planner="dijkstra")


def test_same_seed_and_iteration_budget_give_the_same_path() -> None:
    c, r = _world(5)
    index = CircleIndex(c, r, MARGIN, (0.0, 0.0, 12.0, 12.0))
    for planner in ("rrtstar", "rrt", "bitstar"):
        opts = SamplingOptions(planner=planner, seed=11, max_iterations=3000, time_limit_s=30.0)
        a = plan_among_circles(index, (0.8, 0.8), (11.2, 11.2), opts)
        b = plan_among_circles(index, (0.8, 0.8), (11.2, 11.2), opts)
        assert np.array_equal(a.raw_waypoints, b.raw_waypoints), planner
        assert np.array_equal(a.waypoints, b.waypoints), planner


def test_straight_line_when_free_and_no_circles() -> None:
    index = CircleIndex(np.zeros((0, 2)), np.zeros(0), MARGIN, (0.0, 0.0, 5.0, 5.0))
    res = plan_among_circles(index, (1.0, 1.0), (4.0, 3.0))
    assert res.waypoints.tolist() == [[1.0, 1.0], [4.0, 3.0]]
    assert math.isinf(res.min_clearance_m)


def _ompl_and_compiled(
    planner: str, seed: int, ompl_iterations: int, compiled_iterations: int
) -> tuple[float, float]:
    """Raw path lengths (m) of OMPL's and the compiled planner on one small world."""
    c, r = _world(10 + seed)
    index = CircleIndex(c, r, MARGIN, (0.0, 0.0, 12.0, 12.0))
    lengths = []
    for engine, iters in (("ompl", ompl_iterations), ("compiled", compiled_iterations)):
        opts = SamplingOptions(
            planner=planner,
            seed=seed,
            time_limit_s=60.0,
            max_iterations=iters,
            range_m=1.5,
            engine=engine,
            simplify=False,
        )
        res = plan_among_circles(index, (0.8, 0.8), (11.2, 11.2), opts)
        assert path_clearance(res.raw_waypoints, c, r) >= MARGIN
        lengths.append(res.raw_length_m)
    return lengths[0], lengths[1]


@pytest.mark.parametrize(
    ("planner", "ompl_iterations", "compiled_iterations", "tolerance"),
    [
        # the anytime planners, same iteration budget (BIT*: OMPL counts its own iterations,
        # ours counts edges taken off the queue, so ours gets a budget of the same order)
        ("rrtstar", 3000, 3000, 1.05),
        ("informed_rrtstar", 3000, 3000, 1.05),
        ("bitstar", 3000, 20000, 1.05),
        # first-solution planners: paths of the same quality, far from optimal on both sides
        ("rrt", 0, 0, 1.25),
        ("rrtconnect", 0, 0, 1.25),
    ],
)
def test_compiled_planner_cost_is_within_tolerance_of_ompls(
    planner: str, ompl_iterations: int, compiled_iterations: int, tolerance: float
) -> None:
    pairs = [_ompl_and_compiled(planner, s, ompl_iterations, compiled_iterations) for s in range(4)]
    ompl_mean = float(np.mean([o for o, _ in pairs]))
    ours_mean = float(np.mean([c for _, c in pairs]))
    assert ours_mean <= tolerance * ompl_mean, (planner, pairs)


@pytest.mark.parametrize("planner", ["rrtstar", "informed_rrtstar", "bitstar", "prmstar"])
def test_anytime_costs_only_fall_and_end_at_the_returned_path(planner: str) -> None:
    # The trace is the planners' own bookkeeping (RRT*: costs pushed down rewired subtrees);
    # the raw path's length is measured afresh from its points, so the two agree only when
    # the bookkeeping is right.
    c, r = _world(7)
    index = CircleIndex(c, r, MARGIN, (0.0, 0.0, 12.0, 12.0))
    opts = SamplingOptions(
        planner=planner, seed=3, time_limit_s=60.0, max_iterations=6000, range_m=1.5
    )
    res = plan_among_circles(index, (0.8, 0.8), (11.2, 11.2), opts)
    costs = [cost for _, cost in res.cost_trace]
    assert len(costs) >= 1
    assert all(b < a for a, b in itertools.pairwise(costs))
    assert costs[-1] == pytest.approx(res.raw_length_m, rel=1e-9)
    assert res.first_solution_ms is not None and res.first_solution_ms <= res.planning_time_ms


def test_compiled_planner_reports_timeout_when_its_budget_is_too_small() -> None:
    c, r = _world(5)
    index = CircleIndex(c, r, MARGIN, (0.0, 0.0, 12.0, 12.0))
    opts = SamplingOptions(planner="rrtconnect", max_iterations=1, time_limit_s=60.0)
    with pytest.raises(Timeout, match="1 iterations"):
        plan_among_circles(index, (0.8, 0.8), (11.2, 11.2), opts)
