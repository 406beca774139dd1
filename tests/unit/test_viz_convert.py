"""MCAP -> .rrd: a known synthetic recording converts to the rows its messages promise."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pyarrow as pa  # type: ignore[import-untyped]
import pytest
import rerun.chunk as rrc

from proto import keys
from services.viz import convert, mapping
from services.viz.synthetic import QUARANTINE_TOPIC, Mission, MissionSpec, write_mission
from tests.support import ROOT
from tests.unit.test_viz_mapping import read_rrd

SPEC = MissionSpec(duration_s=3.0, grid_cells=60, circles=10)


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> Mission:
    return write_mission(tmp_path_factory.mktemp("mission") / "run.mcap", SPEC)


def test_conversion_writes_one_row_per_drawn_message(mission, tmp_path: Path) -> None:
    out = tmp_path / "run.rrd"
    stats = convert.mcap_to_rrd(mission.path, out, progress=False)
    r = SPEC.robot
    n_pose = mission.count(keys.POSE)
    n_cmd = mission.count(keys.CMD_VEL)
    n_status = mission.count(keys.CONTROLLER_STATUS)
    n_scan = mission.count(keys.SCAN)
    assert (n_pose, n_cmd, n_status, n_scan) == (300, 150, 30, 30)

    assert stats.messages == sum(mission.expected.values())
    assert stats.quarantined == 1
    assert stats.decode_errors == 0
    assert stats.robots == [r]
    # clock and diagnostics are read but not drawn
    assert stats.ignored == mission.count(keys.CLOCK) + 1
    # every circle set after the first is unchanged; every grid differs
    assert stats.unchanged_skipped == mission.count(keys.CIRCLES) - 1
    assert stats.duration_s == pytest.approx(mission.last_stamp_ns / 1e9, abs=1e-3)
    assert stats.per_topic[QUARANTINE_TOPIC] == 1

    got = read_rrd(out)
    p = mapping.EntityPaths(r)
    assert got[p.pose]["Points2D:positions"] == n_pose
    assert got[p.pose]["Arrows2D:vectors"] == n_pose
    assert got[p.footprint]["Ellipses2D:centers"] == n_pose
    for axis in mapping.VELOCITY_AXES:
        assert got[p.velocity(axis, "measured")]["Scalars:scalars"] == n_pose
        assert got[p.velocity(axis, "commanded")]["Scalars:scalars"] == n_cmd
    for name in mapping.ERROR_SERIES:
        assert got[p.error(name)]["Scalars:scalars"] == n_status
    assert got[p.lidar]["Points2D:positions"] == n_scan
    assert got[p.occupancy]["Image:buffer"] == mission.distinct_grids == mission.count(keys.GRID)
    assert got[p.costmap]["SegmentationImage:buffer"] == mission.count(keys.COSTMAP)
    assert got[p.circles]["Points2D:positions"] == 1
    assert got[p.circles_margin]["Ellipses2D:half_sizes"] == 1
    assert got[p.path]["LineStrips2D:strips"] == 1
    assert got[p.goal]["Points2D:positions"] == 1
    # goal, path, controller following -> reached
    assert got[p.events]["TextLog:text"] == 4
    # nothing drawn outside the robot's tree (plus Rerun's own properties)
    assert {e.split("/")[1] for e in got} == {r, "__properties"}

    # the sim_time timeline carries the messages' stamps
    stamps: list[int] = []
    for chunk in rrc.RrdReader(out).stream():
        if chunk.entity_path == p.velocity("vx", "measured") and not chunk.is_static:
            col = chunk.to_record_batch().column("sim_time")
            assert pa.types.is_duration(col.type)  # simulated time: a duration since the start
            stamps += col.cast(pa.int64()).to_pylist()
    assert sorted(stamps) == [round(k * 1e9 / SPEC.pose_hz) for k in range(n_pose)]
    assert rrc.RrdReader(out).blueprints(), "the default blueprint is stored in the .rrd"


def test_default_output_is_beside_the_mcap(mission, tmp_path: Path) -> None:
    src = tmp_path / "copy.mcap"
    src.write_bytes(mission.path.read_bytes())
    stats = convert.mcap_to_rrd(src, progress=False, robot=SPEC.robot)
    assert Path(stats.rrd_path) == tmp_path / "copy.rrd"
    assert (tmp_path / "copy.rrd").stat().st_size > 0


def test_robot_filter_draws_nothing_for_other_robots(mission, tmp_path: Path) -> None:
    stats = convert.mcap_to_rrd(mission.path, tmp_path / "none.rrd", progress=False, robot="r2")
    assert stats.logged == 0
    assert stats.robots == ["r2"]
    got = read_rrd(tmp_path / "none.rrd")
    assert not any(e.startswith(f"/{SPEC.robot}/") for e in got)


def test_unreadable_inputs_are_typed_errors(tmp_path: Path) -> None:
    with pytest.raises(convert.ConvertError, match="no such MCAP"):
        convert.mcap_to_rrd(tmp_path / "absent.mcap", progress=False)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(convert.ConvertError, match="not a readable MCAP"):
        convert.mcap_to_rrd(junk, tmp_path / "junk.rrd", progress=False)


def test_truncated_recording_converts_what_it_holds(mission, tmp_path: Path) -> None:
    data = mission.path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])  # a recorder killed mid-write: no summary
    stats = convert.mcap_to_rrd(cut, tmp_path / "cut.rrd", progress=False)
    assert 0 < stats.messages < sum(mission.expected.values())
    got = read_rrd(tmp_path / "cut.rrd")
    assert got[mapping.EntityPaths(SPEC.robot).pose]["Points2D:positions"] > 0


def test_command_line_prints_a_summary(mission, tmp_path: Path) -> None:
    out = tmp_path / "cli.rrd"
    proc = subprocess.run(
        [sys.executable, "-m", "services.viz.convert", str(mission.path), "-o", str(out)],
        cwd=ROOT,
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert f"wrote {out}" in proc.stdout
    assert "msg" in proc.stderr  # the tqdm progress bar
    assert out.stat().st_size > 0


def test_a_recording_written_by_the_recorder_converts(tmp_path: Path) -> None:
    # The recorder's own writer defines the file layout; convert what it writes, quarantine too.
    from proto import codec
    from proto.messages import Header, Odometry, PositionGoal
    from services.recorder.writer import RunWriter

    run = RunWriter(tmp_path / "rec.mcap")
    pose_key = keys.POSE.key()
    for k in range(20):
        msg = Odometry(
            header=Header(stamp_ns=k * 10_000_000, seq=k), x=0.1 * k, vx=0.2, y=0.0, yaw=0.0
        )
        assert run.write(pose_key, codec.encode(msg), log_time_ns=1_000 + k * 10_000_000)
    goal = PositionGoal(header=Header(stamp_ns=5), goal_id="g", x=3.0, y=4.0)
    run.write(keys.GOAL.key(), codec.encode(goal), log_time_ns=2_000)
    run.write(pose_key, b"\xc1 not msgpack", log_time_ns=3_000)  # quarantined by the recorder
    (stats_file,) = run.close()
    stats = convert.mcap_to_rrd(stats_file.path, tmp_path / "rec.rrd", progress=False)
    assert stats.quarantined == 1
    assert stats.decode_errors == 0
    got = read_rrd(tmp_path / "rec.rrd")
    p = mapping.EntityPaths(keys.DEFAULT_ROBOT)
    assert got[p.pose]["Points2D:positions"] == 20
    assert got[p.velocity("vx", "measured")]["Scalars:scalars"] == 20
    assert got[p.goal]["Points2D:positions"] == 1
