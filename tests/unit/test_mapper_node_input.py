"""The mapper node's handling of bad sensor messages, without a bus: every kind is counted in the
node's values and logged once per source, and none reaches the voxel grid."""

from __future__ import annotations

import logging
import math

import numpy as np

from proto.arrays import Array
from proto.messages import Header, LaserScan, PointCloud, Pose3D
from services.mapper.node import Mapper, MapperConfig
from services.mapper.voxels import VoxelGrid
from tests.support import NodeStandIn


def make_mapper() -> Mapper:
    m = Mapper(NodeStandIn(), MapperConfig(), live=True)  # type: ignore[arg-type]
    m.live = VoxelGrid(200, 200, 0.05, -5.0, -5.0)
    return m


def cloud(points: np.ndarray, **pose: float) -> PointCloud:
    return PointCloud(
        header=Header(stamp_ns=5),
        sensor_pose=Pose3D(**pose),
        points=Array.from_numpy(np.asarray(points, np.float32), dtype="<f4"),
    )


def test_bad_clouds_are_counted_logged_once_per_kind_and_never_mapped(caplog):
    m = make_mapper()
    assert m.live is not None
    before = m.live.q.copy()
    bad = np.array([[np.nan, 0, 0], [np.inf, 1, 1], [1e30, 0, 0], [-2.0, 0.0, 0.0]])
    with caplog.at_level(logging.WARNING, logger="footpath.mapper"):
        for _ in range(3):
            m.on_depth(cloud(bad, z=1.0), "k")
            m.on_depth(cloud(np.zeros((0, 3)), z=1.0), "k")
            m.on_depth(cloud(np.array([[1.0, 0.0, -0.5]]), x=900.0, z=1.0), "k")
            m.on_cloud(cloud(bad[:3], z=1.0), "k")  # behind a lidar is no error
    v = m.node.values
    assert v["depth_invalid"] == 6 and v["depth_absurd"] == 6  # 1e30 and behind the camera
    assert v["depth_empty"] == 3 and v["depth_pose_rejected"] == 3
    assert v["cloud_invalid"] == 6 and v["cloud_absurd"] == 3
    np.testing.assert_array_equal(m.live.q, before)
    assert not m.dirty  # nothing to publish
    warned = [r.getMessage() for r in caplog.records]
    for key in ("depth_invalid", "depth_absurd", "depth_empty", "depth_pose_rejected"):
        assert sum(key in w for w in warned) == 1, warned
    assert sum("cloud_" in w for w in warned) == 2  # invalid, absurd


def test_a_malformed_or_empty_scan_is_counted_and_a_good_one_maps():
    m = make_mapper()
    assert m.live is not None
    wrong = LaserScan(ranges=Array.from_numpy(np.zeros((2, 3)), dtype="<f4"))
    m.on_scan(wrong, "k")
    m.on_scan(LaserScan(ranges=Array.from_numpy(np.zeros(0), dtype="<f4")), "k")
    assert m.node.values["scan_malformed"] == 1 and m.node.values["scan_empty"] == 1
    good = LaserScan(
        header=Header(stamp_ns=7),
        sensor_pose=Pose3D(z=0.5),
        angle_increment_rad=2 * math.pi / 90,
        range_min_m=0.1,
        ranges=Array.from_numpy(np.full(90, 2.0), dtype="<f4"),
    )
    m.on_scan(good, "k")
    assert m.dirty and m.data_stamp_ns == 7 and m.node.values["scans"] == 1
    assert (m.live.occupancy() >= 50).sum() > 0
