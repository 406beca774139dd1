"""The mapper as real processes on a real router: static map serving (with its height grid),
live scans, clouds and depth clouds into the height-aware grid and the height grid, bad sensor
data counted, and the `footpath map` command."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from proto import keys
from proto.arrays import Array
from proto.messages import (
    INSCRIBED_INFLATED_OBSTACLE,
    LETHAL_OBSTACLE,
    CircleSet,
    CostGrid,
    Diagnostics,
    Header,
    HeightGrid,
    LaserScan,
    OccupancyGrid,
    PointCloud,
    Pose3D,
)
from services.mapper.maps import from_message, load_map
from services.runtime.node import Node
from tests import support
from tests.support import python_process, stop_process, wait_for
from tests.unit.test_mapper_voxels import depth_camera_points


def _fetch_all(node: Node, timeout_s: float = 20.0) -> dict[str, object]:
    got: dict[str, object] = {}

    def ready() -> bool:
        for t in (keys.GRID, keys.COSTMAP, keys.CIRCLES):
            if t.name not in got:
                msg = node.fetch(t, timeout_s=0.5)
                if msg is not None:
                    got[t.name] = msg
        return len(got) == 3

    wait_for(ready, timeout_s, "the mapper's latched grid, costmap and circles")
    return got


def test_static_map_is_served_to_late_joiners(router_endpoint, shared_data):
    yaml_path = shared_data / "rosmaps" / "nav2_testmap" / "map.yaml"
    proc = python_process(
        [
            "-m",
            "services.mapper",
            "--connect",
            router_endpoint,
            "--set",
            f"map_file={json.dumps(str(yaml_path))}",
            "--set",
            "circle_method=thesis",
        ]
    )
    try:
        with Node("mapwait", support.runtime_for(router_endpoint)) as node:
            got = _fetch_all(node)
        grid, costs, circles = got["grid"], got["costmap"], got["circles"]
        assert isinstance(grid, OccupancyGrid) and isinstance(costs, CostGrid)
        assert isinstance(circles, CircleSet)
        expected = load_map(yaml_path)
        np.testing.assert_array_equal(from_message(grid).occupancy, expected.occupancy)
        assert (grid.origin.x, grid.origin.y, grid.origin.yaw) == (2.0, 3.0, 1.0)
        c = costs.data.to_numpy((10, 10))
        assert (c[expected.occupied()] == LETHAL_OBSTACLE).all()
        # 0.1 m cells, margin 0.35 m: every free cell within 3 cells of a wall is >= 253.
        assert (c[expected.free()] >= INSCRIBED_INFLATED_OBSTACLE).any()
        assert costs.source_stamp_ns == grid.header.stamp_ns
        assert circles.method == "thesis" and circles.margin_m == 0.35
        assert circles.centers.to_numpy((None, 2)).shape[0] == circles.radii.shape[0] > 0
        # A map file has no heights: its obstacles stand to the band's top, the rest is 0.
        with Node("mapwait2", support.runtime_for(router_endpoint)) as node:
            hg = node.fetch(keys.HEIGHT, timeout_s=10)
        assert isinstance(hg, HeightGrid) and hg.source_stamp_ns == grid.header.stamp_ns
        h = hg.heights_m()
        assert h.shape == (10, 10) and hg.band_max_m == 1.65
        assert (np.abs(h[expected.occupied()] - hg.band_max_m) < 1e-6).all()
        assert (h[~expected.occupied()] == 0).all()
    finally:
        assert stop_process(proc) == 0


def test_static_mode_rejects_a_broken_map(router_endpoint, tmp_path):
    bad = tmp_path / "bad.map"
    bad.write_text("type octile\nheight 2\nwidth 2\nmap\n..\n")
    proc = python_process(
        [
            "-m",
            "services.mapper",
            "--connect",
            router_endpoint,
            "--set",
            f"map_file={json.dumps(str(bad))}",
        ]
    )
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert b"bad.map" in out and b"rows" in out


def test_live_mode_builds_the_map_from_scans_and_clouds():
    # A router of its own: the module's router keeps the last map of the tests before.
    with support.router() as router_endpoint:
        _live_mode_builds_the_map(router_endpoint)


def _live_mode_builds_the_map(router_endpoint):
    proc = python_process(
        [
            "-m",
            "services.mapper",
            "--connect",
            router_endpoint,
            "--set",
            "width_m=10.0",
            "--set",
            "height_m=10.0",
            "--set",
            "origin_x=-5.0",
            "--set",
            "origin_y=-5.0",
            "--set",
            "publish_period_s=0.2",
        ]
    )
    try:
        with Node("mapfeed", support.runtime_for(router_endpoint)) as node:
            grids: list[OccupancyGrid] = []
            costs: list[CostGrid] = []
            circles: list[CircleSet] = []
            node.subscribe(keys.GRID, lambda m, k: grids.append(m), mode="queue", fetch_latest=True)
            node.subscribe(keys.COSTMAP, lambda m, k: costs.append(m), mode="queue")
            node.subscribe(keys.CIRCLES, lambda m, k: circles.append(m), mode="queue")
            scan_pub = node.publisher(keys.SCAN)
            cloud_pub = node.publisher(keys.CLOUD)
            # The mapper first publishes an empty (all unknown) live grid.
            node.spin(until=lambda: bool(grids), timeout_s=30)
            assert grids and (grids[0].data.to_numpy((200, 200)) == -1).all()
            n = 360
            ang = np.arange(n) * (2 * math.pi / n)
            with np.errstate(divide="ignore"):
                r = np.minimum(np.abs(2.0 / np.cos(ang)), np.abs(3.0 / np.sin(ang))) - 0.01
            scan = LaserScan(
                sensor_pose=Pose3D(x=0.0, y=0.0, z=0.3),
                angle_min_rad=0.0,
                angle_increment_rad=2 * math.pi / n,
                range_min_m=0.05,
                range_max_m=20.0,
                ranges=Array.from_numpy(r, dtype="<f4"),
            )
            # A cloud point on a pillar at (0, 1.5), 1 m high, and one on the floor.
            cloud = PointCloud(
                sensor_pose=Pose3D(x=0.0, y=0.0, z=1.0),
                points=Array.from_numpy(np.array([[0.0, 1.5, 0.0], [1.0, 0.0, -1.0]]), dtype="<f4"),
            )

            def built() -> bool:
                scan_pub.put(scan)
                cloud_pub.put(cloud)
                node.spin_once(0.2)
                if not grids:
                    return False
                g = from_message(grids[-1])
                wall = g.world_to_cell((1.98, 0.0))
                pillar = g.world_to_cell((0.0, 1.5))
                return bool(
                    g.occupancy[wall[1], wall[0]] >= 50 and g.occupancy[pillar[1], pillar[0]] >= 50
                )

            wait_for(built, 30, "a live grid with the scan's walls and the cloud's pillar")
            stamp = grids[-1].header.stamp_ns

            def products_of(msgs: list) -> list:
                return [m for m in msgs if m.source_stamp_ns >= stamp]

            node.spin(until=lambda: bool(products_of(costs) and products_of(circles)), timeout_s=10)
        g = from_message(grids[-1])
        floor = g.world_to_cell((1.0, 0.0))
        assert 0 <= g.occupancy[floor[1], floor[0]] < 50  # the floor point never marks
        outside = g.world_to_cell((4.0, 4.0))
        assert g.occupancy[outside[1], outside[0]] == -1
        c = products_of(costs)[-1].data.to_numpy((200, 200))
        assert c[outside[1], outside[0]] == 0  # unknown is plannable in live mode
        assert (c == LETHAL_OBSTACLE).any()
        assert products_of(circles)[-1].radii.shape[0] > 0
    finally:
        assert stop_process(proc) == 0


def test_live_mode_maps_a_low_box_from_depth_clouds_and_publishes_its_height():
    with support.router() as router_endpoint:
        _depth_into_height_grid(router_endpoint)


def _depth_into_height_grid(router_endpoint):
    proc = python_process(
        [
            "-m",
            "services.mapper",
            "--connect",
            router_endpoint,
            "--set",
            "width_m=10.0",
            "--set",
            "height_m=10.0",
            "--set",
            "publish_period_s=0.2",
        ]
    )
    try:
        with Node("depthfeed", support.runtime_for(router_endpoint)) as node:
            grids: list[OccupancyGrid] = []
            heights: list[HeightGrid] = []
            diags: list[Diagnostics] = []
            node.subscribe(keys.GRID, lambda m, k: grids.append(m), mode="queue", fetch_latest=True)
            node.subscribe(keys.HEIGHT, lambda m, k: heights.append(m), mode="queue")
            node.subscribe(keys.diagnostics("mapper"), lambda m, k: diags.append(m), mode="queue")
            depth_pub = node.publisher(keys.DEPTH)
            scan_pub = node.publisher(keys.SCAN)
            node.spin(until=lambda: bool(grids), timeout_s=30)
            # A 0.2 m box 1.2-1.6 m ahead of a camera 1 m up pitched 50 deg down, and a 2-D
            # scan 0.5 m up that passes over it to a wall 3 m away.
            box = (1.2, -0.2, 1.6, 0.2, 0.2)
            cam = (0.0, 0.0, 1.0, 0.0, math.radians(50), 0.0)
            pts = depth_camera_points([box], cam, cols=160, rows=120)
            depth = PointCloud(
                header=Header(stamp_ns=1_000),
                sensor_pose=Pose3D(x=0.0, y=0.0, z=1.0, pitch=math.radians(50)),
                points=Array.from_numpy(pts, dtype="<f4"),
            )
            scan = LaserScan(
                header=Header(stamp_ns=2_000),
                sensor_pose=Pose3D(x=0.0, y=0.0, z=0.5),
                angle_min_rad=-0.5,
                angle_increment_rad=0.01,
                range_min_m=0.05,
                range_max_m=20.0,
                ranges=Array.from_numpy(np.full(101, 3.0), dtype="<f4"),
            )
            bad = np.array([[np.nan, 0, 0], [1e30, 0, 0], [-1.0, 0.0, 0.0]], np.float32)
            garbage = PointCloud(
                sensor_pose=Pose3D(z=1.0), points=Array.from_numpy(bad, dtype="<f4")
            )
            empty = PointCloud(points=Array.from_numpy(np.zeros((0, 3)), dtype="<f4"))
            off_map = PointCloud(
                sensor_pose=Pose3D(x=500.0, z=1.0), points=Array.from_numpy(pts, dtype="<f4")
            )
            for msg in (garbage, empty, off_map):
                depth_pub.put(msg)

            def box_seen() -> bool:
                depth_pub.put(depth)
                scan_pub.put(scan)
                node.spin_once(0.2)
                if not grids or not heights:
                    return False
                g = from_message(grids[-1])
                ix, iy = g.world_to_cell((1.4, 0.0))
                h = heights[-1].heights_m()
                return bool(g.occupancy[iy, ix] >= 50 and h[iy, ix] > 0)

            wait_for(box_seen, 30, "the depth camera's low box in the grid and the height grid")
            for _ in range(20):  # the scan keeps sweeping over the box
                scan_pub.put(scan)
                node.spin_once(0.05)
            stamp = grids[-1].header.stamp_ns
            node.spin(
                until=lambda: (
                    any(h.source_stamp_ns > stamp for h in heights)
                    and any("depth_absurd" in d.values for d in diags)
                ),
                timeout_s=10,
            )
        g = from_message(grids[-1])
        hg = heights[-1]
        assert hg.source_stamp_ns == grids[-1].header.stamp_ns
        assert (hg.band_min_m, hg.band_max_m, hg.voxel_m) == (0.05, 1.65, 0.05)
        assert (hg.origin.x, hg.origin.y, hg.resolution_m) == (-5.0, -5.0, 0.05)
        h = hg.heights_m()
        ix, iy = g.world_to_cell((1.4, 0.0))
        assert g.occupancy[iy, ix] >= 50 and 0.2 <= h[iy, ix] <= 0.25 + 1e-6
        # The floor before the box and the scan's room: known free, height 0.
        fx, fy = g.world_to_cell((0.9, 0.0))
        assert 0 <= g.occupancy[fy, fx] < 50 and h[fy, fx] == 0
        wx, wy = g.world_to_cell((2.99, 0.0))
        assert g.occupancy[wy, wx] >= 50 and h[wy, wx] == pytest.approx(0.55)
        assert ((h > 0) == (g.occupancy >= 50)).all()
        # The bad clouds were counted, not mapped.
        v = diags[-1].values
        assert v["depth_invalid"] >= 1 and v["depth_absurd"] >= 2
        assert v["depth_empty"] >= 1 and v["depth_pose_rejected"] >= 1
    finally:
        assert stop_process(proc) == 0


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", "map", *args],
        cwd=support.ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_footpath_map_json_and_picture(shared_data, tmp_path: Path):
    png = tmp_path / "house.png"
    res = _cli(
        str(shared_data / "rosmaps" / "aws_small_house" / "map.yaml"),
        "--json",
        "--png",
        str(png),
        "--circles",
        "both",
    )
    assert res.returncode == 0, res.stderr
    rep = json.loads(res.stdout)
    assert (rep["width"], rep["height"], rep["resolution"]) == (500, 500, 0.05)
    assert rep["occupied"] + rep["free"] + rep["unknown"] == 500 * 500
    for m in ("thesis", "cover"):
        assert set(rep["methods"][m]) >= {"circles", "coverage", "free_space_lost", "time_ms"}
        assert rep["methods"][m]["coverage"] == 1.0
    assert rep["methods"]["cover"]["free_space_lost"] < rep["methods"]["thesis"]["free_space_lost"]
    img = cv2.imread(str(png))
    assert img is not None and img.shape[:2] == (1000, 1000)  # 500 px blown up 2x
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 5


def test_footpath_map_text_and_errors(shared_data, tmp_path: Path):
    res = _cli(str(shared_data / "movingai" / "arena.map"), "--resolution", "0.5")
    assert res.returncode == 0, res.stderr
    assert "49 x 49 cells of 0.5 m" in res.stdout and "cover" in res.stdout
    res = _cli(str(tmp_path / "missing.yaml"))
    assert res.returncode == 1 and "missing.yaml" in res.stderr
