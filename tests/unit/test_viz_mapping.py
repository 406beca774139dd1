"""The Rerun mapping: map-view geometry, legend, scans, and what a known input writes to `.rrd`.

The `.rrd` files are read back with Rerun's own reader (`rerun.chunk.RrdReader`, which in
Rerun 0.41 replaced `rerun.dataframe`): entities, archetypes and row counts are checked.
"""

from __future__ import annotations

import math
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pyarrow as pa  # type: ignore[import-untyped]
import pytest
import rerun as rr
import rerun.chunk as rrc

from proto import keys
from proto.arrays import Array
from proto.messages import (
    CircleSet,
    ControllerStatus,
    CostGrid,
    Header,
    LaserScan,
    OccupancyGrid,
    Odometry,
    Pose2D,
    Pose3D,
    PositionGoal,
    VelocityCommand,
)
from proto.messages import Path as PathMsg
from services.viz import mapping
from services.viz.mapping import RerunMapper, grid_placement, occupancy_image, to_view


def read_rrd(path: Path) -> dict[str, dict[str, int]]:
    """entity -> {component column ("Archetype:field") -> temporal rows}; static as `static:`."""
    out: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    with warnings.catch_warnings():
        # a file still being streamed by a server has no footer yet; reading it is fine
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        reader = rrc.RrdReader(path)
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" not in name:
                continue
            col = f"static:{name}" if chunk.is_static else name
            out[chunk.entity_path][col] += chunk.num_rows
    return out


def chunk_column(path: Path, entity: str, column: str) -> list[Any]:
    """Every temporal value of one component column of one entity, in sim_time order."""
    rows: list[tuple[int, Any]] = []
    for chunk in rrc.RrdReader(path).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if column not in batch.schema.names:
            continue
        times = batch.column(batch.schema.names.index("sim_time")).cast(pa.int64()).to_pylist()
        vals = batch.column(batch.schema.names.index(column)).to_pylist()
        rows += list(zip(times, vals, strict=True))
    rows.sort(key=lambda r: r[0])
    return [v for _, v in rows]


def new_stream(path: Path) -> rr.RecordingStream:
    rec = rr.RecordingStream("footpath_test")
    rec.set_sinks(rr.FileSink(path))
    return rec


# ----------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0])
def test_grid_placement_puts_each_cell_where_its_world_centre_is(yaw: float) -> None:
    origin = Pose2D(x=-3.0, y=5.0, yaw=yaw)
    res, height = 0.1, 7
    place = grid_placement(origin, res, height)
    c, s = math.cos(yaw), math.sin(yaw)
    for col, row in [(0, 0), (4, 2), (9, 6)]:
        # map point of the centre of cell (col, row), row counted from the bottom
        lx, ly = (col + 0.5) * res, (row + 0.5) * res
        world = (origin.x + c * lx - s * ly, origin.y + s * lx + c * ly)
        # after the row flip, grid row `row` is image row `height - 1 - row`
        pixel = (col + 0.5, height - 1 - row + 0.5)
        np.testing.assert_allclose(place.pixel_to_view(pixel)[0], to_view(world)[0], atol=1e-12)


def test_occupancy_image_flips_rows_and_maps_values() -> None:
    grid = np.array([[-1, 0], [100, 50]], np.int8)  # row 0 (bottom): unknown, free
    img = occupancy_image(grid)
    assert img.dtype == np.uint8
    assert img.shape == (2, 2)
    # image row 0 is the grid's top row (occupied, half)
    assert img[0, 0] == 0
    assert img[0, 1] == round(255 - 50 * 2.55)
    assert img[1, 0] == 160  # unknown grey
    assert img[1, 1] == 255  # free white
    with pytest.raises(mapping.MappingError):
        occupancy_image(np.zeros(4, np.int8))


def test_view_frame_is_north_up() -> None:
    uv = to_view([[1.0, 2.0], [3.0, -4.0]])
    np.testing.assert_array_equal(uv, [[1.0, -2.0], [3.0, 4.0]])
    np.testing.assert_array_equal(mapping.from_view(uv), [[1.0, 2.0], [3.0, -4.0]])


def test_scan_points_drop_invalid_beams_and_use_the_sensor_pose() -> None:
    ranges = np.array([1.0, np.inf, 2.0, 20.0, 0.01, np.nan], np.float32)
    scan = LaserScan(
        sensor_pose=Pose3D(x=1.0, y=2.0, yaw=math.pi / 2),
        angle_min_rad=0.0,
        angle_increment_rad=math.pi / 2,
        range_min_m=0.05,
        range_max_m=20.0,
        ranges=Array.from_numpy(ranges, dtype="<f4"),
    )
    pts = mapping.scan_points(scan)
    # beam 0 points along the sensor's yaw (+y), beam 2 at yaw + pi (-y)
    np.testing.assert_allclose(pts, [[1.0, 3.0], [1.0, 0.0]], atol=1e-6)


def test_cost_legend_names_every_cost_value() -> None:
    ctx = mapping.cost_classes()
    batches = {b.component_descriptor().component: b for b in ctx.as_component_batches()}
    (values,) = batches["AnnotationContext:context"].as_arrow_array().to_pylist()
    ids = [v["class_id"] for v in values]
    assert ids == list(range(256))
    labels = {v["class_id"]: v["class_description"]["info"]["label"] for v in values}
    assert labels[254] == "obstacle"
    assert labels[255] == "unknown"
    assert "first safety layer" in labels[253]
    assert labels[0] == "free"


# ----------------------------------------------------------------------------- mapper -> .rrd
def _grid(k: int) -> OccupancyGrid:
    g = np.zeros((30, 40), np.int8)
    g[k, :] = 100
    return OccupancyGrid(
        header=Header(stamp_ns=k * 500_000_000),
        resolution_m=0.05,
        origin=Pose2D(x=1.0, y=-2.0),
        data=Array.from_numpy(g, dtype="|i1"),
    )


@pytest.mark.parametrize("batch_rows", [0, 7])
def test_known_input_writes_expected_entities_archetypes_and_rows(
    tmp_path: Path, batch_rows: int
) -> None:
    out = tmp_path / "known.rrd"
    rec = new_stream(out)
    m = RerunMapper(rec, "digit", batch_rows=batch_rows, trajectory_step_m=0.045)
    r = "digit"
    for k in range(50):  # 0.5 s of pose at 100 Hz moving 1 cm per sample
        t = k * 10_000_000
        m.log(
            keys.POSE.key(r),
            Odometry(header=Header(stamp_ns=t), x=0.01 * k, y=1.0, yaw=0.0, vx=1.0, wz=0.1),
        )
    for k in range(10):
        m.log(keys.CMD_VEL.key(r), VelocityCommand(header=Header(stamp_ns=k * 50_000_000), vx=1.0))
    for k in range(5):
        m.log(
            keys.CONTROLLER_STATUS.key(r),
            ControllerStatus(header=Header(stamp_ns=k * 100_000_000), state="following"),
        )
    # three grids, the middle one repeated: four messages, three distinct -> three rows
    for k in (0, 1, 1, 2):
        m.log(keys.GRID.key(r), _grid(k))
    cost = CostGrid(
        header=Header(stamp_ns=1), resolution_m=0.05, data=Array.from_numpy(np.zeros((3, 4), "u1"))
    )
    m.log(keys.COSTMAP.key(r), cost)
    circles = CircleSet(
        header=Header(stamp_ns=2),
        centers=Array.from_numpy(np.array([[1.0, 1.0], [2.0, 3.0]])),
        radii=Array.from_numpy(np.array([0.2, 0.3])),
        margin_m=0.35,
    )
    m.log(keys.CIRCLES.key(r), circles)
    m.log(keys.CIRCLES.key(r), circles)  # unchanged: skipped
    m.log(keys.GOAL.key(r), PositionGoal(header=Header(stamp_ns=3), goal_id="g", x=5.0, y=1.0))
    wps = Array.from_numpy(np.array([[0.0, 1.0], [2.5, 1.0], [5.0, 1.0]]))
    m.log(keys.PATH.key(r), PathMsg(header=Header(stamp_ns=4), goal_id="g", waypoints=wps))
    scan = LaserScan(
        header=Header(stamp_ns=5),
        angle_increment_rad=0.1,
        ranges=Array.from_numpy(np.full(8, 2.0, np.float32)),
    )
    m.log(keys.SCAN.key(r), scan)
    assert not m.log(keys.CLOCK.key(r), _clock())  # not drawn
    assert not m.log(
        keys.POSE.key("other"), Odometry(x=0.0, y=0.0, yaw=0.0)
    )  # another robot's pose
    m.flush()
    rec.flush()
    rec.disconnect()

    got = read_rrd(out)
    p = mapping.EntityPaths("digit")
    assert got[p.map]["static:AnnotationContext:context"] == 1
    assert got[p.pose]["Points2D:positions"] == 50
    assert got[p.pose]["Arrows2D:vectors"] == 50
    assert got[p.pose]["static:Points2D:colors"] == 1
    assert got[p.footprint]["Ellipses2D:centers"] == 50
    assert got[p.footprint]["static:Ellipses2D:half_sizes"] == 1
    # 49 cm travelled, a segment every 5 samples (5 cm >= 4.5 cm): samples 0, 5, ..., 45
    assert got[p.trajectory]["LineStrips2D:strips"] == 10
    for axis in ("vx", "vy", "wz"):
        assert got[p.velocity(axis, "measured")]["Scalars:scalars"] == 50
        assert got[p.velocity(axis, "commanded")]["Scalars:scalars"] == 10
        assert got[p.velocity(axis, "measured")]["static:SeriesLines:names"] == 1
    for name in mapping.ERROR_SERIES:
        assert got[p.error(name)]["Scalars:scalars"] == 5
    assert got[p.occupancy]["Image:buffer"] == 3
    assert got[p.occupancy]["Transform3D:translation"] == 3
    assert got[p.costmap]["SegmentationImage:buffer"] == 1
    assert got[p.circles]["Points2D:positions"] == 1
    assert got[p.circles_margin]["Ellipses2D:half_sizes"] == 1
    assert got[p.goal]["Points2D:positions"] == 1
    assert got[p.goal]["Ellipses2D:half_sizes"] == 1
    assert got[p.path]["LineStrips2D:strips"] == 1
    assert got[p.waypoints]["Points2D:positions"] == 1
    assert got[p.lidar]["Points2D:positions"] == 1
    assert got[p.events]["TextLog:text"] == 3  # goal, path, controller "following"
    assert "/other/robot/pose" not in got
    assert m.stats.unchanged_skipped == 2

    # values survive the round trip: measured vx, view-frame pose, the grid's placement
    assert chunk_column(out, p.velocity("vx", "measured"), "Scalars:scalars")[:2] == [[1.0], [1.0]]
    poses = chunk_column(out, p.pose, "Points2D:positions")
    np.testing.assert_allclose(poses[-1], [[0.49, -1.0]], atol=1e-6)
    translations = chunk_column(out, p.occupancy, "Transform3D:translation")
    expected = grid_placement(Pose2D(x=1.0, y=-2.0), 0.05, 30).translation
    np.testing.assert_allclose(translations[0], [[expected[0], expected[1], 0.0]], atol=1e-6)
    assert expected == pytest.approx((1.0, -(-2.0 + 30 * 0.05)))


def _clock() -> Any:
    from proto.messages import Clock

    return Clock(header=Header(stamp_ns=1))


def test_failed_plan_clears_the_drawn_path(tmp_path: Path) -> None:
    out = tmp_path / "fail.rrd"
    rec = new_stream(out)
    m = RerunMapper(rec, "digit")
    wps = Array.from_numpy(np.array([[0.0, 0.0], [1.0, 1.0]]))
    m.log(keys.PATH.key(), PathMsg(header=Header(stamp_ns=1), waypoints=wps))
    empty = Array.from_numpy(np.zeros((0, 2)))
    m.log(
        keys.PATH.key(),
        PathMsg(header=Header(stamp_ns=2), status="no_path", message="walled in", waypoints=empty),
    )
    rec.flush()
    rec.disconnect()
    got = read_rrd(out)
    assert got["/digit/plan"]["Clear:is_recursive"] == 1
    assert got["/digit/plan/path"]["LineStrips2D:strips"] == 1
    levels = chunk_column(out, "/digit/events", "TextLog:level")
    assert levels[-1] == ["WARN"]


def test_blueprint_has_a_map_view_beside_time_series(tmp_path: Path) -> None:
    out = tmp_path / "bp.rrd"
    rec = new_stream(out)
    rec.send_blueprint(mapping.blueprint("digit"))
    rec.flush()
    rec.disconnect()
    reader = rrc.RrdReader(out)
    (bp,) = reader.blueprints()
    classes: set[str] = set()
    ranged: set[str] = set()
    timelines: list[str] = []
    y_ranges: list[list[float]] = []
    for chunk in reader.stream(store=bp):
        batch = chunk.to_record_batch()
        if "TimePanelBlueprint:timeline" in batch.schema.names:
            timelines += [v[0] for v in batch.column("TimePanelBlueprint:timeline").to_pylist()]
        if "ScalarAxis:range" in batch.schema.names:
            y_ranges += [v[0] for v in batch.column("ScalarAxis:range").to_pylist()]
        if "VisibleTimeRanges:ranges" in batch.schema.names and "/overrides/" in chunk.entity_path:
            ranged.add(chunk.entity_path.split("/overrides", 1)[1].removesuffix("/visualizers"))
        for name in batch.schema.names:
            if name.endswith("ViewBlueprint:class_identifier"):
                classes.update(v[0] for v in batch.column(name).to_pylist() if v)
    assert {"2D", "TimeSeries", "TextLog", "TextDocument"} <= classes
    # the travelled trajectory (and contacts) stay visible from the start up to the cursor
    assert ranged == {"/digit/robot/trajectory", "/digit/robot/contacts", "/digit/robot/footsteps"}
    # it opens on simulated time (not `step`, where the trail once went missing)
    assert timelines == [mapping.SIM_TIME]
    # velocities and tracking errors at fixed scales (a robot at rest is a flat line, not
    # noise auto-scaled to fill the panel); distance to goal auto-scaled in its own panel
    assert sorted(y_ranges) == [[-1.0, 1.0], [-0.5, 0.5], [-0.4, 0.4], [-0.4, 1.0]]


def test_costmap_image_is_row_flipped_with_cost_values_as_class_ids(tmp_path: Path) -> None:
    out = tmp_path / "cost.rrd"
    rec = new_stream(out)
    m = RerunMapper(rec, "digit")
    cost = np.zeros((3, 4), np.uint8)
    cost[0, :] = 254  # bottom row lethal
    cost[2, 1] = 253  # top row, one inscribed cell
    msg = CostGrid(header=Header(stamp_ns=1), resolution_m=0.5, data=Array.from_numpy(cost))
    assert m.log(keys.COSTMAP.key(), msg)
    rec.flush()
    rec.disconnect()
    (buf,) = chunk_column(out, "/digit/map/costmap", "SegmentationImage:buffer")
    img = np.asarray(buf[0], np.uint8).reshape(3, 4)
    np.testing.assert_array_equal(img, np.flipud(cost))
    (fmt,) = chunk_column(out, "/digit/map/costmap", "SegmentationImage:format")
    assert (fmt[0]["width"], fmt[0]["height"]) == (4, 3)


def test_contacts_are_marked_and_logged_as_errors(tmp_path: Path) -> None:
    from proto.messages import ContactEvent

    out = tmp_path / "contact.rrd"
    rec = new_stream(out)
    m = RerunMapper(rec, "digit")
    hit = ContactEvent(header=Header(stamp_ns=9), x=2.0, y=3.0, other="wall_3", depth_m=0.01)
    assert m.log(keys.CONTACT.key(), hit)
    rec.flush()
    rec.disconnect()
    (pos,) = chunk_column(out, "/digit/robot/contacts", "Points2D:positions")
    np.testing.assert_allclose(pos, [[2.0, -3.0]])
    assert chunk_column(out, "/digit/robot/contacts", "Points2D:labels") == [["wall_3"]]
    assert chunk_column(out, "/digit/events", "TextLog:level") == [["ERROR"]]


def test_footsteps_are_sole_outlines_and_the_walker_shows_its_capture_point(
    tmp_path: Path,
) -> None:
    from proto.messages import Footstep, WalkerState

    out = tmp_path / "feet.rrd"
    rec = new_stream(out)
    m = RerunMapper(rec, "digit")
    # A 0.2 x 0.1 m sole at (1, 2) turned 90°: its length runs along y.
    step = Footstep(header=Header(stamp_ns=5), side="left", x=1.0, y=2.0, yaw=math.pi / 2)
    state = WalkerState(
        header=Header(stamp_ns=6),
        walker="stepping",
        mode="walking",
        stance="left",
        capture_x=1.5,
        capture_y=2.5,
        stop_distance_m=0.3,
        rest_x=1.2,
        rest_y=2.2,
        swing_x=3.0,
        swing_y=1.0,
        swing_z_m=0.07,
        swing_yaw=0.0,
    )
    # Both feet down: the swing sole is cleared.
    standing = msgspec.structs.replace(state, header=Header(stamp_ns=7), stance="double")
    assert m.log(keys.FOOTSTEP.key(), step)
    assert m.log(keys.WALKER.key(), state)
    assert m.log(keys.WALKER.key(), standing)
    rec.flush()
    rec.disconnect()
    (strips,) = chunk_column(out, "/digit/robot/footsteps", "LineStrips2D:strips")
    outline = np.asarray(strips[0])
    assert outline.shape == (5, 2)
    np.testing.assert_allclose(outline[0], outline[-1])  # closed
    # view frame (x, -y): corners at x = 1 ± 0.05, y = 2 ± 0.1
    np.testing.assert_allclose(sorted(set(np.round(outline[:, 0], 9))), [0.95, 1.05])
    np.testing.assert_allclose(sorted(set(np.round(outline[:, 1], 9))), [-2.1, -1.9])
    pos, _ = chunk_column(out, "/digit/robot/capture", "Points2D:positions")
    np.testing.assert_allclose(pos, [[1.5, -2.5], [1.2, -2.2]])
    # Stance left: the right sole swings, 0.2 x 0.1 m about (3, 1), yaw 0, 7 cm up.
    (swing,) = chunk_column(out, "/digit/robot/swing", "LineStrips2D:strips")
    outline = np.asarray(swing[0])
    np.testing.assert_allclose(sorted(set(np.round(outline[:, 0], 9))), [2.9, 3.1])
    np.testing.assert_allclose(sorted(set(np.round(outline[:, 1], 9))), [-1.05, -0.95])
    (labels,) = chunk_column(out, "/digit/robot/swing", "LineStrips2D:labels")
    assert labels == ["right swing 0.07 m"]
    # Both feet down: a (non-recursive) Clear after it.
    assert chunk_column(out, "/digit/robot/swing", "Clear:is_recursive") == [[False]]


def test_planned_footsteps_are_thin_sole_outlines_cleared_by_a_failed_plan(
    tmp_path: Path,
) -> None:
    from proto.messages import FootstepPlan

    out = tmp_path / "plan_feet.rrd"
    rec = new_stream(out)
    m = RerunMapper(rec, "digit")
    plan = FootstepPlan(
        header=Header(stamp_ns=5),
        goal_id="g",
        sides=Array.from_numpy(np.array([0, 1], np.uint8), dtype="|u1"),
        poses=Array.from_numpy(np.array([[1.0, 2.14, 0.0], [1.4, 1.86, 0.0]]), dtype="<f8"),
        times_s=Array.from_numpy(np.array([0.4, 0.8]), dtype="<f8"),
    )
    failed = FootstepPlan(
        header=Header(stamp_ns=6),
        goal_id="g",
        status="no_footholds",
        message="no footholds",
        sides=Array.from_numpy(np.zeros(0, np.uint8), dtype="|u1"),
        poses=Array.from_numpy(np.zeros((0, 3)), dtype="<f8"),
        times_s=Array.from_numpy(np.zeros(0), dtype="<f8"),
    )
    assert m.log(keys.FOOTSTEP_PLAN.key(), plan)
    assert m.log(keys.FOOTSTEP_PLAN.key(), failed)
    rec.flush()
    rec.disconnect()
    (strips,) = chunk_column(out, "/digit/plan/footsteps", "LineStrips2D:strips")
    assert len(strips) == 2
    right = np.asarray(strips[1])  # 0.2 x 0.1 m about (1.4, 1.86), yaw 0
    np.testing.assert_allclose(sorted(set(np.round(right[:, 0], 9))), [1.3, 1.5])
    np.testing.assert_allclose(sorted(set(np.round(right[:, 1], 9))), [-1.91, -1.81])
    (colors,) = chunk_column(out, "/digit/plan/footsteps", "LineStrips2D:colors")
    assert len(set(colors)) == 2  # left and right told apart
    assert chunk_column(out, "/digit/plan/footsteps", "Clear:is_recursive") == [[False]]


@pytest.mark.parametrize("batch_rows", [0, 4])
def test_wall_clock_stamps_go_on_wall_time_and_never_turn_sim_time_into_dates(
    tmp_path: Path, batch_rows: int
) -> None:
    """A service's first rows stamped on the wall clock, before the simulator's clock reached
    it, must not decide the type of `sim_time` (it once ran from 1970 to 2026), yet stay visible
    on it (a static map is stamped before the simulation starts)."""
    out = tmp_path / "wall.rrd"
    rec = new_stream(out)
    m = RerunMapper(rec, "digit", batch_rows=batch_rows)
    t0 = 1_800_000_000 * 10**9  # 2027-01-15, ns since the epoch
    stamps = [t0, t0 + 10_000_000, 50_000_000, 60_000_000, t0 + 20_000_000, 70_000_000]
    for t in stamps:
        m.log(
            keys.POSE.key(),
            Odometry(header=Header(stamp_ns=t), vx=0.1, x=0.0, y=0.0, yaw=0.0),
        )
    m.flush()
    rec.flush()
    rec.disconnect()
    assert m.stats.wall_stamped == 3
    sim: list[int] = []
    wall: list[int] = []
    for chunk in rrc.RrdReader(out).stream():
        if chunk.entity_path == "/digit/metrics/vx/measured" and not chunk.is_static:
            batch = chunk.to_record_batch()
            names = batch.schema.names
            assert "sim_time" in names
            col = batch.column("sim_time")
            assert pa.types.is_duration(col.type)  # never dates
            sim += col.cast(pa.int64()).to_pylist()
            if "wall_time" in names:
                wcol = batch.column("wall_time")
                assert pa.types.is_timestamp(wcol.type)
                wall += [v for v in wcol.cast(pa.int64()).to_pylist() if v is not None]
    # wall-stamped rows sit at the newest simulated stamp seen before them (0 before any)
    assert sorted(sim) == [0, 0, 50_000_000, 60_000_000, 60_000_000, 70_000_000]
    assert sorted(wall) == [t0, t0 + 10_000_000, t0 + 20_000_000]


def test_people_are_drawn_as_named_discs_with_their_heading(tmp_path: Path) -> None:
    from proto.messages import PeopleState, PersonPose

    out = tmp_path / "people.rrd"
    rec = new_stream(out)
    m = RerunMapper(rec, "digit")
    msg = PeopleState(
        header=Header(stamp_ns=3),
        people=[
            PersonPose(name="alice", x=2.0, y=1.0, yaw=0.0, radius_m=0.25),
            PersonPose(name="bob", x=-1.0, y=3.0, yaw=math.pi / 2, radius_m=0.3),
        ],
    )
    assert m.log(keys.PEOPLE.key(), msg)
    rec.flush()
    rec.disconnect()
    (centres,) = chunk_column(out, "/digit/people", "Ellipses2D:centers")
    np.testing.assert_allclose(centres, [[2.0, -1.0], [-1.0, -3.0]])  # view frame (x, -y)
    (half,) = chunk_column(out, "/digit/people", "Ellipses2D:half_sizes")
    np.testing.assert_allclose(half, [[0.25, 0.25], [0.3, 0.3]])
    (labels,) = chunk_column(out, "/digit/people", "Ellipses2D:labels")
    assert labels == ["alice", "bob"]
    (vectors,) = chunk_column(out, "/digit/people", "Arrows2D:vectors")
    np.testing.assert_allclose(vectors, [[0.25, 0.0], [0.0, -0.3]], atol=1e-12)
