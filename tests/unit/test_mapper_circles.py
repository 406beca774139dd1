"""Circle C-space: Algorithm 1 as the thesis states it, its safety fixes, and our cover."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.mapper.circles import (
    CircleParameterError,
    _set_bits,
    circle_metrics,
    cover_circles,
    thesis_circles,
)
from services.mapper.maps import load_map

ROS_MAPS = [
    "willow_garage",
    "brsu_c069",
    "mit_stata_basement",
    "mit_building_31",
    "levine",
    "nav2_tb3_sandbox",
    "nav2_depot",
    "nav2_warehouse",
    "aws_small_house",
    "nav2_testmap",
]


def squares_covered(occ, res, origin, centers, radii):
    """Independent check: every corner of every occupied square inside one same circle."""
    iy, ix = np.nonzero(occ)
    if len(ix) == 0:
        return np.zeros(0, bool)
    ok = np.zeros(len(ix), bool)
    for (cx, cy), r in zip(centers, radii, strict=True):
        inside = np.ones(len(ix), bool)
        for ox in (0, 1):
            for oy in (0, 1):
                x = origin[0] + (ix + ox) * res
                y = origin[1] + (iy + oy) * res
                inside &= np.hypot(x - cx, y - cy) <= r
        ok |= inside
    return ok


def test_single_component_follows_the_thesis_formula():
    occ = np.zeros((10, 10), bool)
    occ[5, 2:7] = True  # a 5x1 bar, the largest component ...
    occ[1:3, 1:3] = True  # ... and a 2x2 block, one circle at its centroid
    c, r = thesis_circles(occ, 1.0, r_th_m=0.0, r0_m=1.0, safe=False)
    # Bar: boundary points (every cell of a 1-wide bar) as circles of radius 1/2.
    bar = [(x + 0.5, 5.5) for x in range(2, 7)]
    block = (2.0, 2.0)  # centroid of cell centres (1.5, 1.5) .. (2.5, 2.5)
    got = {(round(x, 6), round(y, 6)): rr for (x, y), rr in zip(c, r, strict=True)}
    assert set(got) == {block, *bar}
    # 2x2: r_max = sqrt(0.5), plus max(2, 2) / (2 + 2) = 0.5.
    assert got[block] == pytest.approx(math.sqrt(0.5) + 0.5, abs=1e-5)
    assert got[bar[0]] == pytest.approx(0.5, abs=1e-5)


def test_threshold_radius_replaces_small_circles_with_r0():
    occ = np.zeros((6, 6), bool)
    occ[1, 1] = occ[4, 4] = occ[4, 3] = True
    _, r = thesis_circles(occ, 0.1, r_th_m=0.2, r0_m=0.3, safe=False)
    assert np.allclose(sorted(r), [0.3, 0.3, 0.3], atol=1e-5)


def test_faithful_radii_leave_corners_out_and_the_fix_covers_them():
    occ = np.zeros((12, 12), bool)
    occ[2:4, 2:4] = True  # largest component: all boundary points
    occ[7:10, 7] = True  # a 1x3 bar: r = 1 + 3/4 = 1.75 < corner distance sqrt(1.5^2+.5^2)
    occ[7:10, 9] = True
    c, r = thesis_circles(occ, 1.0, r_th_m=0.0, safe=False)
    m = circle_metrics(occ, ~occ, 1.0, (0.0, 0.0), c, r)
    assert m.coverage < 1.0
    c, r = thesis_circles(occ, 1.0, r_th_m=0.0, safe=True)
    assert circle_metrics(occ, ~occ, 1.0, (0.0, 0.0), c, r).coverage == 1.0
    assert squares_covered(occ, 1.0, (0.0, 0.0), c, r).all()


def test_thick_walls_interior_gets_circles_after_the_fix():
    occ = np.zeros((20, 20), bool)
    occ[2:18, 2:8] = True  # one thick component: boundary + interior
    c, r = thesis_circles(occ, 0.5, origin_xy=(-3.0, 1.0))
    assert squares_covered(occ, 0.5, (-3.0, 1.0), c, r).all()


random_maps = st.tuples(
    st.integers(0, 2**32 - 1),
    st.integers(4, 40),
    st.integers(4, 40),
    st.floats(0.02, 0.5),
    st.sampled_from([0.05, 0.1, 1.0]),
)


def _random_map(seed, h, w, density):
    rng = np.random.default_rng(seed)
    occ = rng.random((h, w)) < density
    if rng.random() < 0.5:  # add blobs and walls, not only speckle
        y, x = rng.integers(0, h), rng.integers(0, w)
        occ[y : y + rng.integers(1, 9), x : x + rng.integers(1, 9)] = True
        occ[rng.integers(0, h), :] = True
    return occ


@settings(max_examples=60, deadline=None)
@given(random_maps)
def test_both_methods_cover_every_occupied_square_on_random_maps(case):
    seed, h, w, density, res = case
    occ = _random_map(seed, h, w, density)
    origin = (-1.25, 3.5)
    for method in (thesis_circles, cover_circles):
        c, r = method(occ, res, origin)
        m = circle_metrics(occ, ~occ, res, origin, c, r)
        assert m.coverage == 1.0, method.__name__
        assert squares_covered(occ, res, origin, c, r).all(), method.__name__
        assert m.circles <= max(int(occ.sum()), 0) + (0 if method is cover_circles else h * w)


@settings(max_examples=25, deadline=None)
@given(random_maps, st.floats(0.0, 1.0))
def test_cover_with_a_budget_stays_within_it_and_complete(case, frac):
    seed, h, w, density, res = case
    occ = _random_map(seed, h, w, density)
    n = int(occ.sum())
    if n == 0:
        return
    budget = max(1, int(frac * n))
    c, r = cover_circles(occ, res, max_circles=budget)
    assert len(r) <= budget
    assert squares_covered(occ, res, (0.0, 0.0), c, r).all()


def test_yawed_origin_circles_stay_on_their_cells():
    occ = np.zeros((6, 8), bool)
    occ[1, 2] = occ[4, 6] = True
    yaw = 1.0
    for method in (thesis_circles, cover_circles):
        c, r = method(occ, 0.1, (2.0, 3.0), origin_yaw=yaw)
        m = circle_metrics(occ, ~occ, 0.1, (2.0, 3.0), c, r, origin_yaw=yaw)
        assert m.coverage == 1.0


@pytest.mark.parametrize("name", ROS_MAPS)
def test_cover_loses_at_most_half_the_free_space_of_algorithm_1(shared_data, name):
    g = load_map(shared_data / "rosmaps" / name / "map.yaml")
    occ, free = g.occupied(), g.free()
    origin = (g.origin_x, g.origin_y)
    results = {}
    for method in (thesis_circles, cover_circles):
        c, r = method(occ, g.resolution_m, origin, origin_yaw=g.origin_yaw)
        results[method.__name__] = circle_metrics(
            occ, free, g.resolution_m, origin, c, r, g.origin_yaw
        )
    thesis, cover = results["thesis_circles"], results["cover_circles"]
    assert thesis.coverage == 1.0 and cover.coverage == 1.0
    assert cover.free_space_lost <= 0.5 * thesis.free_space_lost
    assert cover.circles <= cover.occupied_cells


def test_metrics_count_free_area_and_reject_bad_input():
    occ = np.zeros((3, 3), bool)
    occ[1, 1] = True
    # One circle around the whole 3x3 block swallows all free area.
    m = circle_metrics(occ, ~occ, 1.0, (0.0, 0.0), [[1.5, 1.5]], [3.0])
    assert (m.coverage, m.free_space_lost, m.circles) == (1.0, 1.0, 1)
    m = circle_metrics(occ, ~occ, 1.0, (0.0, 0.0), np.zeros((0, 2)), np.zeros(0))
    assert (m.coverage, m.free_space_lost, m.uncovered_cells) == (0.0, 0.0, 1)
    with pytest.raises(CircleParameterError, match="radii"):
        circle_metrics(occ, ~occ, 1.0, (0.0, 0.0), [[0, 0]], [1.0, 2.0])
    with pytest.raises(CircleParameterError, match="slack_m"):
        cover_circles(occ, 1.0, slack_m=-1.0)
    c, r = cover_circles(np.zeros((3, 3), bool), 1.0)
    assert c.shape == (0, 2) and r.shape == (0,)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 255), st.integers(0, 255), st.integers(0, 1))
def test_cover_bit_set_sets_exactly_the_run(a: int, b: int, preset: int) -> None:
    # The cover marks covered cells in an int64 bit set; runs start and end on any bit of
    # any word (bit 63 included), and bits already set stay set.
    first, last = min(a, b), max(a, b)
    bits = np.full(4, -1 if preset else 0, np.int64)
    bits[1] = 0x5555555555555555  # a pattern inside the range and around it
    before = _unpack(bits)
    _set_bits(bits, first, last)
    expected = before.copy()
    expected[first : last + 1] = True
    assert np.array_equal(_unpack(bits), expected)


def _unpack(bits: np.ndarray) -> np.ndarray:
    return np.unpackbits(bits.view(np.uint8), bitorder="little").astype(bool)
