"""Foxglove export: every message valid against Foxglove's official JSON schemas, read back.

The official schemas come from the `@foxglove/schemas` npm package (version pinned below),
fetched with `npm pack` into the user's cache on first use and never committed; `node` turns
its generated JSON-schema module into one JSON file. The file is validated with `jsonschema`.
"""

from __future__ import annotations

import base64
import json
import math
import os
import shutil
import subprocess
import tarfile
from collections import Counter
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from proto import keys
from proto.arrays import Array
from proto.messages import (
    CircleSet,
    ContactEvent,
    Header,
    HeightGrid,
    LaserScan,
    OccupancyGrid,
    Odometry,
    PointCloud,
    Pose2D,
    Pose3D,
)
from proto.messages import Path as PathMsg
from services.export import cli, foxglove
from services.viz import events
from services.viz.synthetic import MissionSpec, write_mission

FOXGLOVE_SCHEMAS_NPM = "@foxglove/schemas@2.1.0"  # the version these tests ran against
CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "footpath"
# Foxglove's schemas of the types the export writes, by schema name.
EXPORTED = (
    "FrameTransforms",
    "PoseInFrame",
    "PosesInFrame",
    "Grid",
    "SceneUpdate",
    "LaserScan",
    "PointCloud",
    "Log",
)


def fetch_official_schemas() -> dict[str, Any]:
    """Foxglove's JSON schemas {name: schema} from the pinned npm package (cached)."""
    out = CACHE / f"{FOXGLOVE_SCHEMAS_NPM.replace('/', '_')}.json"
    if out.is_file():
        return dict(json.loads(out.read_text()))
    npm, node = shutil.which("npm"), shutil.which("node")
    if npm is None or node is None:
        pytest.skip("no npm/node here to fetch @foxglove/schemas (Debian: apt-get install npm)")
    work = CACHE / "npm"
    work.mkdir(parents=True, exist_ok=True)
    packed = subprocess.run(
        [npm, "pack", FOXGLOVE_SCHEMAS_NPM, "--silent"],
        cwd=work,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout.split()[-1]
    with tarfile.open(work / packed) as tar:
        tar.extractall(work / "unpacked", filter="data")
    index = work / "unpacked" / "package" / "dist" / "jsonschema" / "index.js"
    dump = f"process.stdout.write(JSON.stringify(require({json.dumps(str(index))})))"
    text = subprocess.run(
        [node, "-e", dump], capture_output=True, text=True, timeout=60, check=True
    ).stdout
    tmp = out.with_suffix(".tmp")
    tmp.write_text(text)
    tmp.replace(out)
    return dict(json.loads(text))


@pytest.fixture(scope="session")
def official() -> dict[str, Any]:
    return fetch_official_schemas()


def validate(official: dict[str, Any], schema_name: str, message: dict[str, Any]) -> None:
    """Raise if `message` is not a valid `schema_name` (e.g. foxglove.Grid)."""
    schema = official[schema_name.removeprefix("foxglove.")]
    assert schema["title"] == schema_name
    jsonschema.Draft202012Validator(schema).validate(message)


def read_back(path: Path) -> list[tuple[str, str, str, dict[str, Any]]]:
    """(topic, schema name, schema encoding, decoded JSON) of every foxglove.* message."""
    got = []
    with path.open("rb") as fh:
        for schema, channel, msg in make_reader(fh).iter_messages():
            if schema is not None and schema.name.startswith("foxglove."):
                assert channel.message_encoding == "json"
                got.append((channel.topic, schema.name, schema.encoding, json.loads(msg.data)))
    return got


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, cli.ExportStats, Any]:
    d = tmp_path_factory.mktemp("fox")
    mission = write_mission(d / "run.mcap", MissionSpec(duration_s=3.0, grid_cells=60, circles=10))
    stats = cli.export_foxglove(mission.path, d / "fox.mcap", progress=False)
    return d / "fox.mcap", stats, mission


def test_every_exported_message_is_valid_against_foxglove_schemas(exported, official) -> None:
    out, stats, mission = exported
    got = read_back(out)
    assert len(got) == stats.foxglove_total > 0
    for _topic, name, encoding, message in got:
        assert encoding == "jsonschema"
        validate(official, name, message)
    kinds = Counter(name for _t, name, _e, _m in got)
    for name in ("Grid", "FrameTransforms", "PoseInFrame", "PosesInFrame", "SceneUpdate"):
        assert kinds[f"foxglove.{name}"] > 0, name
    n_pose = mission.count(keys.POSE)
    assert kinds["foxglove.PoseInFrame"] == n_pose
    assert kinds["foxglove.LaserScan"] == mission.count(keys.SCAN)
    assert kinds["foxglove.Grid"] == mission.count(keys.GRID) + mission.count(keys.COSTMAP)
    assert kinds["foxglove.Log"] >= 3  # goal, path, follower states


def test_the_recording_s_own_channels_are_copied_unchanged(exported) -> None:
    out, stats, mission = exported
    assert stats.copied == stats.messages == sum(mission.expected.values())
    with out.open("rb") as fh:
        counts = Counter(ch.topic for _s, ch, _m in make_reader(fh).iter_messages())
    for key, n in mission.expected.items():
        assert counts[key] == n, key


def test_only_foxglove_leaves_the_source_channels_out(exported, tmp_path: Path) -> None:
    _out, _stats, mission = exported
    stats = cli.export_foxglove(mission.path, tmp_path / "o.mcap", copy=False, progress=False)
    with (tmp_path / "o.mcap").open("rb") as fh:
        topics = {ch.topic for _s, ch, _m in make_reader(fh).iter_messages()}
    assert stats.copied == 0
    assert topics and all(t.startswith(f"/{mission.spec.robot}/") for t in topics)


def test_our_schema_records_agree_with_the_official_ones(official) -> None:
    """The schemas written into the file name only official fields and mark `data` as base64."""

    def check(ours: dict[str, Any], theirs: dict[str, Any], where: str) -> None:
        if ours.get("type") == "object":
            assert theirs.get("type") == "object", where
            for name, sub in ours["properties"].items():
                assert name in theirs["properties"], f"{where}.{name}"
                check(sub, theirs["properties"][name], f"{where}.{name}")
            # ours may require more (we always write every field), never less
            assert set(theirs.get("required", [])) <= set(ours["required"]), where
        elif ours.get("type") == "array" and "items" in ours:
            check(ours["items"], theirs["items"], f"{where}[]")
        elif ours.get("contentEncoding"):
            assert theirs.get("contentEncoding") == ours["contentEncoding"], where

    for name in EXPORTED:
        check(foxglove.SCHEMAS[f"foxglove.{name}"], official[name], name)


def test_grid_bytes_keep_footpath_s_row_order(official) -> None:
    data = np.arange(12, dtype=np.int8).reshape(3, 4)  # row 0 = lowest y, as in Foxglove
    g = foxglove.occupancy_grid(
        OccupancyGrid(
            resolution_m=0.1, origin=Pose2D(x=1.0, y=2.0, yaw=0.5), data=Array.from_numpy(data)
        )
    )
    validate(official, "foxglove.Grid", g)
    assert base64.b64decode(g["data"]) == data.tobytes()
    assert (g["column_count"], g["row_stride"], g["cell_stride"]) == (4, 4, 1)
    assert g["fields"] == [{"name": "occupancy", "offset": 0, "type": foxglove.INT8}]
    assert g["pose"]["position"] == {"x": 1.0, "y": 2.0, "z": 0.0}
    assert g["pose"]["orientation"]["z"] == pytest.approx(math.sin(0.25))


def test_height_grid_and_clouds_map_to_valid_messages(official) -> None:
    m = foxglove.FoxgloveMapper()
    heights = np.array([[0.0, 0.4], [1.2, 0.05]], np.float32)
    hg = HeightGrid(resolution_m=0.05, data=HeightGrid.encode_heights(heights), band_max_m=2.0)
    (out,) = m.map(keys.HEIGHT.key(), hg)
    validate(official, out.schema, out.message)
    assert out.topic == "/digit/map/height"
    assert out.message["fields"][0] == {"name": "height_m", "offset": 0, "type": foxglove.FLOAT32}
    assert np.array_equal(
        np.frombuffer(base64.b64decode(out.message["data"]), "<f4"), heights.ravel()
    )

    pts = np.array([[1.0, 0.0, 0.2], [2.0, -1.0, 0.5]], np.float32)
    m.map(keys.POSE.key(), Odometry(x=1.0, y=1.0, yaw=math.pi / 2))
    for topic, frame in ((keys.CLOUD, "cloud"), (keys.DEPTH, "depth")):
        cloud = PointCloud(sensor_pose=Pose3D(x=1.0, y=1.3, z=1.0), points=Array.from_numpy(pts))
        tf, pc = m.map(topic.key(), cloud)
        validate(official, tf.schema, tf.message)
        validate(official, pc.schema, pc.message)
        assert pc.message["frame_id"] == frame
        assert tf.message["transforms"][0]["child_frame_id"] == frame
        assert np.array_equal(
            np.frombuffer(base64.b64decode(pc.message["data"]), "<f4"), pts.ravel()
        )


def test_sensor_mount_is_the_sensor_pose_seen_from_the_robot() -> None:
    base = Odometry(x=2.0, y=1.0, yaw=math.pi / 2)  # facing +y
    # A sensor 0.3 m ahead of the robot, 1.2 m up, turned with it and pitched down 0.4 rad.
    sensor = Pose3D(x=2.0, y=1.3, z=1.2, pitch=0.4, yaw=math.pi / 2)
    t, q = foxglove.mount(base, sensor)
    assert (t["x"], t["y"], t["z"]) == pytest.approx((0.3, 0.0, 1.2))
    want = foxglove.quaternion_rpy(0.0, 0.4, 0.0)
    assert [q[k] for k in "xyzw"] == pytest.approx([want[k] for k in "xyzw"], abs=1e-12)


def test_scan_beams_without_a_return_become_zero_and_the_angles_span_the_beams(official) -> None:
    ranges = np.array([1.0, np.inf, np.nan, 0.01, 5.0], np.float32)
    scan = LaserScan(
        angle_min_rad=-1.0,
        angle_increment_rad=0.5,
        range_min_m=0.1,
        range_max_m=5.0,
        ranges=Array.from_numpy(ranges),
    )
    msg = foxglove.laser_scan(scan, "lidar")
    validate(official, "foxglove.LaserScan", msg)
    assert msg["ranges"] == [1.0, 0.0, 0.0, 0.0, 5.0]
    assert (msg["start_angle"], msg["end_angle"]) == (-1.0, 1.0)


def test_scene_and_events(official) -> None:
    m = foxglove.FoxgloveMapper()
    circles = CircleSet(
        centers=Array.from_numpy(np.array([[1.0, 2.0], [3.0, 4.0]])),
        radii=Array.from_numpy(np.array([0.2, 0.5])),
        margin_m=0.35,
    )
    (scene,) = m.map(keys.CIRCLES.key(), circles)
    validate(official, scene.schema, scene.message)
    bodies, discs = scene.message["entities"]
    assert [c["size"]["x"] for c in bodies["cylinders"]] == [0.4, 1.0]
    assert [c["size"]["x"] for c in discs["cylinders"]] == pytest.approx([1.1, 1.7])
    assert m.map(keys.CIRCLES.key(), circles) == []  # unchanged: the scene keeps the last one

    wp = Array.from_numpy(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]))
    path = PathMsg(header=Header(stamp_ns=5), goal_id="g", planner="astar", waypoints=wp,
                   min_clearance_m=1.0e6)  # fmt: skip
    poses, scene, log = m.map(keys.PATH.key(), path)
    for out in (poses, scene, log):
        validate(official, out.schema, out.message)
    assert len(poses.message["poses"]) == 3
    assert "no obstacle within reach" in log.message["message"]
    assert "1000000" not in log.message["message"]

    (contact,) = m.map(keys.CONTACT.key(), ContactEvent(other="wall", depth_m=0.01))
    validate(official, contact.schema, contact.message)
    assert contact.message["level"] == foxglove.LOG_LEVEL["error"]


def test_a_long_goal_id_is_shortened_in_texts() -> None:
    gid = "mission-1797441378236001267"
    short = events.short_id(gid)
    assert len(short) <= events.GOAL_ID_CHARS
    assert short.startswith("mission") and short.endswith("1267")
    assert events.short_id("g1") == "g1"


def test_export_command_writes_the_file_and_refuses_to_overwrite_its_input(exported) -> None:
    _out, _stats, mission = exported
    with pytest.raises(cli.ExportError, match="overwrite"):
        cli.export_foxglove(mission.path, mission.path, progress=False)
    with pytest.raises(cli.ExportError, match="no such"):
        cli.export_foxglove(mission.path.with_name("missing.mcap"), "x.mcap", progress=False)
