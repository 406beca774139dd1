"""Faults on purpose during lockstep missions: bad samples on every key, and kill -9 of services.

The tests run a whole mission under supervisord while something hostile happens beside it, and
require the mission to succeed anyway with no contact events, except where a lockstep
participant stays away past its timeout: then the mission must fail, naming it.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from proto import keys
from proto.messages import (
    Diagnostics,
    GoalStatus,
    LockstepStatus,
    Odometry,
    PositionGoal,
)
from proto.messages import Path as PathMsg
from services.recorder.reader import iter_records
from services.runtime.node import Node
from services.runtime.status import collect
from services.stack.launch import load_world
from services.stack.mission import MissionReport, run_mission
from services.stack.supervise import Stack
from sim.core import SimConfig
from tests.support import python_process, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

SERVICES = ("sim", "mapper", "planner", "controller", "recorder")


def poses_in(path: Path) -> list[tuple[int, Odometry]]:
    """(receive time ns, pose) of every recorded pose, in file order."""
    out = []
    for key, lt, _, msg in iter_records(path):
        if key.endswith("/sim/pose"):
            assert isinstance(msg, Odometry)
            out.append((lt, msg))
    return out


def assert_success(report: MissionReport) -> None:
    assert report.success, report.json()
    assert report.contacts == 0, report.json()


def test_bad_samples_on_every_subscribed_key_leave_every_service_running(tmp_path: Path) -> None:
    inside = load_world("office").boxes[0][:2]
    sent: dict[str, int] = {}
    seen: dict[str, Any] = {}

    def fuzz(stack: Stack) -> None:
        proc = python_process(
            [
                "-m",
                "tests.fuzzer",
                "--connect",
                stack.stack.endpoint,
                "--rate",
                "40",
                "--duration",
                "12",
                "--inside",
                f"{inside[0]},{inside[1]}",
            ]
        )
        out = proc.communicate(timeout=120)[0].decode()
        sent.update(json.loads(out.strip().splitlines()[-1]))
        seen.update(collect(stack.runtime(), wait_s=3.0))

    report = run_mission(
        "office",
        None,
        map_mode="static",
        lockstep=True,
        timeout_s=300,
        run_dir=tmp_path,
        convert_rrd=False,
        during=fuzz,
    )
    assert_success(report)
    print(f"\nfuzzer sent {sum(sent.values())} bad samples: {sent}")
    assert sum(sent.values()) > 5000
    assert set(SERVICES) <= set(seen["alive"]), seen["alive"]
    for service in ("sim", "mapper", "planner", "controller"):
        errors = seen["diagnostics"][service]["decode_errors"]
        print(f"{service}: {sum(errors.values())} bad samples counted on {len(errors)} keys")
        assert sum(errors.values()) > 0, f"{service} counted no bad samples"
    assert (
        seen["diagnostics"]["planner"]["values"].get("failures", 0) >= 1
    )  # impossible goals refused


def test_killing_each_service_in_turn_does_not_stop_the_mission(tmp_path: Path) -> None:
    # Live mapping: a restarted mapper takes up the last map from the router's store, and
    # while a participant is down the lockstep world waits for it.
    kills: list[tuple[str, int]] = []
    restarted: dict[str, int] = {}
    # Wall time this watcher last received a pose, when the recorder was killed: in lockstep the
    # world may stand still (waiting for a restarted participant) just before, and a pose that
    # was never published is not one the recorder lost.
    last_pose_ns = {"now": 0, "at_recorder_kill": 0}

    def kill_each(stack: Stack) -> None:
        # Each kill hits a robot under way: on a fresh clone the first plan waits for the
        # planner's JIT compile, so a fixed delay after the goal could find it still idle.
        state = {"s": ""}
        with Node("faults", stack.runtime()) as node:
            node.subscribe(
                keys.CONTROLLER_STATUS, lambda m, k: state.update(s=m.state), mode="latest"
            )
            node.subscribe(
                keys.POSE, lambda m, k: last_pose_ns.update(now=time.time_ns()), mode="latest"
            )
            for name in ("controller", "mapper", "planner", "recorder"):
                assert node.spin(until=lambda: state["s"] == "following", timeout_s=180), (
                    f"the robot was not under way before killing {name}: {state['s']!r}"
                )
                # 0.3 s wall of walking (a few metres in lockstep): all four kills fit in
                # the office route
                node.spin(timeout_s=0.3)
                if name == "recorder":
                    last_pose_ns["at_recorder_kill"] = last_pose_ns["now"]
                kill_one(stack, name)
                node.spin(timeout_s=0.3)  # drain statuses sent before the kill
                state["s"] = ""

    def kill_one(stack: Stack, name: str) -> None:
        pid = stack.pid_of(name)
        kills.append((name, time.time_ns()))
        os.kill(pid, signal.SIGKILL)

        def back() -> bool:
            return stack.pid_of(name) not in (0, pid) and name in stack.alive()

        wait_for(back, 60, f"{name} to restart")
        restarted[name] = time.time_ns()

    report = run_mission(
        "office",
        None,
        map_mode="live",
        lockstep=True,
        timeout_s=300,
        run_dir=tmp_path,
        convert_rrd=False,
        during=kill_each,
        # The 2-D lidar alone feeds the live map here: what a killed recorder loses is its
        # unflushed chunk, measured against the last pose; the 3-D clouds' volume, on a
        # machine the lockstep run saturates, would add the transit lag of the bus as well.
        settings={"sim": ["cloud_enabled=false", "depth_enabled=false"]},
    )
    assert [k for k, _ in kills] == ["controller", "mapper", "planner", "recorder"]
    assert_success(report)
    files = sorted(tmp_path.glob("recording*.mcap"), key=lambda f: f.stat().st_mtime)
    assert len(files) == 2, files
    # The new mapper took up the map on the bus, and the robot waited for it.
    restored = [
        m.values.get("restored_cells", 0.0)
        for f in files
        for _, _, _, m in iter_records(f, ["footpath/*/mapper/diagnostics"])
        if isinstance(m, Diagnostics)
    ]
    assert max(restored) > 1000, "the restarted mapper did not restore the map from the bus"
    # While the mapper was down the world waited for it (a lockstep participant): simulated
    # time stood still at the step it had not answered, so the robot never walked on a map
    # that had stopped following the world (in real time `hold_without` stops the robot).
    t_kill_map, t_back_map = dict(kills)["mapper"], restarted["mapper"]
    down_map = [msg for lt, msg in poses_in(files[0]) if t_kill_map <= lt <= t_back_map]
    span_s = (down_map[-1].header.stamp_ns - down_map[0].header.stamp_ns) / 1e9 if down_map else 0
    print(
        f"\nmapper down {(t_back_map - t_kill_map) / 1e9:.1f} s wall: simulated time went on "
        f"{span_s:.2f} s; restored {max(restored):.0f} cells"
    )
    assert span_s <= 0.1  # the step under way when it was killed, at most
    first = poses_in(files[0])
    second = poses_in(files[1])
    t_kill_recorder = dict(kills)["recorder"]
    lost_tail_s = (last_pose_ns["at_recorder_kill"] - first[-1][0]) / 1e9
    gap_s = (second[0][0] - first[-1][0]) / 1e9
    print(
        f"\nkilled recorder: the first file ends {lost_tail_s:.2f} s before the last pose "
        f"published before the kill ({(t_kill_recorder - first[-1][0]) / 1e9:.2f} s before the "
        f"kill); the new file starts {gap_s:.2f} s after it ends"
    )
    assert lost_tail_s <= 1.0
    assert len(second) > 0
    # While the controller was down (lockstep), the world waited for it at the step it had not
    # answered: the robot barely moved until the new controller answered.
    t_kill_ctl, t_back_ctl = dict(kills)["controller"], restarted["controller"]
    down = [(msg.x, msg.y) for lt, msg in first if t_kill_ctl <= lt <= t_back_ctl]
    moved = float(np.hypot(*(np.array(down[-1]) - np.array(down[0])))) if len(down) > 1 else 0.0
    print(
        f"controller down {(t_back_ctl - t_kill_ctl) / 1e9:.1f} s wall: "
        f"the robot moved {moved:.3f} m"
    )
    assert moved < 0.25


def test_with_the_controller_killed_the_watchdog_stops_the_robot(tmp_path: Path) -> None:
    """Real time: no command for 0.5 s stops the robot before the controller is back."""
    kill: dict[str, int] = {}

    def kill_controller(stack: Stack) -> None:
        time.sleep(4.0)  # well under way to the goal
        pid = stack.pid_of("controller")
        kill["t"] = time.time_ns()
        # Hung first, then dead: a kill -9 alone lets the supervisor bring a new controller
        # back in well under a second on a warm machine, sometimes before the robot is at
        # rest, and then the watchdog's stop cannot be seen.
        os.kill(pid, signal.SIGSTOP)
        time.sleep(2.0)
        os.kill(pid, signal.SIGKILL)

    report = run_mission(
        "office",
        (8.0, 3.0),
        map_mode="static",
        lockstep=False,
        timeout_s=120,
        run_dir=tmp_path,
        convert_rrd=False,
        during=kill_controller,
    )
    assert_success(report)
    poses = poses_in(tmp_path / "recording.mcap")
    before = [msg for lt, msg in poses if lt < kill["t"]]
    after = [msg for lt, msg in poses if lt >= kill["t"]]
    # Forward speed: the gait's sway makes the lateral speed swing on its own.
    speed0 = float(before[-1].vx)
    assert speed0 > 0.2, (
        f"the robot was not walking when the controller was killed ({speed0:.2f} m/s)"
    )
    t0 = before[-1].header.stamp_ns
    stopped = next(m.header.stamp_ns for m in after if abs(m.vx) < 0.02)
    # The watchdog drops the setpoint to zero 0.5 s after the last command; then a biped
    # cannot stop dead: the cylinder brakes at its acceleration limit, the stepping walker
    # finishes its step and takes the steps its capture point needs (up to two more).
    cfg = SimConfig()
    braking_s = (
        speed0 / cfg.robot.max_accel_mps2
        if cfg.walker == "cylinder"
        else 3 * cfg.robot.stepping.step_period_s
    )
    allowed_s = 0.5 + braking_s + 0.15
    print(
        f"\ncontroller killed at {speed0:.2f} m/s: at rest after {(stopped - t0) / 1e9:.2f} s "
        f"(watchdog 0.5 s + braking {braking_s:.2f} s)"
    )
    assert (stopped - t0) / 1e9 <= allowed_s


def test_a_refused_goal_leaves_the_plan_that_a_restarted_controller_resumes(
    tmp_path: Path,
) -> None:
    # Robot under way; a goal inside a wall is refused on the goal-status key while the robot
    # walks on; then kill -9 the controller: its successor fetches the latched path, which
    # holds the plan being followed (never the refusal), and the mission ends at the goal.
    seen: dict[str, Any] = {"refusal": None, "states_after": []}
    wall = load_world("office").boxes[0]
    inside = (float(wall[0]), float(wall[1]))

    def refuse_then_kill(stack: Stack) -> None:
        state = {"s": "", "goal": ""}
        answers: list[GoalStatus] = []
        with Node("faults", stack.runtime()) as node:
            node.subscribe(
                keys.CONTROLLER_STATUS,
                lambda m, k: state.update(s=m.state, goal=m.goal_id),
                mode="latest",
            )
            node.subscribe(keys.GOAL_STATUS, lambda m, k: answers.append(m), mode="queue")
            assert node.spin(until=lambda: state["s"] == "following", timeout_s=180)
            mission_goal = state["goal"]
            goals = node.publisher(keys.GOAL)
            wait_for(lambda: goals.has_subscribers, 10, "the planner's goal subscription")
            goals.put(PositionGoal(goal_id="into-the-wall", x=inside[0], y=inside[1]))
            assert node.spin(
                until=lambda: any(a.goal_id == "into-the-wall" for a in answers), timeout_s=60
            )
            seen["refusal"] = next(a for a in answers if a.goal_id == "into-the-wall")
            node.spin(timeout_s=0.5)
            seen["goal_after_refusal"] = (state["s"], state["goal"], mission_goal)
            pid = stack.pid_of("controller")
            os.kill(pid, signal.SIGKILL)
            wait_for(
                lambda: (
                    stack.pid_of("controller") not in (0, pid) and "controller" in stack.alive()
                ),
                60,
                "the controller to restart",
            )
            state["s"] = ""
            assert node.spin(until=lambda: state["s"] == "following", timeout_s=60), state
            seen["states_after"].append((state["s"], state["goal"]))

    report = run_mission(
        "office",
        None,
        map_mode="static",
        lockstep=True,
        timeout_s=300,
        run_dir=tmp_path,
        convert_rrd=False,
        during=refuse_then_kill,
    )
    refusal = seen["refusal"]
    assert refusal is not None and refusal.state == "refused", refusal
    assert refusal.status == "goal_in_collision"
    state, goal, mission_goal = seen["goal_after_refusal"]
    assert (state, goal) == ("following", mission_goal), "the refusal stopped the robot"
    assert seen["states_after"] == [("following", mission_goal)], seen
    assert_success(report)
    # The latched path never held the refusal.
    paths = [m for _, _, _, m in iter_records(report.mcap, include=[keys.PATH.key()])]
    assert paths and all(isinstance(p, PathMsg) and p.goal_id != "into-the-wall" for p in paths)


def test_a_participant_gone_past_its_timeout_fails_the_mission_and_rejoins(
    tmp_path: Path,
) -> None:
    """Lockstep: the planner hangs (SIGSTOP, so the supervisor does not restart it) past its
    2 s timeout; the mission fails naming it, with no hang; killed, it is restarted by the
    supervisor and rejoins the barrier, and the world goes on."""
    seen: dict[str, Any] = {}

    def hang_then_kill(stack: Stack) -> None:
        statuses: list[LockstepStatus] = []
        clock: dict[str, int] = {"t": 0}
        state = {"s": ""}
        with Node("faults", stack.runtime()) as node:
            node.subscribe(keys.LOCKSTEP, lambda m, k: statuses.append(m), mode="queue")
            node.subscribe(keys.POSE, lambda m, k: clock.update(t=m.header.stamp_ns))
            node.subscribe(
                keys.CONTROLLER_STATUS, lambda m, k: state.update(s=m.state), mode="latest"
            )
            assert node.spin(until=lambda: state["s"] == "following", timeout_s=180)
            pid = stack.pid_of("planner")
            os.kill(pid, signal.SIGSTOP)
            t_stop = time.monotonic()
            assert node.spin(until=lambda: any(s.failed for s in statuses), timeout_s=30)
            seen["named_after_s"] = time.monotonic() - t_stop
            seen["failure"] = next(s for s in statuses if s.failed)
            t_held = clock["t"]
            node.spin(timeout_s=1.0)
            seen["clock_moved_while_failed"] = clock["t"] - t_held
            os.kill(pid, signal.SIGKILL)
            wait_for(
                lambda: stack.pid_of("planner") not in (0, pid) and "planner" in stack.alive(),
                60,
                "the planner to restart",
            )
            assert node.spin(
                until=lambda: any("is back" in s.message for s in statuses), timeout_s=60
            ), [s.message for s in statuses]
            t_back = clock["t"]
            assert node.spin(until=lambda: clock["t"] > t_back + 500_000_000, timeout_s=60)
            seen["rejoined"] = statuses[-1]

    report = run_mission(
        "office",
        None,
        map_mode="static",
        lockstep=True,
        timeout_s=300,
        run_dir=tmp_path,
        convert_rrd=False,
        during=hang_then_kill,
        settings={"sim": ["lockstep_timeouts={planner = 2.0}"]},
    )
    failure = seen["failure"]
    assert failure.failed == ("planner",), failure
    assert "'planner'" in failure.message and "2.0 s timeout" in failure.message
    # Counted from the step the planner left unanswered, which may have begun just before the
    # stop; so at least its timeout less a step's wall time, and no hang.
    assert 2.0 - 0.5 <= seen["named_after_s"] < 10.0
    assert seen["clock_moved_while_failed"] == 0  # the world waited for it
    assert not report.success
    assert report.reason.startswith("lockstep: lockstep participant 'planner'"), report.reason
    assert report.contacts == 0
    assert seen["rejoined"].failed == (), seen["rejoined"]
