"""The simulator as a real process on a real router: topics, commands, watchdog, goto, lockstep."""

from __future__ import annotations

import math
import subprocess
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from proto import keys
from proto.messages import (
    Clock,
    ContactEvent,
    ControllerStatus,
    Diagnostics,
    Header,
    LaserScan,
    LockstepAck,
    LockstepStatus,
    LockstepStep,
    Odometry,
    PeopleState,
    PointCloud,
    PositionGoal,
    VelocityCommand,
)
from services.runtime.node import Node
from sim.world import load_world
from tests.support import python_process, runtime_for, stop_process

T0_NS = 1_000_000_000  # the simulator's clock starts at 1 s (0 means "unset" on the bus)


@contextmanager
def sim_process(endpoint: str, robot: str, *args: str) -> Iterator[subprocess.Popen[bytes]]:
    proc = python_process(["-m", "sim", "--connect", endpoint, "--robot", robot, *args])
    try:
        yield proc
    finally:
        code = stop_process(proc)
        assert code == 0, f"sim exited with {code}"


class Probe:
    """A test node recording what the simulator publishes for one robot."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.poses: list[Odometry] = []
        self.clocks: list[Clock] = []
        self.scans: list[LaserScan] = []
        self.contacts: list[ContactEvent] = []
        self.goto: list[ControllerStatus] = []
        self.diag: list[Diagnostics] = []
        self.clouds: list[PointCloud] = []
        self.depths: list[PointCloud] = []
        node.subscribe(keys.POSE, lambda m, k: self.poses.append(m), mode="queue")
        node.subscribe(keys.CLOCK, lambda m, k: self.clocks.append(m), mode="queue")
        node.subscribe(keys.SCAN, lambda m, k: self.scans.append(m), mode="queue")
        node.subscribe(keys.CONTACT, lambda m, k: self.contacts.append(m), mode="queue")
        node.subscribe(keys.GOTO_STATUS, lambda m, k: self.goto.append(m), mode="queue")
        node.subscribe(keys.diagnostics("sim"), lambda m, k: self.diag.append(m), mode="queue")
        node.subscribe(keys.CLOUD, lambda m, k: self.clouds.append(m), mode="queue")
        node.subscribe(keys.DEPTH, lambda m, k: self.depths.append(m), mode="queue")

    def spin_until(self, pred: Callable[[], bool], timeout_s: float, what: str) -> None:
        if not self.node.spin(until=pred, timeout_s=timeout_s):
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


# Per walker: the longest the watchdog stop may take from the last command (the cylinder's
# 0.5 s ramp; the biped finishes its step, takes its stopping steps and settles), and how far
# the body stays from a wall it backs into (the cylinder's radius; the biped's shoulders).
STOP_S = {"cylinder": 1.5, "stepping": 2.5}
BODY_DEPTH_M = {"cylinder": 0.25, "stepping": 0.17}


@pytest.mark.parametrize("walker", ["stepping", "cylinder"])
def test_realtime_sim_publishes_and_obeys_commands_and_the_watchdog(
    router_endpoint: str, walker: str
) -> None:
    rt = runtime_for(router_endpoint, robot=f"rt_{walker}")
    with Node("probe", rt) as node:
        probe = Probe(node)
        t0 = time.monotonic()
        with sim_process(
            router_endpoint, f"rt_{walker}", "--world", "corridor", "--set", f'walker="{walker}"'
        ):
            probe.spin_until(lambda: bool(probe.poses and probe.scans), 20, "first pose and scan")
            startup_s = time.monotonic() - t0
            assert startup_s < 8.0, f"start-up took {startup_s:.1f} s"
            # Clock, pose and scan carry simulated time; the pose is the world's start.
            p0 = probe.poses[-1]
            assert (p0.x, p0.y) == pytest.approx((1.0, 0.9), abs=0.01)
            scan = probe.scans[-1]
            ranges = scan.ranges.to_numpy((360,))
            assert scan.sensor_pose.z == pytest.approx(0.5)
            # Corridor inner faces at y = 0.1 and 1.7: the beams left and right see them.
            inc, a0 = scan.angle_increment_rad, scan.angle_min_rad
            left = ranges[round((math.pi / 2 - a0) / inc)]
            right = ranges[round((-math.pi / 2 - a0) / inc)]
            assert left == pytest.approx(0.8, abs=0.05) and right == pytest.approx(0.8, abs=0.05)
            probe.spin_until(lambda: len(probe.clocks) >= 3, 10, "clock messages")
            stamps = [c.header.stamp_ns for c in probe.clocks]
            assert stamps == sorted(stamps) and all(s % 50_000_000 == 0 for s in stamps)

            # Walk forward with a stream of commands (as a controller at 20 Hz would).
            cmd_pub = node.publisher(keys.CMD_VEL, express=True)
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                cmd_pub.put(VelocityCommand(vx=0.5))
                node.spin_once(0.05)
            moved = probe.poses[-1].x - p0.x
            assert moved > 0.4, f"moved only {moved:.2f} m"
            # Commands stop: the watchdog halts the robot within 0.5 s of simulated time
            # (plus the deceleration ramp).
            stop_stamp = probe.poses[-1].header.stamp_ns
            probe.spin_until(
                lambda: (
                    abs(probe.poses[-1].vx) < 0.01
                    and probe.poses[-1].header.stamp_ns > stop_stamp + 1_000_000_000
                ),
                10,
                "the watchdog stop",
            )
            halted = next(
                p for p in probe.poses if p.header.stamp_ns > stop_stamp and abs(p.vx) < 0.01
            )
            assert halted.header.stamp_ns - stop_stamp < STOP_S[walker] * 1e9
            x_rest = probe.poses[-1].x
            node.spin(timeout_s=0.5)
            assert abs(probe.poses[-1].x - x_rest) < 0.005

            # Back into the corridor's closed end: the body stops at the wall, with contacts.
            n_contacts = len(probe.contacts)
            deadline = time.monotonic() + 8.0
            while time.monotonic() < deadline and len(probe.contacts) == n_contacts:
                cmd_pub.put(VelocityCommand(vx=-0.5))
                node.spin_once(0.05)
            assert len(probe.contacts) > n_contacts, "no contact event"
            assert probe.contacts[-1].other == "wall2"
            assert probe.poses[-1].x > 0.1 + BODY_DEPTH_M[walker] - 0.02  # face at x = 0.1


def test_goto_walks_to_the_target_and_reports_reached_with_the_3d_lidar_and_depth_on(
    router_endpoint: str,
) -> None:
    rt = runtime_for(router_endpoint, robot="gt1")
    with Node("probe", rt) as node:
        probe = Probe(node)
        with sim_process(
            router_endpoint,
            "gt1",
            "--world",
            "corridor",
            "--speed",
            "10",
            "--set",
            "cloud_enabled=true",
            "--set",
            "depth_enabled=true",
        ):
            probe.spin_until(
                lambda: bool(probe.poses and probe.clouds and probe.depths), 20, "pose and clouds"
            )
            depth = probe.depths[-1]
            assert depth.header.frame_id == "depth"
            assert depth.sensor_pose.z == pytest.approx(1.0)
            assert depth.sensor_pose.pitch == pytest.approx(math.radians(45.0))
            dpts = depth.points.to_numpy((None, 3))
            assert len(dpts) > 1000 and float(dpts[:, 0].max()) <= 4.0
            cloud = probe.clouds[-1]
            pts = cloud.points.to_numpy((None, 3))
            assert cloud.sensor_pose.z == pytest.approx(1.45)
            assert len(pts) > 1000
            # Walls and floor: some points lie on the floor (z = -1.45 in the sensor frame).
            assert (abs(pts[:, 2] + 1.45) < 0.05).sum() > 50
            goto = node.publisher(keys.GOTO)
            goal = PositionGoal(goal_id="g7", x=6.0, y=0.9, position_tolerance_m=0.15)
            probe.spin_until(lambda: bool(goto.put(goal)) and bool(probe.goto), 10, "goto status")
            probe.spin_until(
                lambda: bool(probe.goto) and probe.goto[-1].state in ("reached", "blocked"),
                30,
                "the goto walk to end",
            )
            last = probe.goto[-1]
            assert last.state == "reached", last.message
            assert last.goal_id == "g7" and last.controller == "sim_goto"
            p = probe.poses[-1]
            assert math.hypot(p.x - 6.0, p.y - 0.9) < 0.2


class _Participant:
    """A lockstep participant by hand, over the real bus: answers each `LockstepStep` with a
    command that depends only on the step, and its acknowledgement releasing it."""

    def __init__(self, node: Node, name: str, delays: dict[int, float]) -> None:
        self.node, self.name, self.delays = node, name, delays
        self.cmd_pub = node.publisher(keys.CMD_VEL, express=True)
        self.ack_pub = node.publisher(keys.ack(name), express=True)
        self.acks: dict[int, LockstepAck] = {}
        self.answer_until: int | None = None  # stop answering after this step (a dead one)
        self.warmup_s = 0.0  # before answering the join: wall-stamped commands
        self.t0 = time.monotonic()
        node.subscribe(keys.STEP, self.on_step, mode="queue")
        node.every(0.05, self.tick, wall=True)

    def tick(self, now_ns: int) -> None:
        if time.monotonic() - self.t0 < self.warmup_s:  # not yet following the simulator
            self.cmd_pub.put(VelocityCommand(header=Header(stamp_ns=time.time_ns()), vx=0.3))

    def on_step(self, step: LockstepStep, key: str) -> None:
        k = step.step
        if k in self.acks:
            self.ack_pub.put(self.acks[k])
            return
        if self.answer_until is not None and k > self.answer_until:
            return
        if k == -1 and time.monotonic() - self.t0 < self.warmup_s:
            return  # still starting: the simulator resends the join
        if k in self.delays:
            time.sleep(self.delays[k])  # a loaded machine
        if k >= 0:
            self.cmd_pub.put(
                VelocityCommand(
                    header=Header(stamp_ns=step.header.stamp_ns, frame_id="base"),
                    vx=0.8,
                    vy=0.2 * math.sin(k / 7),
                    wz=0.6 * math.cos(k / 11),
                )
            )
        ack = LockstepAck(
            header=Header(stamp_ns=step.header.stamp_ns),
            step=k,
            participant=self.name,
            outputs=self.node.outputs(),
        )
        self.acks[k] = ack
        self.ack_pub.put(ack)


def _lockstep_args(name: str, timeout_s: float) -> tuple[str, ...]:
    return (
        "--mode",
        "lockstep",
        "--set",
        f'lockstep_participants=["{name}"]',
        "--set",
        f"lockstep_timeouts={{{name} = {timeout_s}}}",
    )


def _lockstep_run(
    endpoint: str,
    robot: str,
    periods: int,
    delays: dict[int, float],
    warmup_s: float = 0.0,
    walker: str = "cylinder",
) -> tuple[list[tuple[Any, ...]], list[bytes]]:
    """Drive a lockstep sim with a participant whose commands depend only on the step; it
    sleeps `delays[step]` wall seconds before answering some steps (a loaded machine) and,
    for the first `warmup_s`, sends wall-stamped commands and does not join yet."""
    rt = runtime_for(endpoint, robot=robot)
    with Node("probe", rt) as node:
        probe = Probe(node)
        part = _Participant(node, "probe", delays)
        part.warmup_s = warmup_s
        end = T0_NS + periods * 50_000_000
        args = _lockstep_args("probe", 2.0)
        with sim_process(
            endpoint, robot, "--world", "office", *args, "--set", f'walker="{walker}"'
        ):
            probe.spin_until(
                lambda: bool(probe.poses) and probe.poses[-1].header.stamp_ns >= end,
                60,
                f"{periods} lockstep periods",
            )
        poses = [
            (p.header.stamp_ns, p.x, p.y, p.yaw, p.vx, p.vy, p.wz)
            for p in probe.poses
            if p.header.stamp_ns <= end
        ]
        scans = [s.ranges.data for s in probe.scans if s.header.stamp_ns < end]
        failed = max((d.values.get("lockstep_failed", 0.0) for d in probe.diag), default=0.0)
        assert failed == 0.0
        return poses, scans


@pytest.mark.parametrize("walker", ["cylinder", "stepping"])
def test_lockstep_runs_are_bit_for_bit_repeatable(router_endpoint: str, walker: str) -> None:
    periods = 80  # 4 s of simulated time
    poses_a, scans_a = _lockstep_run(router_endpoint, f"ls_a_{walker}", periods, {}, walker=walker)
    # Run b answers late several times, and its participant sends wall-stamped commands and
    # joins late (2.5 s, past its 2 s timeout): neither may change a single bit.
    poses_b, scans_b = _lockstep_run(
        router_endpoint,
        f"ls_b_{walker}",
        periods,
        {5: 0.3, 30: 0.5, 31: 0.2},
        warmup_s=2.5,
        walker=walker,
    )
    assert len(poses_a) == periods * 5 + 1  # 100 Hz poses, from t = 0, each sent once
    assert [p[0] for p in poses_a] == [T0_NS + k * 10_000_000 for k in range(periods * 5 + 1)]
    assert poses_a == poses_b  # exact floats
    assert scans_a == scans_b
    travelled = math.hypot(poses_a[-1][1] - poses_a[0][1], poses_a[-1][2] - poses_a[0][2])
    assert travelled > 1.0  # the commands really moved the robot


def test_a_silent_participant_is_named_the_world_waits_and_it_rejoins(
    router_endpoint: str,
) -> None:
    rt = runtime_for(router_endpoint, robot="ls_m")
    with Node("probe", rt) as node:
        probe = Probe(node)
        statuses: list[LockstepStatus] = []
        node.subscribe(keys.LOCKSTEP, lambda m, k: statuses.append(m), mode="queue")
        part = _Participant(node, "probe", {})
        part.answer_until = 10  # then silent, as a participant that has died
        with sim_process(
            router_endpoint, "ls_m", "--world", "office", *_lockstep_args("probe", 1.0)
        ) as proc:
            probe.spin_until(lambda: any(s.failed for s in statuses), 20, "a named failure")
            t_failed = time.monotonic()
            failed = next(s for s in statuses if s.failed)
            assert failed.failed == ("probe",) and failed.step == 11
            assert "'probe'" in failed.message and "step 11" in failed.message
            assert "1.0 s timeout" in failed.message
            t_sim = probe.clocks[-1].header.stamp_ns
            assert t_sim == T0_NS + 11 * 50_000_000  # the world waits at the silent step
            node.spin(timeout_s=1.0)
            assert probe.clocks[-1].header.stamp_ns == t_sim
            part.answer_until = None  # back (a restarted participant answers the same way)
            probe.spin_until(
                lambda: probe.clocks[-1].header.stamp_ns > t_sim + 1_000_000_000,
                20,
                "the world going on after the participant rejoined",
            )
            assert any("is back" in s.message and not s.failed for s in statuses)
            assert time.monotonic() - t_failed < 20
        out = proc.stdout.read().decode() if proc.stdout else ""
        assert "did not acknowledge step 11" in out


def test_a_bad_world_file_exits_2_naming_file_and_line(
    router_endpoint: str, tmp_path: Path
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot]\nx = 1.0\ny = 1.0\n[[wall]]\nstart = [0.0, 0.0]\nend = [1.0, 'x']\n")
    proc = python_process(["-m", "sim", "--connect", router_endpoint, "--world", str(bad)])
    try:
        out, _ = proc.communicate(timeout=30)
    finally:
        stop_process(proc)
    assert proc.returncode == 2
    assert f"{bad}:6:" in out.decode()


def test_a_world_with_people_publishes_where_each_one_is(
    router_endpoint: str, tmp_path: Path
) -> None:
    world = tmp_path / "people.toml"
    world.write_text(PEOPLE_WORLD)
    people = load_world(str(world)).people
    rt = runtime_for(router_endpoint, robot="pp1")
    with Node("probe", rt) as node:
        got: list[PeopleState] = []
        node.subscribe(keys.PEOPLE, lambda m, k: got.append(m), mode="queue")
        with sim_process(router_endpoint, "pp1", "--world", str(world), "--speed", "5"):
            if not node.spin(until=lambda: len(got) >= 20, timeout_s=30):
                raise AssertionError("timed out waiting for 20 people states")
    for msg in got:
        assert [p.name for p in msg.people] == ["alice", "bob"]
        t = msg.header.stamp_ns / 1e9
        for p, person in zip(msg.people, people, strict=True):
            assert (p.x, p.y, p.yaw) == pytest.approx(person.at(t))
            assert p.radius_m == person.radius_m
    # They move: alice at 1 m/s, 10 states a second of simulated time.
    span = (got[-1].header.stamp_ns - got[0].header.stamp_ns) / 1e9
    assert span == pytest.approx((len(got) - 1) / 10, abs=1e-9)


PEOPLE_WORLD = """
name = "two_people"
bounds = [-1.0, -3.0, 9.0, 3.0]
[robot]
x = 0.0
y = 0.0
[[person]]
name = "alice"
route = [[4.0, -2.0], [4.0, 2.0]]
[[person]]
name = "bob"
route = [[6.0, 2.0], [6.0, -2.0], [8.0, -2.0]]
mode = "loop"
speed_mps = 0.8
"""
