"""Map loading and saving: the real ROS maps, Moving AI maps, broken files, round trips."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from proto import codec, keys
from proto.messages import Header, OccupancyGrid
from services.mapper.maps import (
    GridMap,
    InvalidMap,
    from_message,
    load_map,
    movingai_cell,
    save_ros_map,
    to_message,
)

# (folder, width, height, resolution, origin x, y, yaw)
ROS_MAPS = [
    ("willow_garage", 1165, 945, 0.05, 0.0, 0.0, 0.0),
    ("brsu_c069", 576, 544, 0.05, -8.0, -8.0, 0.0),
    ("mit_stata_basement", 1730, 1300, 0.0504, 25.9, 48.5, 3.14),
    ("mit_building_31", 693, 648, 0.05, -26.0, -11.0, 0.0),
    ("levine", 2048, 2048, 0.05, -51.224998, -51.224998, 0.0),
    ("nav2_tb3_sandbox", 384, 384, 0.05, -10.0, -10.0, 0.0),
    ("nav2_depot", 604, 307, 0.05, 0.0, 0.0, 0.0),
    ("nav2_warehouse", 1006, 1674, 0.03, -15.1, -25.0, 0.0),
    ("aws_small_house", 500, 500, 0.05, -12.5, -12.5, 0.0),
    ("nav2_testmap", 10, 10, 0.1, 2.0, 3.0, 1.0),
]


@pytest.mark.parametrize(("name", "w", "h", "res", "ox", "oy", "oyaw"), ROS_MAPS)
def test_every_ros_map_loads_with_its_size_and_origin(shared_data, name, w, h, res, ox, oy, oyaw):
    g = load_map(shared_data / "rosmaps" / name / "map.yaml")
    assert (g.width, g.height) == (w, h)
    assert g.occupancy.dtype == np.int8
    assert g.resolution_m == pytest.approx(res)
    assert (g.origin_x, g.origin_y, g.origin_yaw) == pytest.approx((ox, oy, oyaw))
    assert g.occupied().sum() > 0 and g.free().sum() > 0
    assert set(np.unique(g.occupancy)) <= {-1, 0, 100}


def test_reference_map_matches_golden_occupancy(shared_data):
    folder = shared_data / "rosmaps" / "nav2_testmap"
    expected = np.loadtxt(folder / "expected_occupancy.txt", comments="#").astype(np.int8)
    g = load_map(folder / "map.yaml")
    np.testing.assert_array_equal(g.occupancy, expected)
    # The PGM copy of the same image gives the same grid.
    pgm = load_map(folder / "testmap.pgm", resolution_m=0.1)
    np.testing.assert_array_equal(pgm.occupancy, expected)


def test_threshold_edge_cases_of_real_maps(shared_data):
    # levine's outside grey 216 (p = 0.153) is free, so the map has no unknown cell.
    levine = load_map(shared_data / "rosmaps" / "levine" / "map.yaml")
    assert levine.unknown().sum() == 0
    # stata's RGB grey 204 (p = 0.2 > 0.196) is unknown: most of that map.
    stata = load_map(shared_data / "rosmaps" / "mit_stata_basement" / "map.yaml")
    assert stata.unknown().mean() > 0.5
    # building_31 has no unknown space at all and free outside.
    b31 = load_map(shared_data / "rosmaps" / "mit_building_31" / "map.yaml")
    assert b31.occupancy[0, 0] == 0 and b31.occupancy[-1, -1] == 0
    # depot (free_thresh 0.25) and warehouse (0.1) thresholds are read from the YAML.
    warehouse = load_map(shared_data / "rosmaps" / "nav2_warehouse" / "map.yaml")
    assert warehouse.unknown().sum() > 0


def test_image_row_order_is_flipped_to_bottom_first(tmp_path: Path):
    img = np.full((4, 3), 254, dtype=np.uint8)
    img[0, 2] = 0  # top-right pixel of the image is occupied
    cv2.imwrite(str(tmp_path / "m.png"), img)
    g = load_map(tmp_path / "m.png", resolution_m=0.5)
    assert g.occupancy[3, 2] == 100 and g.occupied().sum() == 1
    x, y = g.cell_center(2, 3)
    assert (x, y) == pytest.approx((1.25, 1.75))
    assert g.world_to_cell((1.25, 1.75)) == (2, 3)


def test_world_to_cell_honours_origin_yaw():
    g = GridMap(
        occupancy=np.zeros((4, 6), np.int8),
        resolution_m=0.1,
        origin_x=2.0,
        origin_y=3.0,
        origin_yaw=math.pi / 2,
    )
    x, y = g.cell_center(1, 2)
    # +ix runs along map +y, +iy along map -x when yaw = 90 degrees.
    assert (x, y) == pytest.approx((2.0 - 0.25, 3.0 + 0.15))
    assert g.world_to_cell((x, y)) == (1, 2)
    ix, iy = np.meshgrid(np.arange(6), np.arange(4))
    cx, cy = g.cell_center(ix.ravel(), iy.ravel())
    jx, jy = g.world_to_cell(np.column_stack([cx, cy]))
    np.testing.assert_array_equal(jx, ix.ravel())
    np.testing.assert_array_equal(jy, iy.ravel())


def test_movingai_map_and_scenario_coordinates(shared_data):
    path = shared_data / "movingai" / "maze-32-32-2.map"
    g = load_map(path)
    assert (g.width, g.height, g.resolution_m) == (32, 32, 1.0)
    rows = path.read_text().splitlines()[4:]
    # File row 0 is the top: it becomes GridMap row H-1.
    for y in (0, 5, 31):
        for x in (0, 7, 31):
            ix, iy = movingai_cell(g, x, y)
            assert g.occupancy[iy, ix] == (100 if rows[y][x] in "@OTW" else 0)
    assert load_map(path, resolution_m=0.25).resolution_m == 0.25


def test_movingai_crlf_and_no_final_newline(shared_data):
    g = load_map(shared_data / "movingai" / "Berlin_0_256.map")
    assert (g.width, g.height) == (256, 256)


def _write(p: Path, text: str) -> Path:
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("type octile\nheight 2\nwidth 3\nmap\n...\n..\n", "characters"),
        ("type octile\nheight 3\nwidth 3\nmap\n...\n...\n", "rows"),
        ("type octile\nheight x\nwidth 3\nmap\n...\n", "integers"),
        ("type octile\nwidth 3\nmap\n...\n", "header"),
        ("type octile\nheight 1\nwidth 3\nmap\n.Q.\n", "terrain"),
    ],
)
def test_broken_movingai_maps_raise_naming_file_and_problem(tmp_path, text, problem):
    p = _write(tmp_path / "bad.map", text)
    with pytest.raises(InvalidMap, match=problem) as err:
        load_map(p)
    assert str(p) in str(err.value)


def _ros(tmp_path: Path, body: str, image: bool = True) -> Path:
    if image:
        cv2.imwrite(str(tmp_path / "m.pgm"), np.full((3, 3), 254, np.uint8))
    return _write(tmp_path / "map.yaml", body)


GOOD = "image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"


@pytest.mark.parametrize(
    ("body", "image", "problem"),
    [
        (GOOD, False, "does not exist"),
        (GOOD + "mode: fancy\n", True, "unknown mode"),
        (GOOD + "occupied_thresh: high\n", True, "occupied_thresh"),
        (GOOD + "free_thresh: [1]\n", True, "free_thresh"),
        ("image: m.pgm\norigin: [0, 0, 0]\n", True, "resolution"),
        ("image: m.pgm\nresolution: 0.05\norigin: [0, 0]\n", True, "origin"),
        ("image: m.pgm\nresolution: -1\norigin: [0, 0, 0]\n", True, "positive"),
        ("resolution: 0.05\norigin: [0, 0, 0]\n", True, "image"),
        ("image: [unclosed\n", True, "YAML"),
        (GOOD + "negate: 2\n", True, "negate"),
    ],
)
def test_broken_ros_maps_raise_naming_file_and_problem(tmp_path, body, image, problem):
    p = _ros(tmp_path, body, image)
    with pytest.raises(InvalidMap, match=problem) as err:
        load_map(p)
    assert str(p) in str(err.value)


def test_unreadable_image_and_missing_resolution(tmp_path):
    _write(tmp_path / "m.pgm", "not an image")
    p = _write(tmp_path / "map.yaml", GOOD)
    with pytest.raises(InvalidMap, match="cannot read the image"):
        load_map(p)
    cv2.imwrite(str(tmp_path / "x.png"), np.zeros((2, 2), np.uint8))
    with pytest.raises(InvalidMap, match="resolution_m"):
        load_map(tmp_path / "x.png")
    with pytest.raises(InvalidMap, match="no such map file"):
        load_map(tmp_path / "absent.yaml")


def test_modes_negate_and_colour(tmp_path):
    # Pixel values 0, 100, 128, 255 in one row; BGR copies of them for the colour test.
    row = np.array([[0, 100, 128, 255]], np.uint8)
    cv2.imwrite(str(tmp_path / "m.png"), row)
    base = "image: m.png\nresolution: 1\norigin: [0, 0, 0]\n"
    tri = load_map(_write(tmp_path / "t.yaml", base + "negate: 0\n")).occupancy[0]
    assert list(tri) == [100, -1, -1, 0]  # p = 1, 0.61, 0.498, 0
    neg = load_map(_write(tmp_path / "n.yaml", base + "negate: 1\n")).occupancy[0]
    assert list(neg) == [0, -1, -1, 100]
    sc = load_map(_write(tmp_path / "s.yaml", base + "mode: scale\n")).occupancy[0]
    assert sc[0] == 100 and sc[3] == 0
    assert sc[1] == round((155 / 255 - 0.196) / (0.65 - 0.196) * 100)
    raw = load_map(_write(tmp_path / "r.yaml", base + "mode: raw\n")).occupancy[0]
    assert list(raw) == [0, 100, -1, -1]
    colour = np.dstack([row, row, row])
    colour[0, 1] = (0, 0, 255)  # mean 85 -> p = 0.667 > 0.65: occupied
    cv2.imwrite(str(tmp_path / "c.png"), colour)
    col = load_map(tmp_path / "c.png", resolution_m=1.0).occupancy[0]
    assert list(col) == [100, 100, -1, 0]


def test_npy_maps(tmp_path):
    a = np.zeros((3, 4), bool)
    a[0, 1] = True
    np.save(tmp_path / "b.npy", a)
    g = load_map(tmp_path / "b.npy", resolution_m=0.2)
    assert g.occupancy[0, 1] == 100 and g.occupied().sum() == 1
    np.save(tmp_path / "f.npy", np.array([[0.0, np.nan, 0.9]]))
    assert list(load_map(tmp_path / "f.npy", resolution_m=1).occupancy[0]) == [0, -1, 90]
    np.save(tmp_path / "i.npy", np.array([[0, 300]]))
    with pytest.raises(InvalidMap, match=r"-1\.\.100"):
        load_map(tmp_path / "i.npy", resolution_m=1)


@pytest.mark.parametrize("mode", ["trinary", "raw"])
def test_save_ros_map_round_trip(tmp_path, shared_data, mode):
    g = load_map(shared_data / "rosmaps" / "nav2_testmap" / "map.yaml")
    occ = g.occupancy.copy()
    occ[0, :3] = -1
    g2 = GridMap(
        occupancy=occ, resolution_m=0.1, origin_x=2.0, origin_y=3.0, origin_yaw=1.0, source="x"
    )
    save_ros_map(g2, tmp_path / "out" / "saved.yaml", mode=mode)
    back = load_map(tmp_path / "out" / "saved.yaml")
    np.testing.assert_array_equal(back.occupancy, occ)
    assert (back.origin_x, back.origin_y, back.origin_yaw, back.resolution_m) == (2, 3, 1, 0.1)


def test_message_round_trip_through_the_wire_codec():
    occ = np.array([[-1, 0, 100], [50, 0, 0]], np.int8)
    g = GridMap(occupancy=occ, resolution_m=0.05, origin_x=-1.0, origin_y=2.0, origin_yaw=0.5)
    msg = to_message(g, Header(stamp_ns=7))
    key = keys.GRID.key()
    wire = codec.decode(key, codec.encode(msg))
    assert isinstance(wire, OccupancyGrid)
    back = from_message(wire)
    np.testing.assert_array_equal(back.occupancy, occ)
    assert (back.origin_x, back.origin_y, back.origin_yaw) == (-1.0, 2.0, 0.5)
    assert wire.header.stamp_ns == 7


def test_gridmap_rejects_bad_values():
    with pytest.raises(InvalidMap, match="int8"):
        GridMap(occupancy=np.zeros((2, 2), np.int16), resolution_m=1.0)
    with pytest.raises(InvalidMap, match=r"-1\.\.100"):
        GridMap(occupancy=np.full((2, 2), -5, np.int8), resolution_m=1.0)
    with pytest.raises(InvalidMap, match="positive"):
        GridMap(occupancy=np.zeros((2, 2), np.int8), resolution_m=0.0)
