"""A* core: Moving AI optimal lengths, equality with scipy's Dijkstra on cost grids, failures.

Uniform-cost grids are searched with JPS+ (`services.planner.jps`), graded ones with A*; both
must return the least cost of the same graph, so JPS+ is also checked against plain A*
(`jump_points=False`) and against every Moving AI scenario.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from services.mapper.maps import load_map
from services.planner.astar import (
    AStarGrid,
    AStarOptions,
    astar,
    occupancy_to_costs,
    path_length_cells,
    step_multipliers,
)
from services.planner.cli import read_scen, run_scenarios
from services.planner.errors import GoalInCollision, NoPath, StartInCollision

SQ2 = math.sqrt(2.0)


def _scipy_costs(costs: np.ndarray, opts: AStarOptions, start: tuple[int, int]) -> np.ndarray:
    """Independent reference: Dijkstra over the same 8-connected no-corner-cutting graph."""
    h, w = costs.shape
    mult = step_multipliers(costs, opts).astype(np.float64)
    ok = mult > 0
    rows, cols, vals = [], [], []
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dx == dy == 0:
                continue
            for y in range(h):
                for x in range(w):
                    nx, ny = x + dx, y + dy
                    if not (0 <= nx < w and 0 <= ny < h) or not (ok[y, x] and ok[ny, nx]):
                        continue
                    if dx and dy and not (ok[y, nx] and ok[ny, x]):
                        continue
                    rows.append(y * w + x)
                    cols.append(ny * w + nx)
                    vals.append((SQ2 if dx and dy else 1.0) * mult[ny, nx])
    graph = csr_matrix((vals, (rows, cols)), shape=(h * w, h * w))
    return dijkstra(graph, indices=start[1] * w + start[0]).reshape(h, w)


def _check_path(cells: np.ndarray, costs: np.ndarray, opts: AStarOptions) -> float:
    """The path is 8-connected, passable, never cuts a corner; returns its cost."""
    mult = step_multipliers(costs, opts).astype(np.float64)
    total = 0.0
    for (x0, y0), (x1, y1) in itertools.pairwise(cells):
        dx, dy = x1 - x0, y1 - y0
        assert max(abs(dx), abs(dy)) == 1
        assert mult[y1, x1] > 0
        if dx and dy:
            assert mult[y0, x1] > 0 and mult[y1, x0] > 0, "corner cut"
        total += (SQ2 if dx and dy else 1.0) * mult[y1, x1]
    return total


@pytest.mark.parametrize("landmarks", [16, 0], ids=["alt", "jps"])
def test_every_movingai_scenario_matches_its_optimal_length(
    shared_data: Path, landmarks: int
) -> None:
    # with landmarks the grid runs A* with ALT bounds; without, these uniform maps run JPS+
    files = sorted((shared_data / "movingai").glob("*.scen"))
    assert len(files) >= 20
    total = 0
    for scen in files:
        report = run_scenarios(load_map(scen.with_suffix(""), 1.0), read_scen(scen), landmarks)
        total += report["scenarios"]
        assert report["matched"] == report["scenarios"], (scen.name, report["mismatches"][:3])
    assert total > 30_000


@pytest.mark.parametrize("seed", range(6))
def test_astar_cost_equals_scipy_dijkstra_on_random_cost_grids(seed: int) -> None:
    rng = np.random.default_rng(seed)
    h, w = 23, 31
    costs = rng.integers(0, 253, (h, w)).astype(np.uint8)
    costs[rng.random((h, w)) < 0.2] = 254
    costs[rng.random((h, w)) < 0.05] = 253
    opts = AStarOptions(weight=float(rng.uniform(0.0, 10.0)))
    free = np.argwhere(step_multipliers(costs, opts) > 0)
    grid = AStarGrid(costs, opts)
    sy, sx = free[rng.integers(len(free))]
    ref = _scipy_costs(costs, opts, (int(sx), int(sy)))
    for _ in range(15):
        gy, gx = free[rng.integers(len(free))]
        if math.isinf(ref[gy, gx]):
            with pytest.raises(NoPath):
                grid.plan((int(sx), int(sy)), (int(gx), int(gy)))
            continue
        path = grid.plan((int(sx), int(sy)), (int(gx), int(gy)))
        assert path.cost == pytest.approx(ref[gy, gx], rel=1e-9, abs=1e-9)
        assert _check_path(path.cells, costs, opts) == pytest.approx(path.cost, rel=1e-9)
        assert tuple(path.cells[0]) == (sx, sy) and tuple(path.cells[-1]) == (gx, gy)


def test_landmarks_keep_costs_optimal_on_random_grids() -> None:
    rng = np.random.default_rng(7)
    costs = np.where(rng.random((40, 60)) < 0.3, 254, 0).astype(np.uint8)
    plain = AStarGrid(costs, AStarOptions(weight=0.0), jump_points=False)
    alt = AStarGrid(costs, AStarOptions(weight=0.0))
    alt.add_landmarks(6)
    free = np.argwhere(costs == 0)
    for _ in range(60):
        (sy, sx), (gy, gx) = free[rng.integers(len(free), size=2)]
        try:
            a = plain.plan((sx, sy), (gx, gy))
        except NoPath:
            with pytest.raises(NoPath):
                alt.plan((sx, sy), (gx, gy))
            continue
        b = alt.plan((sx, sy), (gx, gy))
        assert b.cost == pytest.approx(a.cost, abs=1e-9)
        assert b.expansions <= a.expansions


def test_no_corner_cutting_between_diagonal_obstacles() -> None:
    costs = np.zeros((3, 3), np.uint8)
    costs[1, 0] = costs[0, 1] = 254  # (0,0) touches (1,1) only through a corner
    with pytest.raises(NoPath):
        astar(costs, (0, 0), (1, 1))


def test_straight_and_diagonal_lengths() -> None:
    path = astar(np.zeros((10, 10), np.uint8), (0, 0), (9, 4), AStarOptions(weight=0.0))
    assert path.length == pytest.approx(5 + 4 * SQ2)
    assert path_length_cells(path.cells) == pytest.approx(path.length)


def test_typed_failures() -> None:
    costs = np.zeros((9, 9), np.uint8)
    costs[:, 4] = 254  # a wall splits the grid
    costs[2, 6] = 253
    with pytest.raises(StartInCollision):
        astar(costs, (4, 4), (0, 0))
    with pytest.raises(GoalInCollision, match="inscribed"):
        astar(costs, (7, 7), (6, 2))
    with pytest.raises(GoalInCollision):
        astar(costs, (7, 7), (4, 0))
    with pytest.raises(NoPath, match="not reachable"):
        astar(costs, (0, 0), (8, 8))
    assert NoPath.status == "no_path" and StartInCollision.status == "start_in_collision"


def test_start_in_inscribed_band_escapes_but_never_crosses_lethal() -> None:
    costs = np.zeros((12, 12), np.uint8)
    costs[:, 5] = 254
    costs[:, 4] = costs[:, 6] = 253  # inscribed band on both sides of the wall
    path = astar(costs, (4, 3), (0, 10))
    assert tuple(path.cells[0]) == (4, 3)
    assert all(costs[y, x] < 253 for x, y in path.cells[1:])
    with pytest.raises(NoPath):
        astar(costs, (4, 3), (10, 3))  # escaping does not open the wall
    with pytest.raises(StartInCollision):
        astar(costs, (4, 3), (0, 10), AStarOptions(escape_start=False))


def test_unknown_cells_configurable() -> None:
    costs = np.zeros((5, 9), np.uint8)
    costs[:, 4] = 255
    with pytest.raises(NoPath):
        astar(costs, (0, 2), (8, 2))
    path = astar(costs, (0, 2), (8, 2), AStarOptions(unknown_cost=100))
    assert path.length == pytest.approx(8.0)


def test_graded_costs_bend_the_path_and_weight_zero_ignores_them() -> None:
    costs = np.zeros((9, 21), np.uint8)
    costs[2:7, 8:13] = 252  # an expensive patch in the way
    straight = astar(costs, (0, 4), (20, 4), AStarOptions(weight=0.0))
    assert straight.length == pytest.approx(20.0)
    around = astar(costs, (0, 4), (20, 4), AStarOptions(weight=5.0))
    assert around.length > 20.0
    assert all(costs[y, x] == 0 for x, y in around.cells)


def test_thesis_variant_pays_max_occ_cost_and_reports_crossing_as_no_path() -> None:
    costs = np.zeros((7, 7), np.uint8)
    costs[3, 1:] = 254
    opts = AStarOptions(weight=0.0, variant="thesis")
    path = astar(costs, (6, 0), (6, 6), opts)  # goes round the wall's open end
    assert all(costs[y, x] == 0 for x, y in path.cells)
    # every cell is in the thesis graph, so diagonals may slip past a wall's corner
    assert path.length <= astar(costs, (6, 0), (6, 6), AStarOptions(0.0)).length
    costs[3, 0] = 254
    with pytest.raises(NoPath, match="MAX_OCC_COST"):
        astar(costs, (6, 0), (6, 6), opts)


def test_occupancy_to_costs() -> None:
    c = occupancy_to_costs(np.array([[True, False]]))
    assert c.dtype == np.uint8 and c.tolist() == [[254, 0]]


def _uses_jps(grid: AStarGrid) -> bool:
    return grid._jump is not None


def _random_uniform_grid(rng: np.random.Generator) -> tuple[np.ndarray, AStarOptions]:
    """A random obstacle grid (often touching the border) whose passable cells share a cost."""
    h, w = (int(v) for v in rng.integers(1, 36, 2))
    costs = np.where(rng.random((h, w)) < rng.uniform(0.0, 0.55), 254, 0).astype(np.uint8)
    if rng.random() < 0.3:  # one graded cost everywhere: still uniform, steps cost > length
        costs[costs == 0] = rng.integers(1, 253)
    if rng.random() < 0.2:  # walls along the border
        costs[:, int(rng.integers(w))] = 254
        costs[int(rng.integers(h)), :] = 254
    return costs, AStarOptions(weight=float(rng.uniform(0.0, 5.0)))


@pytest.mark.parametrize("seed", range(4))
def test_jps_costs_equal_plain_astar_on_uniform_grids(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    checked = 0
    for _ in range(60):
        costs, opts = _random_uniform_grid(rng)
        free = np.argwhere(costs <= 252)
        if len(free) == 0:
            continue
        jps, plain = AStarGrid(costs, opts), AStarGrid(costs, opts, jump_points=False)
        assert _uses_jps(jps) and not _uses_jps(plain)
        checked += _same_as_plain(jps, plain, costs, opts, free, rng, 12)
    assert checked > 300


def _same_as_plain(
    jps: AStarGrid,
    plain: AStarGrid,
    costs: np.ndarray,
    opts: AStarOptions,
    free: np.ndarray,
    rng: np.random.Generator,
    queries: int,
) -> int:
    """Random queries among `free` cells: `jps` finds a path exactly when `plain` A* does,
    of the same cost, valid and from start to goal; returns how many had a path."""
    found = 0
    for _ in range(queries):
        (sy, sx), (gy, gx) = free[rng.integers(len(free), size=2)]
        s, g = (int(sx), int(sy)), (int(gx), int(gy))
        try:
            ref = plain.plan(s, g)
        except NoPath:
            with pytest.raises(NoPath):
                jps.plan(s, g)
            continue
        got = jps.plan(s, g)
        assert got.cost == pytest.approx(ref.cost, rel=1e-12, abs=1e-12)
        assert _check_path(got.cells, costs, opts) == pytest.approx(got.cost, rel=1e-9)
        assert tuple(got.cells[0]) == s and tuple(got.cells[-1]) == g
        assert got.length == pytest.approx(path_length_cells(got.cells))
        found += 1
    return found


def test_jps_start_equals_goal_and_single_cell_grids() -> None:
    one = astar(np.zeros((1, 1), np.uint8), (0, 0), (0, 0))
    assert one.cells.tolist() == [[0, 0]] and one.cost == 0.0 and one.length == 0.0
    row = AStarGrid(np.zeros((1, 9), np.uint8))
    assert _uses_jps(row)
    assert row.plan((0, 0), (8, 0)).cost == pytest.approx(8.0)
    assert row.plan((4, 0), (4, 0)).cells.tolist() == [[4, 0]]
    col = np.zeros((7, 1), np.uint8)
    col[3, 0] = 254
    with pytest.raises(NoPath):
        astar(col, (0, 0), (0, 6))


def test_jps_is_used_only_where_costs_are_uniform() -> None:
    costs = np.zeros((20, 20), np.uint8)
    costs[5:15, 10] = 254
    assert _uses_jps(AStarGrid(costs))
    assert _uses_jps(AStarGrid(np.full((4, 4), 254, np.uint8))) is False  # nothing passable
    costs[2, 2] = 40  # one graded cell: the step cost varies, so plain A*
    assert not _uses_jps(AStarGrid(costs))
    assert _uses_jps(AStarGrid(costs, AStarOptions(weight=0.0)))  # weight 0: all cost 1
    thesis = AStarGrid(costs, AStarOptions(weight=0.0, variant="thesis"))
    assert not _uses_jps(thesis)  # obstacles are graph cells with a huge price


def test_jps_grid_escapes_and_restores_its_graph() -> None:
    # the escape search changes the graph (A*); later queries on the same grid use JPS+ again
    # and must see the original graph
    costs = np.zeros((30, 30), np.uint8)
    costs[:, 14] = 254
    costs[:, 13] = costs[:, 15] = 253
    costs[20, 13:16] = 0  # a gap in the wall
    grid, plain = AStarGrid(costs), AStarGrid(costs, jump_points=False)
    assert _uses_jps(grid)
    escaped = grid.plan((13, 5), (2, 5))  # from the inscribed band beside the wall
    assert all(costs[y, x] < 253 for x, y in escaped.cells[1:])
    assert escaped.cost == pytest.approx(plain.plan((13, 5), (2, 5)).cost, rel=1e-12)
    for s, g in (((2, 2), (27, 27)), ((12, 5), (16, 5)), ((0, 29), (29, 0))):
        assert grid.plan(s, g).cost == pytest.approx(plain.plan(s, g).cost, rel=1e-12)
    assert grid.passable((13, 5)) is False


def test_distances_from_a_jps_grid_equal_scipy() -> None:
    rng = np.random.default_rng(11)
    costs = np.where(rng.random((17, 23)) < 0.3, 254, 0).astype(np.uint8)
    opts = AStarOptions(weight=0.0)
    grid = AStarGrid(costs, opts)
    assert _uses_jps(grid)
    sy, sx = np.argwhere(costs == 0)[0]
    ref = _scipy_costs(costs, opts, (int(sx), int(sy)))
    np.testing.assert_allclose(grid.distances_from((int(sx), int(sy))), ref, rtol=1e-12)


@pytest.mark.parametrize("jump_points", [True, False])
def test_open_list_pool_grows_on_demand(jump_points: bool) -> None:
    rng = np.random.default_rng(5)
    costs = np.where(rng.random((60, 60)) < 0.2, 254, 0).astype(np.uint8)
    costs[0, 0] = costs[59, 59] = 0
    ref = AStarGrid(costs, jump_points=jump_points)
    small = AStarGrid(costs, jump_points=jump_points)
    small._pool_cap = 9  # far too small: the search reports it and is rerun with a larger pool
    try:
        expected = ref.plan((0, 0), (59, 59)).cost
    except NoPath:
        with pytest.raises(NoPath):
            small.plan((0, 0), (59, 59))
        return
    assert small.plan((0, 0), (59, 59)).cost == pytest.approx(expected, rel=1e-12)
    assert small._pool_cap > 9


@pytest.mark.parametrize("seed", range(3))
def test_astar_on_graded_grids_with_obstacles_on_the_border(seed: int) -> None:
    rng = np.random.default_rng(40 + seed)
    h, w = 19, 27
    costs = rng.integers(0, 253, (h, w)).astype(np.uint8)
    costs[rng.random((h, w)) < 0.25] = 254
    costs[0, :] = costs[:, -1] = 254
    costs[0, 3] = costs[5, -1] = 0  # passable cells on the border
    opts = AStarOptions(weight=float(rng.uniform(0.5, 8.0)))
    grid = AStarGrid(costs, opts)
    assert not _uses_jps(grid)
    for sx, sy in ((3, 0), (w - 1, 5)):
        if costs[sy, sx] > 252:
            continue
        ref = _scipy_costs(costs, opts, (sx, sy))
        for gy, gx in np.argwhere(np.isfinite(ref))[::7]:
            path = grid.plan((sx, sy), (int(gx), int(gy)))
            assert path.cost == pytest.approx(ref[gy, gx], rel=1e-9, abs=1e-9)
            assert _check_path(path.cells, costs, opts) == pytest.approx(path.cost, rel=1e-9)


def _maze(rng: np.random.Generator, cells_x: int, cells_y: int) -> np.ndarray:
    """A perfect maze (a spanning tree of corridors, 1-cell walls): one tree, no core."""
    h, w = 2 * cells_y + 1, 2 * cells_x + 1
    costs = np.full((h, w), 254, np.uint8)
    seen = np.zeros((cells_y, cells_x), bool)
    stack = [(0, 0)]
    seen[0, 0] = True
    costs[1, 1] = 0
    while stack:
        x, y = stack[-1]
        nbrs = [
            (x + dx, y + dy)
            for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))
            if 0 <= x + dx < cells_x and 0 <= y + dy < cells_y and not seen[y + dy, x + dx]
        ]
        if not nbrs:
            stack.pop()
            continue
        nx, ny = nbrs[int(rng.integers(len(nbrs)))]
        seen[ny, nx] = True
        costs[2 * ny + 1, 2 * nx + 1] = 0
        costs[y + ny + 1, x + nx + 1] = 0  # the wall cell between the two
        stack.append((nx, ny))
    return costs


def test_jps_dead_end_trees_on_a_comb_and_a_maze() -> None:
    rng = np.random.default_rng(21)
    comb = np.full((15, 21), 254, np.uint8)
    comb[7, 1:20] = 0  # a corridor (a tree itself) ...
    comb[2:13, 10] = 0  # ... crossed by another
    comb[2:5, 3:6] = 0  # a room (the core) ...
    comb[5:7, 4] = 0  # ... off the corridor
    for x in range(1, 20, 3):  # teeth: dead ends off the corridor
        comb[8:13, x] = 0
    maze = _maze(rng, 12, 9)
    for costs in (comb, maze):
        jps, plain = AStarGrid(costs), AStarGrid(costs, jump_points=False)
        assert _uses_jps(jps) and np.count_nonzero(jps._up >= -1) > 20  # cells pruned
        free = np.argwhere(costs == 0)
        # connected: every query has a path
        assert _same_as_plain(jps, plain, costs, AStarOptions(), free, rng, 150) == 150
    assert np.all(AStarGrid(maze)._up[AStarGrid(maze)._mult > 0] >= -1)  # a tree: no core
    split = maze.copy()
    split[:, 9] = 254  # cut the maze: tree-shaped pieces on both sides
    free = np.argwhere(split == 0)
    grid, plain = AStarGrid(split), AStarGrid(split, jump_points=False)
    _same_as_plain(grid, plain, split, AStarOptions(), free, rng, 60)
