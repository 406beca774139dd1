"""Safety layers: Nav2 inflation values, the strict margin, the thesis's boundary layers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from proto.messages import INSCRIBED_INFLATED_OBSTACLE, LETHAL_OBSTACLE, NO_INFORMATION
from services.mapper.costs import (
    CostParameterError,
    inflation_costs,
    layer_costs,
    near_obstacle_edge,
    obstacle_distance_m,
)
from services.mapper.maps import GridMap
from services.mapper.products import SafetySettings, build_costs


def test_inflation_matches_nav2_formula_around_one_obstacle():
    occ = np.zeros((41, 41), bool)
    occ[20, 20] = True
    res, r_in, r_inf, k = 0.05, 0.25, 0.8, 3.0
    c = inflation_costs(occ, res, r_in, r_inf, k)
    assert c[20, 20] == LETHAL_OBSTACLE
    for dx, dy in [(1, 0), (3, 4), (5, 0), (6, 0), (8, 6), (10, 0), (12, 9), (16, 0), (17, 0)]:
        d = math.hypot(dx, dy) * res
        if d <= r_in:
            want = INSCRIBED_INFLATED_OBSTACLE
        elif d <= r_inf:
            want = int(252 * math.exp(-k * (d - r_in)))
        else:
            want = 0
        assert c[20 + dy, 20 + dx] == want, (dx, dy)


def test_distance_transform_is_exact_euclidean():
    occ = np.zeros((30, 30), bool)
    occ[3, 4] = occ[25, 20] = True
    d = obstacle_distance_m(occ, 0.1)
    yy, xx = np.mgrid[0:30, 0:30]
    want = np.minimum(np.hypot(xx - 4, yy - 3), np.hypot(xx - 20, yy - 25)) * 0.1
    np.testing.assert_allclose(d, want, atol=1e-4)


def test_unknown_cells_get_their_cost_but_keep_inflation():
    occ = np.zeros((5, 20), bool)
    occ[:, 0] = True
    unknown = np.zeros_like(occ)
    unknown[:, 1] = unknown[:, 15] = True
    c255 = inflation_costs(occ, 0.1, 0.15, 0.5, 2.0, unknown=unknown)
    assert (c255[:, 15] == NO_INFORMATION).all() and (c255[:, 1] == NO_INFORMATION).all()
    c0 = inflation_costs(occ, 0.1, 0.15, 0.5, 2.0, unknown=unknown, unknown_cost=0)
    assert (c0[:, 1] == INSCRIBED_INFLATED_OBSTACLE).all()  # inflation reaches into unknown
    assert (c0[:, 15] == 0).all()


def test_edge_margin_is_exact_on_big_cells():
    # 1 m cells: a corridor cell beside a wall is 0.5 m from the wall's edge, its diagonal
    # neighbour sqrt(0.5^2 + 0.5^2) = 0.707 m from the corner.
    occ = np.zeros((5, 5), bool)
    occ[2, 2] = True
    near = near_obstacle_edge(occ, 1.0, 0.6)
    assert near[2, 3] and near[2, 1] and near[3, 2]
    assert not near[3, 3] and not near[1, 1]
    assert near_obstacle_edge(occ, 1.0, 0.71)[3, 3]


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from([0.05, 0.1, 0.2, 1.0]),
    st.sampled_from(["inflation", "layers"]),
)
def test_strict_margin_holds_against_whole_obstacle_squares(seed, res, method):
    rng = np.random.default_rng(seed)
    occ = rng.random((24, 24)) < 0.06
    grid = GridMap(occupancy=np.where(occ, 100, 0).astype(np.int8), resolution_m=res)
    s = SafetySettings(margin_m=0.35, cost_method=method)
    costs = build_costs(grid, s)
    passable = costs < INSCRIBED_INFLATED_OBSTACLE
    # Brute force: the distance from each passable cell centre to every occupied square.
    oy, ox = np.nonzero(occ)
    py, px = np.nonzero(passable)
    if len(ox) == 0 or len(px) == 0:
        return
    ex = np.maximum(np.abs(px[:, None] - ox[None, :]) - 0.5, 0.0)
    ey = np.maximum(np.abs(py[:, None] - oy[None, :]) - 0.5, 0.0)
    dmin = np.sqrt(ex**2 + ey**2).min(axis=1) * res
    assert dmin.min() >= 0.35 - 1e-9


def test_layer_costs_are_successive_8_connected_rings():
    occ = np.zeros((9, 9), bool)
    occ[4, 4] = True
    c = layer_costs(occ, [254, 100, 50])
    assert c[4, 4] == LETHAL_OBSTACLE
    assert c[5, 5] == 254 and c[3, 4] == 254  # layer 1 includes diagonals
    assert c[6, 6] == 100 and c[4, 2] == 100
    assert c[7, 4] == 50 and c[1, 1] == 50
    assert c[0, 0] == 0 and c[8, 4] == 0
    # Chebyshev rings: layer k is exactly the cells at Chebyshev distance k.
    yy, xx = np.mgrid[0:9, 0:9]
    cheb = np.maximum(abs(yy - 4), abs(xx - 4))
    assert set(np.unique(c[cheb == 2])) == {100}


def test_layers_with_unknown_and_bad_parameters():
    occ = np.zeros((4, 4), bool)
    unknown = np.zeros_like(occ)
    unknown[0, 3] = True
    c = layer_costs(occ, [10], unknown=unknown)
    assert c[0, 3] == NO_INFORMATION and c[1, 1] == 0
    with pytest.raises(CostParameterError, match="layer 1"):
        layer_costs(occ, [300])
    with pytest.raises(CostParameterError, match="inscribed_radius_m"):
        inflation_costs(occ, 0.05, 1.0, 0.5, 1.0)
    with pytest.raises(CostParameterError, match="resolution_m"):
        inflation_costs(occ, 0.0, 0.1, 0.5, 1.0)


def test_default_strict_layer_count_keeps_the_margin():
    s = SafetySettings(margin_m=0.35)
    assert s.strict_layers(0.05) == 7  # layer 8 is >= 7.5 cells = 0.375 m from any square
    assert s.strict_layers(1.0) == 0  # a 1 m corridor cell is 0.5 m from the wall
    assert SafetySettings(margin_m=0.35, margin_to_cell_edge=False).strict_layers(0.05) == 7
