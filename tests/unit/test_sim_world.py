"""Worlds: shipped files, error messages with file and line, distances, rasters, map worlds."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from services.mapper.maps import GridMap, load_map
from sim.world import (
    InvalidWorld,
    available_worlds,
    load_world,
    occupied_boxes,
    parse_world,
    world_from_map,
)

SHIPPED = ("office", "forest", "maze", "corridor")
MARGIN_M = 0.35  # Table 4.1's safety margin


def test_the_four_worlds_ship() -> None:
    assert set(SHIPPED) <= set(available_worlds())


@pytest.mark.parametrize("name", SHIPPED)
def test_default_goal_is_reachable_with_the_safety_margin(name: str) -> None:
    w = load_world(name)
    assert w.goal is not None
    assert w.reachable(w.start[:2], w.goal, MARGIN_M), f"{name}: no route keeps {MARGIN_M} m"
    # The check is not vacuous: a margin wider than every gap blocks the route.
    assert not w.reachable(w.start[:2], w.goal, 1.0)


def test_forest_is_a_thousand_thin_poles_over_thirty_metres() -> None:
    w = load_world("forest")
    assert len(w.cylinders) == 1000 and len(w.boxes) == 0
    r = w.cylinders[:, 2]
    assert r.min() >= 0.05 and r.max() <= 0.1
    xy = w.cylinders[:, :2]
    assert np.ptp(xy[:, 0]) > 28 and np.ptp(xy[:, 1]) > 28
    # Deterministic: the same seed gives the same forest.
    assert np.array_equal(load_world("forest").cylinders, w.cylinders)


def test_office_route_needs_turns() -> None:
    """The straight line from start to goal is blocked, so the robot must turn."""
    w = load_world("office")
    assert w.goal is not None
    line = np.linspace(w.start[:2], w.goal, 400)
    assert (w.distance_to_obstacles(line) < 0).any()


def test_office_doors_are_wide_enough() -> None:
    w = load_world("office")
    # Door centres on the corridor walls (y = 6 and y = 8): free with 0.6 m clearance.
    doors = np.array([[3.2, 6.0], [10.5, 6.0], [17.2, 6.0], [4.7, 8.0], [15.7, 8.0]])
    assert (w.distance_to_obstacles(doors) >= 0.6 - 1e-9).all()


def test_distance_to_obstacles_is_exact() -> None:
    w = parse_world(
        """
        [robot]
        x = 0.0
        y = 0.0
        [[box]]
        center = [5.0, 0.0]
        size = [2.0, 1.0]
        yaw_deg = 90.0
        [[cylinder]]
        center = [0.0, 5.0]
        radius = 0.5
        """,
        "inline.toml",
    )
    pts = np.array([[3.0, 0.0], [5.0, 0.0], [0.0, 3.0], [0.0, 5.2], [5.5 + 3.0, 1.0 + 4.0]])
    d = w.distance_to_obstacles(pts)
    # The box is rotated 90°: it spans x 4.5..5.5, y -1..1.
    assert d[0] == pytest.approx(1.5)
    assert d[1] == pytest.approx(-0.5)  # inside: minus the depth to the nearest side
    assert d[2] == pytest.approx(1.5)
    assert d[3] == pytest.approx(-0.3)
    assert d[4] == pytest.approx(5.0)  # from the box corner (5.5, 1): a 3-4-5 triangle


def test_to_grid_marks_obstacles_and_not_free_space() -> None:
    w = load_world("corridor")
    g = w.to_grid(0.05)
    ix, iy = g.world_to_cell(np.array([[10.0, 0.3], [5.0, 0.9], [16.0, 1.45]]))
    occ = g.occupancy[iy, ix]
    assert occ.tolist() == [100, 0, 100]


# ------------------------------------------------------------------ malformed files


def _error(text: str, tmp_path: Path) -> str:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(InvalidWorld) as info:
        load_world(p)
    return str(info.value)


GOOD_HEAD = "[robot]\nx = 1.0\ny = 1.0\n"


def test_syntax_error_names_file_and_line(tmp_path: Path) -> None:
    msg = _error(GOOD_HEAD + "[[wall]]\nstart = [0.0, 0.0\nend = [1.0, 0.0]\n", tmp_path)
    assert msg.startswith(f"{tmp_path / 'bad.toml'}:6:")


def test_wrong_type_names_the_line_of_the_field(tmp_path: Path) -> None:
    text = GOOD_HEAD + (
        "[[wall]]\nstart = [0.0, 0.0]\nend = [1.0, 0.0]\n"
        '[[wall]]\nstart = [0.0, 0.0]\nend = [1.0, 0.0]\nthickness = "thick"\n'
    )
    msg = _error(text, tmp_path)
    assert msg.startswith(f"{tmp_path / 'bad.toml'}:10:"), msg
    assert "thickness" in msg


def test_negative_size_and_unknown_field_name_their_lines(tmp_path: Path) -> None:
    msg = _error(GOOD_HEAD + "[[cylinder]]\ncenter = [3.0, 3.0]\nradius = -0.5\n", tmp_path)
    assert ":6:" in msg and "radius" in msg
    msg = _error(
        GOOD_HEAD + "[[box]]\ncenter = [3.0, 3.0]\nsize = [1.0, 1.0]\ncolour = 3\n", tmp_path
    )
    assert ":7:" in msg and "colour" in msg


def test_missing_robot_and_start_inside_obstacle_are_reported(tmp_path: Path) -> None:
    msg = _error("[[cylinder]]\ncenter = [3.0, 3.0]\nradius = 0.5\n", tmp_path)
    assert "robot" in msg and msg.startswith(str(tmp_path / "bad.toml"))
    msg = _error("\n" + GOOD_HEAD + "[[cylinder]]\ncenter = [1.0, 1.0]\nradius = 0.5\n", tmp_path)
    assert ":2:" in msg and "inside an obstacle" in msg


def test_unknown_world_name_lists_the_shipped_ones() -> None:
    with pytest.raises(InvalidWorld, match="office"):
        load_world("no_such_world")


def test_impossible_forest_is_reported(tmp_path: Path) -> None:
    msg = _error(
        GOOD_HEAD + "[[poles]]\ncount = 5000\narea = [0.0, 0.0, 5.0, 5.0]\nmin_gap_m = 1.0\n",
        tmp_path,
    )
    assert ":4:" in msg and "could only place" in msg


# ------------------------------------------------------------------ map worlds


def _cover(rects: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    out = np.zeros(shape, dtype=np.int32)
    for c, r, w, h in rects:
        out[r : r + h, c : c + w] += 1
    return out


def test_occupied_boxes_cover_exactly_once_with_few_boxes() -> None:
    rng = np.random.default_rng(3)
    occ = np.zeros((60, 80), dtype=bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True  # walls
    for _ in range(12):
        x, y = rng.integers(2, 70), rng.integers(2, 50)
        occ[y : y + rng.integers(1, 8), x : x + rng.integers(1, 8)] = True
    rects = occupied_boxes(occ)
    cover = _cover(rects, occ.shape)
    assert np.array_equal(cover, occ.astype(np.int32))  # every occupied cell exactly once
    assert len(rects) < occ.sum() / 5  # walls and blocks become few boxes


def test_map_world_has_obstacles_exactly_at_occupied_cells(tmp_path: Path) -> None:
    occ = np.zeros((40, 50), dtype=np.int8)
    occ[:, 0] = occ[:, -1] = occ[0, :] = occ[-1, :] = 100
    occ[10:30, 20:23] = 100
    occ[5, 40] = 100  # a single cell
    occ[25:28, 35:45] = -1  # unknown stays free
    grid = GridMap(occupancy=occ, resolution_m=0.1, origin_x=-1.0, origin_y=2.0)
    w = world_from_map(grid)
    iy, ix = np.mgrid[0 : grid.height, 0 : grid.width]
    cx, cy = grid.cell_center(ix.ravel(), iy.ravel())
    d = w.distance_to_obstacles(np.column_stack([cx, cy])).reshape(occ.shape)
    # Occupied cell centres lie at least half a cell inside a box; free ones half a cell out.
    assert (d[occ == 100] <= -0.05 + 1e-9).all()
    assert (d[occ != 100] >= 0.05 - 1e-9).all()
    # The raster of the world is the map again.
    back = w.to_grid(0.1, grid.bounds())
    assert np.array_equal(back.occupied(), grid.occupied())
    assert len(w.boxes) <= 8
    # The start is free, far from everything.
    assert w.distance_to_obstacles(np.array([w.start[:2]]))[0] > 0.5


def test_rotated_ros_map_file_world(shared_data: Path) -> None:
    """nav2's test map has an origin yaw of 1 rad; obstacles must follow the rotation."""
    path = shared_data / "rosmaps" / "nav2_testmap" / "map.yaml"
    grid = load_map(path)
    w = load_world(path)
    occ = grid.occupied()
    iy, ix = np.nonzero(occ)
    cx, cy = grid.cell_center(ix, iy)
    d_occ = w.distance_to_obstacles(np.column_stack([cx, cy]))
    assert (d_occ < 0).all()
    fy, fx = np.nonzero(grid.free())
    fx_m, fy_m = grid.cell_center(fx, fy)
    d_free = w.distance_to_obstacles(np.column_stack([fx_m, fy_m]))
    assert (d_free >= grid.resolution_m / 2 - 1e-6).all()
    assert math.isclose(float(w.boxes[0, 4]), 1.0)


def test_npy_map_world_needs_and_uses_resolution(tmp_path: Path) -> None:
    occ = np.zeros((20, 20), dtype=bool)
    occ[5:8, 5:15] = True
    p = tmp_path / "map.npy"
    np.save(p, occ)
    with pytest.raises(InvalidWorld, match="resolution"):
        load_world(p)
    w = load_world(p, resolution_m=0.5, start=(1.0, 1.0))
    assert w.start == (1.0, 1.0, 0.0)
    # Rows 5..7 and columns 5..14 at 0.5 m: the block spans x 2.5..7.5, y 2.5..4.0.
    assert w.distance_to_obstacles(np.array([[5.0, 3.25]]))[0] == pytest.approx(-0.75)


def test_map_world_merges_along_columns_when_that_gives_fewer_boxes() -> None:
    occ = np.zeros((30, 30), dtype=np.int8)
    for k, col in enumerate(range(2, 28, 3)):  # vertical bars of different heights
        occ[2 : 5 + 2 * k, col] = 100
    grid = GridMap(occupancy=occ, resolution_m=0.1)
    w = world_from_map(grid, start=(0.05, 29 * 0.1))
    assert len(w.boxes) == 9  # one per bar (row merging would need many more)
    assert np.array_equal(w.to_grid(0.1, grid.bounds()).occupied(), grid.occupied())


def test_a_world_extends_another_with_its_people_and_its_own_name(tmp_path: Path) -> None:
    office, busy = load_world("office"), load_world("office_people")
    assert np.array_equal(busy.boxes, office.boxes)
    assert np.array_equal(busy.cylinders, office.cylinders)
    assert (busy.start, busy.goal) == (office.start, office.goal)
    assert busy.name == "office_people" and len(busy.people) == 4 and not office.people
    # A file beside the base adds its obstacles after the base's and replaces its goal.
    (tmp_path / "base.toml").write_text(
        "[robot]\nx = 0.0\ny = 0.0\n[goal]\nx = 5.0\ny = 0.0\n"
        '[[box]]\nname = "a"\ncenter = [2.0, 2.0]\nsize = [1.0, 1.0]\n'
    )
    (tmp_path / "more.toml").write_text(
        'extends = "base"\n[goal]\nx = 6.0\ny = 1.0\n'
        '[[box]]\nname = "b"\ncenter = [2.0, -2.0]\nsize = [1.0, 1.0]\n'
    )
    more = load_world(tmp_path / "more.toml")
    assert more.name == "more" and more.goal == (6.0, 1.0)
    assert [tuple(b[:2]) for b in more.boxes] == [(2.0, 2.0), (2.0, -2.0)]


def test_extending_a_missing_world_or_in_a_cycle_is_reported(tmp_path: Path) -> None:
    (tmp_path / "w.toml").write_text('extends = "nowhere"\n[robot]\nx = 0.0\ny = 0.0\n')
    with pytest.raises(InvalidWorld, match=r"w.toml:1: no world 'nowhere' to extend"):
        load_world(tmp_path / "w.toml")
    (tmp_path / "a.toml").write_text('extends = "b"\n[robot]\nx = 0.0\ny = 0.0\n')
    (tmp_path / "b.toml").write_text('extends = "a"\n')
    with pytest.raises(InvalidWorld, match=r"cycle"):
        load_world(tmp_path / "a.toml")
