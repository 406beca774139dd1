"""Sampling planners among circles: exact strict safety, typed failures, determinism."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from services.planner.errors import GoalInCollision, InvalidRequest, NoPath, StartInCollision
from services.planner.sampling import (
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


@pytest.mark.parametrize("planner", SAMPLING_PLANNERS)
def test_every_planner_returns_strictly_safe_paths_on_random_worlds(planner: str) -> None:
    for seed in range(2):
        c, r = _world(seed)
        index = CircleIndex(c, r, MARGIN, (0.0, 0.0, 12.0, 12.0))
        opts = SamplingOptions(planner=planner, seed=seed, time_limit_s=0.3, range_m=1.5)
        res = plan_among_circles(index, (0.8, 0.8), (11.2, 11.2), opts)
        wp = res.waypoints
        assert tuple(wp[0]) == (0.8, 0.8) and tuple(wp[-1]) == (11.2, 11.2)
        exact = path_clearance(wp, c, r)
        assert exact >= MARGIN
        assert res.min_clearance_m == pytest.approx(exact)
        assert _brute_clearance(wp, c, r) >= MARGIN - 1e-12
        assert res.length_m <= res.raw_length_m + 1e-9
        assert np.all(wp >= 0.0) and np.all(wp <= 12.0)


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
