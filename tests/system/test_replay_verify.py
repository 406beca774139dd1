"""`footpath replay --verify`: a service run afresh on a lockstep recording's inputs publishes,
to the bit, what it published in the recording, and a recorded output altered is named.

One live-map A* lockstep mission on the office is recorded; the mapper, planner and controller
each verify against it, then against copies of the recording in which one output (a cost
cell, a path waypoint, a command's vx by one ulp) is altered: the verifier must exit 1 naming
that key, step and field. The pure parts (the step plan, the field comparison) are
checked on small data first, without processes.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest

from proto import codec, keys
from proto.arrays import Array
from proto.messages import (
    CostGrid,
    Header,
    LockstepAck,
    LockstepStep,
    Message,
    VelocityCommand,
)
from proto.messages import Path as PathMsg
from services.recorder.reader import iter_records
from services.recorder.writer import RunWriter
from services.replay.verify import (
    Recorded,
    VerifyError,
    compare_step,
    find_launch,
    first_difference,
    plan_steps,
    read_service_recording,
)
from services.stack.mission import MissionReport
from services.stack.supervise import LAUNCH_NAME
from tests.support import ROOT

POSE = keys.POSE.key()
COSTMAP = keys.COSTMAP.key()
CMD = keys.CMD_VEL.key()
PATH = keys.PATH.key()
GOAL = keys.GOAL.key()


# ---------------------------------------------------------------------------- pure parts
def _step(n: int, released: dict[str, int]) -> LockstepStep:
    return LockstepStep(
        header=Header(stamp_ns=1_000_000_000 + 50_000_000 * (n + 1)),
        step=n,
        participants=("controller",),
        released=released,
    )


def _ack(n: int, outputs: dict[str, int]) -> LockstepAck:
    return LockstepAck(step=n, participant="controller", outputs=outputs)


def _cmd(seq: int, vx: float = 0.0, stamp_ns: int | None = None) -> VelocityCommand:
    stamp = seq if stamp_ns is None else stamp_ns
    return VelocityCommand(header=Header(seq=seq, stamp_ns=stamp), vx=vx)


def test_plan_sends_what_each_step_releases() -> None:
    # File order: a costmap before the join (its key not in the join's table), poses per step,
    # and a goal the recorder saw before the service's answer to the join, though its producer
    # sent it after its own answer: step 0's table lists it as not yet published.
    poses = [Recorded(10 + s, POSE, s, _cmd(s)) for s in range(4)]
    costmaps = [Recorded(1, COSTMAP, 0, _cmd(0)), Recorded(30, COSTMAP, 1, _cmd(1))]
    goals = [Recorded(4, GOAL, 0, _cmd(0))]
    steps = {
        -1: (3, _step(-1, {POSE: -1})),
        0: (20, _step(0, {POSE: 1, COSTMAP: 0, GOAL: -1})),
        1: (40, _step(1, {POSE: 3, COSTMAP: 1, GOAL: 0})),
        2: (50, _step(2, {POSE: 3, COSTMAP: 1, GOAL: 0})),
    }
    acks = {
        -1: (6, _ack(-1, {CMD: 7})),
        0: (21, _ack(0, {CMD: 7})),
        1: (41, _ack(1, {CMD: 8})),
        2: (51, _ack(2, {CMD: 10})),
    }
    inputs = {POSE: poses, COSTMAP: costmaps, GOAL: goals}
    notes: list[str] = []
    plans = plan_steps(steps, acks, inputs, None, notes)
    sent = [[(r.key, r.seq) for r in p.inputs] for p in plans]
    assert sent == [
        [(COSTMAP, 0)],  # recorded before the service's answer to the join
        [(POSE, 0), (POSE, 1)],
        [(GOAL, 0), (POSE, 2), (POSE, 3), (COSTMAP, 1)],
        [],
    ]
    assert [p.expected for p in plans] == [None, {CMD: (7, 7)}, {CMD: (7, 8)}, {CMD: (8, 10)}]
    assert notes == []
    # --steps 2: the join and steps 0 and 1.
    assert len(plan_steps(steps, acks, inputs, 2, [])) == 3
    # A released pose the recording lacks is a note.
    plan_steps(steps, acks, {**inputs, POSE: poses[:3]}, None, notes)
    assert notes == [f"{POSE}: step 1 releases seq 3, which the recording lacks"]


def test_first_difference_names_the_field() -> None:
    grid = np.zeros((3, 4), np.uint8)
    a = CostGrid(header=Header(seq=3, stamp_ns=5), data=Array.from_numpy(grid))
    assert first_difference(a, msgspec.structs.replace(a, header=Header(seq=9, stamp_ns=5))) is None
    grid[2, 1] = 7
    b = msgspec.structs.replace(a, data=Array.from_numpy(grid))
    field, detail = first_difference(a, b) or ("", "")
    assert field == "data.data"
    assert "element (2, 1)" in detail and "1 of 12 elements differ" in detail
    late = msgspec.structs.replace(a, header=Header(seq=3, stamp_ns=6))
    assert (first_difference(a, late) or ("",))[0] == "header.stamp_ns"
    # Floats to the bit: one ulp, and the sign of zero, are differences.
    assert first_difference(_cmd(0, 0.5), _cmd(0, math.nextafter(0.5, 1.0))) is not None
    assert (first_difference(_cmd(0, 0.0), _cmd(0, -0.0)) or ("",))[0] == "vx"
    # A plan's wall time is not the plan.
    p = PathMsg(waypoints=Array.from_numpy(np.zeros((2, 2))), planning_time_ms=3.0)
    assert first_difference(p, msgspec.structs.replace(p, planning_time_ms=4.0)) is None


def test_compare_step_reports_a_missing_output() -> None:
    steps = {-1: (0, _step(-1, {})), 0: (2, _step(0, {}))}
    acks = {-1: (1, _ack(-1, {CMD: 4})), 0: (3, _ack(0, {CMD: 6}))}
    plan = plan_steps(steps, acks, {}, None, [])[1]
    recorded = {CMD: {s: Recorded(10 + s, CMD, s, _cmd(s, 0.1 * s)) for s in (5, 6)}}
    # The replayed service numbers its samples from 0: only the stamps and values must agree.
    ok: dict[str, list[Message]] = {CMD: [_cmd(0, 0.5, 5), _cmd(1, 0.6000000000000001, 6)]}
    assert compare_step(plan, recorded, ok, []) == (2, None)
    _, diff = compare_step(plan, recorded, {CMD: [_cmd(0, 0.5, 5)]}, [])
    assert diff is not None and diff.field == "count" and diff.step == 0
    assert str(diff).startswith(f"{CMD} @ 0.000000006 s (step 0): number of outputs differs")


def test_launch_record_is_required(tmp_path: Path) -> None:
    mcap = tmp_path / "recording.mcap"
    with pytest.raises(VerifyError, match=LAUNCH_NAME):
        find_launch(mcap, None)
    with pytest.raises(VerifyError, match="not a lockstep participant"):
        read_service_recording(mcap, "recorder")


# ---------------------------------------------------------------------------- end to end
def _verify(service: str, mcap: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "services.cli", "replay", "--verify", service, str(mcap)]
    return subprocess.run(
        [*cmd, "--no-progress", *extra],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )


def _output_at(mcap: Path, service: str, key: str, from_step: int) -> tuple[int, int]:
    """(step, seq) of `service`'s first output on `key` at a step from `from_step` on."""
    ack_key = keys.ack(service).key()
    prev: int | None = None
    for _, _, _, msg in iter_records(mcap, include=[ack_key]):
        assert isinstance(msg, LockstepAck)
        seq = msg.outputs[key]
        if msg.step >= from_step and prev is not None and seq > prev:
            return msg.step, prev + 1
        prev = seq
    raise AssertionError(f"no {key} output after step {from_step}")


def _altered(msg: Message) -> Message:
    if isinstance(msg, CostGrid):
        cells = msg.data.to_numpy((None, None)).copy()
        r, c = cells.shape[0] // 2, cells.shape[1] // 3
        cells[r, c] ^= 1
        return msgspec.structs.replace(msg, data=Array.from_numpy(cells, dtype="|u1"))
    if isinstance(msg, PathMsg):
        wp = msg.waypoints.to_numpy((None, 2)).copy()
        wp[len(wp) // 2, 0] += 0.01
        return msgspec.structs.replace(msg, waypoints=Array.from_numpy(wp, dtype="<f8"))
    if isinstance(msg, VelocityCommand):
        return msgspec.structs.replace(msg, vx=math.nextafter(msg.vx, math.inf))
    raise AssertionError(type(msg))


def _copy_altering(src: Path, dst: Path, alter: set[tuple[str, int]]) -> None:
    """Copy a recording, altering the outputs named by (key, seq)."""
    writer = RunWriter(dst)
    done: set[tuple[str, int]] = set()
    for key, log_ns, _, msg in iter_records(src):
        header = getattr(msg, "header", None)
        which = (key, int(header.seq)) if header is not None else None
        out = msg
        if which in alter:
            out = _altered(msg)
            done.add(which)
        writer.write(key, codec.encode(out), log_ns)
    writer.close()
    assert done == alter


@pytest.fixture
def recording(office_live_mission: MissionReport) -> Path:
    """A fresh live-map A* lockstep office mission (shared with the bit-exact test)."""
    assert office_live_mission.success, office_live_mission.reason
    assert (Path(office_live_mission.run_dir) / LAUNCH_NAME).is_file()
    return Path(office_live_mission.mcap)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_services_verify_and_an_altered_output_is_named(recording: Path, tmp_path: Path) -> None:
    t0 = time.monotonic()
    for service in ("mapper", "planner", "controller"):
        done = _verify(service, recording)
        assert done.returncode == 0, done.stdout + done.stderr
        assert f"replay --verify {service}: " in done.stdout and "bit-exact" in done.stdout
        print(done.stdout.strip())
    # One output altered, in a copy per service: the planner's path, say, is also an input of
    # the controller, which would diverge from there on.
    targets = {
        "mapper": (COSTMAP, 150, "data.data"),
        "planner": (PATH, 1, "waypoints.data"),
        "controller": (CMD, 300, "vx"),
    }
    for service, (key, from_step, field) in targets.items():
        step, seq = _output_at(recording, service, key, from_step)
        altered = tmp_path / service / "recording.mcap"
        altered.parent.mkdir()
        (altered.parent / LAUNCH_NAME).write_text((recording.parent / LAUNCH_NAME).read_text())
        _copy_altering(recording, altered, {(key, seq)})
        done = _verify(service, altered)
        assert done.returncode == 1, done.stdout + done.stderr
        line = next(ln for ln in done.stdout.splitlines() if "FAILED at" in ln)
        assert f"FAILED at {key} @ " in line and f"(step {step}): {field} differs" in line, line
        print(line)
        log = done.stdout.rsplit("the service's log: ", 1)[1].strip()
        Path(log).unlink()  # kept for a failure that was not expected
    print(f"verification wall time {time.monotonic() - t0:.1f} s")
