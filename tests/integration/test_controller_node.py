"""The controller process on a real router, driven in lockstep by a kinematic stand-in simulator.

The test plays the simulator's part of the lockstep protocol (`services.runtime.lockstep`):
publish Clock and Pose for a 50 ms period, then the `LockstepStep` naming the controller;
wait for its acknowledgement and take the command it releases; integrate the command for the
period, repeat. It checks that the controller answers every step (also when idle), follows an
"ok" path to "reached", ignores and reports failed plans, stops on a stale pose, that its gate
stops the robot before lethal cost, and that a repeated step gets the same answer again.
"""

from __future__ import annotations

import math
import subprocess
import time
from collections.abc import Iterator

import numpy as np
import pytest

from proto import keys
from proto.arrays import Array
from proto.messages import (
    LETHAL_OBSTACLE,
    Clock,
    ControllerStatus,
    CostGrid,
    Header,
    LockstepAck,
    LockstepStep,
    Odometry,
    Path,
    Pose2D,
    PositionGoal,
    VelocityCommand,
)
from services.controller.geometry import Pose, Twist, integrate_twist, wrap_angle
from services.runtime.config import RuntimeConfig
from services.runtime.node import Node
from tests import support
from tests.support import python_process, stop_process

PERIOD_NS = 50_000_000
T0_NS = 1_000_000_000_000  # sim time 1000 s: far below wall-clock stamps, so they cannot match


@pytest.fixture(scope="module")
def controller(router_endpoint: str) -> Iterator[subprocess.Popen[bytes]]:
    """One controller process for the module, ready once it publishes (on wall time)."""
    proc = python_process(["-m", "services.controller", "--connect", router_endpoint])
    try:
        with Node("ctlwait", support.runtime_for(router_endpoint)) as node:
            wait_alive(node, proc)
        yield proc
    finally:
        assert stop_process(proc) == 0


class Lockstep:
    """A kinematic holonomic robot answering to the controller in lockstep."""

    def __init__(self, node: Node, pose: Pose) -> None:
        self.node = node
        self.pose = pose
        self.t_ns = T0_NS
        self.cmds: list[VelocityCommand] = []
        self.status: ControllerStatus | None = None
        self.clock_pub = node.publisher(keys.CLOCK)
        self.pose_pub = node.publisher(keys.POSE)
        self.step_pub = node.publisher(keys.STEP)
        self.path_pub = node.publisher(keys.PATH, latched=True)
        self.cost_pub = node.publisher(keys.COSTMAP, latched=True)
        self.acks: dict[int, LockstepAck] = {}
        node.subscribe(keys.CMD_VEL, lambda m, k: self.cmds.append(m), mode="queue")
        node.subscribe(keys.CONTROLLER_STATUS, self._on_status, mode="latest")
        node.subscribe(keys.ack("controller"), self._on_ack, mode="queue")
        self.pose_stamp_ns = self.t_ns
        self.cmd_key = keys.CMD_VEL.key(node.robot)

    def _on_ack(self, msg: LockstepAck, key: str) -> None:
        self.acks[msg.step] = msg

    def _on_status(self, msg: ControllerStatus, key: str) -> None:
        self.status = msg

    def state(self) -> str:
        return self.status.state if self.status is not None else "(no status yet)"

    def answer(self, step: int) -> VelocityCommand | None:
        """The command that the controller's acknowledgement of `step` releases."""
        ack = self.acks.get(step)
        if ack is None:
            return None
        want = ack.outputs.get(self.cmd_key)
        return next((c for c in self.cmds if c.header.seq == want), None)

    def send_step(self, step: int, t: int) -> LockstepStep:
        msg = LockstepStep(
            header=Header(stamp_ns=t),
            step=step,
            period_ns=PERIOD_NS,
            participants=("controller",),
            released={
                k: v for k, v in self.node.outputs().items() if k.endswith(("/clock", "/pose"))
            },
        )
        self.step_pub.put(msg)
        return msg

    def step(self, publish_pose: bool = True) -> VelocityCommand:
        """One lockstep period; returns the command that answered it."""
        t = self.t_ns
        k = (t - T0_NS) // PERIOD_NS
        self.cmds = self.cmds[-200:]
        self.clock_pub.put(Clock(header=Header(stamp_ns=t), mode="lockstep", step=k))
        if publish_pose:
            self.pose_stamp_ns = t
            p = self.pose
            self.pose_pub.put(Odometry(header=Header(stamp_ns=t), x=p.x, y=p.y, yaw=p.yaw))
        # The step is resent until answered, as the simulator does: samples put right after
        # a publisher is declared can be lost while the router propagates subscriptions.
        for _ in range(6):
            self.send_step(k, t)
            if self.node.spin(until=lambda: self.answer(k) is not None, timeout_s=0.5):
                break
        else:
            ack = self.acks.get(k)
            last = [(c.header.seq, c.header.stamp_ns) for c in self.cmds[-3:]]
            raise AssertionError(
                f"no answer to step {k} (sim time {t}) within 3 s: ack {ack}, commands {last}"
            )
        cmd = self.answer(k)
        assert cmd is not None
        assert cmd.header.stamp_ns == t, "the command is stamped with the step's time"
        nxt = integrate_twist(self.pose, Twist(cmd.vx, cmd.vy, cmd.wz), 0.05)[0]
        self.pose = Pose(float(nxt[0]), float(nxt[1]), float(nxt[2]))
        self.t_ns += PERIOD_NS
        return cmd

    def first_step(self) -> None:
        """A participant's first step: answered, but by no command stamped at it."""
        t = self.t_ns
        k = (t - T0_NS) // PERIOD_NS
        self.clock_pub.put(Clock(header=Header(stamp_ns=t), mode="lockstep", step=k))
        p = self.pose
        self.pose_pub.put(Odometry(header=Header(stamp_ns=t), x=p.x, y=p.y, yaw=p.yaw))
        for _ in range(6):
            self.send_step(k, t)
            if self.node.spin(until=lambda: k in self.acks, timeout_s=0.5):
                break
        else:
            raise AssertionError(f"no answer to step {k} within 3 s")
        cmd = self.answer(k)
        assert cmd is None or cmd.header.stamp_ns != t
        self.t_ns += PERIOD_NS

    def advance_at_rest(self) -> None:
        """Simulate one period without an answer, as the simulator does after its timeout."""
        self.t_ns += PERIOD_NS

    def put_path(
        self, waypoints: list[tuple[float, float]], goal_id: str, status: str = "ok"
    ) -> None:
        """Publish a path and step until the controller's status shows it."""
        msg = Path(
            header=Header(stamp_ns=self.t_ns),
            goal_id=goal_id,
            status=status,  # type: ignore[arg-type]
            message="" if status == "ok" else "test says no",
            waypoints=Array.from_numpy(np.array(waypoints, dtype=np.float64).reshape(-1, 2), "<f8"),
        )
        self.path_pub.put(msg)
        for _ in range(100):
            self.step()
            s = self.status
            if s is not None and s.goal_id == goal_id and status == "ok":
                return
            if s is not None and status != "ok" and s.state == "idle" and "no_path" in s.message:
                return
        raise AssertionError(f"controller never took path {goal_id!r}: last status {self.status}")


def wait_alive(node: Node, proc: subprocess.Popen[bytes]) -> None:
    seen: list[VelocityCommand] = []
    sub = node.subscribe(keys.CMD_VEL, lambda m, k: seen.append(m), mode="latest")
    deadline = time.monotonic() + 15.0
    while not seen and time.monotonic() < deadline:
        assert proc.poll() is None, "controller exited early"
        node.spin_once(0.05)
    sub.undeclare()
    assert seen, "controller published no command within 15 s"


def test_lockstep_idle_then_follow_to_reached_then_failed_plan(
    controller: subprocess.Popen[bytes], runtime: RuntimeConfig
) -> None:
    with Node("ctltest", runtime) as node:
        sim = Lockstep(node, Pose(0.0, 0.0, 0.0))
        # The first step: the controller's timers start on the simulator's clock then, so it
        # answers without a command of this instant (its first tick is one period later).
        sim.first_step()
        for _ in range(5):  # idle after that: every period is answered, with zero
            cmd = sim.step()
            assert (cmd.vx, cmd.vy, cmd.wz) == (0.0, 0.0, 0.0)
        assert sim.state() == "idle"
        sim.put_path([(0.0, 0.0), (1.5, 0.0), (1.5, 1.0)], "g1")
        states = set()
        for _ in range(400):
            sim.step()
            states.add(sim.state())
            if sim.state() == "reached":
                break
        assert sim.state() == "reached", sim.status
        assert "following" in states
        assert sim.status is not None
        assert sim.status.controller == "pursuit" and sim.status.goal_id == "g1"
        assert math.hypot(sim.pose.x - 1.5, sim.pose.y - 1.0) <= 0.25
        for _ in range(3):  # at the goal: still answered, at rest
            cmd = sim.step()
        assert (cmd.vx, cmd.vy, cmd.wz) == (0.0, 0.0, 0.0)
        sim.put_path([], "g2", status="no_path")
        assert sim.state() == "idle"
        assert sim.status is not None and "test says no" in sim.status.message


def test_stale_pose_stops_the_robot(
    controller: subprocess.Popen[bytes], runtime: RuntimeConfig
) -> None:
    with Node("ctltest2", runtime) as node:
        sim = Lockstep(node, Pose(0.0, 0.0, 0.0))
        sim.t_ns = T0_NS + 3_600 * 10**9  # later than the previous test's clock
        sim.put_path([(0.0, 0.0), (5.0, 0.0)], "g3")
        for _ in range(30):
            cmd = sim.step()
        assert cmd.vx > 0.2
        for _ in range(14):  # 0.7 s of clock without a pose: the 0.5 s limit passes
            cmd = sim.step(publish_pose=False)
        assert (cmd.vx, cmd.vy, cmd.wz) == (0.0, 0.0, 0.0)
        assert sim.status is not None and sim.status.state == "stopped_by_gate"
        assert "pose" in sim.status.message


def test_gate_stops_before_a_lethal_wall(
    controller: subprocess.Popen[bytes], runtime: RuntimeConfig
) -> None:
    with Node("ctltest3", runtime) as node:
        sim = Lockstep(node, Pose(0.0, 0.0, 0.0))
        sim.t_ns = T0_NS + 7_200 * 10**9
        res = 0.05
        data = np.zeros((80, 120), dtype=np.uint8)  # x -1..5 m, y -2..2 m
        data[:, round((2.0 + 1.0) / res) :] = LETHAL_OBSTACLE  # a wall from x = 2 m on
        sim.cost_pub.put(
            CostGrid(
                header=Header(stamp_ns=sim.t_ns),
                resolution_m=res,
                origin=Pose2D(x=-1.0, y=-2.0),
                data=Array.from_numpy(data, "|u1"),
            )
        )
        sim.put_path([(0.0, 0.0), (4.0, 0.0)], "g4")  # straight through the wall
        seen_stop = False
        for _ in range(300):
            sim.step()
            assert sim.pose.x <= 2.0 - 0.25, "the body (0.25 m radius) reached the lethal wall"
            if sim.status is not None and sim.status.state == "stopped_by_gate":
                seen_stop = True
                break
        assert seen_stop, sim.status
        assert sim.pose.x > 1.5  # it walked up to the wall before stopping


def test_a_repeated_step_gets_the_same_answer_again(
    controller: subprocess.Popen[bytes], runtime: RuntimeConfig
) -> None:
    # A simulator whose subscription was not yet known when the controller answered resends
    # the step: the controller answers it again, without a new command or a second tick.
    with Node("ctltest4", runtime) as node:
        sim = Lockstep(node, Pose(0.0, 0.0, 0.0))
        sim.t_ns = T0_NS + 10_800 * 10**9
        sim.step()
        t = sim.t_ns
        sim.step()  # answered
        k = (t - T0_NS) // PERIOD_NS
        first = sim.acks.pop(k)  # as if that answer had been lost
        n_cmds = len(sim.cmds)
        sim.send_step(k, t)
        assert node.spin(until=lambda: k in sim.acks, timeout_s=2.0), "no second answer"
        again = sim.acks[k]
        assert (again.step, again.outputs) == (first.step, first.outputs)
        node.spin(timeout_s=0.2)
        assert len(sim.cmds) == n_cmds  # no new command for a step already answered


def test_goal_heading_from_the_nav_goal_is_reached(
    controller: subprocess.Popen[bytes], runtime: RuntimeConfig
) -> None:
    with Node("ctltest5", runtime) as node:
        sim = Lockstep(node, Pose(0.0, 0.0, 0.0))
        sim.t_ns = T0_NS + 14_400 * 10**9
        goal_pub = node.publisher(keys.GOAL)
        # The path ends walking north; the goal asks to face west.
        goal_pub.put(PositionGoal(goal_id="g5", x=1.0, y=0.5, yaw=math.pi))
        sim.step()
        sim.put_path([(0.0, 0.0), (1.0, 0.0), (1.0, 0.5)], "g5")
        for _ in range(400):
            sim.step()
            if sim.state() == "reached":
                break
        assert sim.state() == "reached", sim.status
        assert abs(wrap_angle(sim.pose.yaw - math.pi)) <= 0.25


def test_holds_while_the_mapper_is_down_or_its_map_is_old() -> None:
    """`hold_without` and `max_map_age_s`: no mapper, or a map older than 1 s, stops the robot;
    the path is kept and followed again once the mapper is up and its map fresh."""
    with support.router() as endpoint:  # its own router: no latched path of other tests
        proc = python_process(
            ["-m", "services.controller", "--connect", endpoint,
             "--set", 'hold_without=["mapper"]', "--set", "max_map_age_s=1.0"]
        )  # fmt: skip
        try:
            with Node("ctltest6", support.runtime_for(endpoint)) as node:
                wait_alive(node, proc)
                sim = Lockstep(node, Pose(0.0, 0.0, 0.0))
                sim.first_step()  # a fresh controller: its timers start on this step

                def fresh_map() -> None:
                    sim.cost_pub.put(
                        CostGrid(
                            header=Header(stamp_ns=sim.t_ns),
                            resolution_m=0.1,
                            origin=Pose2D(x=-5.0, y=-5.0),
                            data=Array.from_numpy(np.zeros((100, 300), np.uint8), "|u1"),
                        )
                    )

                fresh_map()
                sim.put_path([(0.0, 0.0), (20.0, 0.0)], "g6")
                for _ in range(10):  # no mapper token: held
                    cmd = sim.step()
                    assert (cmd.vx, cmd.vy, cmd.wz) == (0.0, 0.0, 0.0)
                assert sim.status is not None and sim.status.state == "stopped_by_gate"
                assert sim.status.message == "waiting for mapper: not running"
                with Node("mapper", support.runtime_for(endpoint)):  # the mapper's token
                    for k in range(60):  # fresh maps every 0.5 s: it walks
                        if k % 10 == 0:
                            fresh_map()
                        cmd = sim.step()
                    assert cmd.vx > 0.3 and sim.state() == "following", sim.status
                    for _ in range(40):  # no new map for 2 s: held once it is 1 s old
                        cmd = sim.step()
                    assert (cmd.vx, cmd.vy, cmd.wz) == (0.0, 0.0, 0.0)
                    assert "waiting for the map" in sim.status.message, sim.status
                    x_held = sim.pose.x
                    assert 1.0 < x_held < 4.0
                    fresh_map()
                    for _ in range(20):
                        cmd = sim.step()
                    assert cmd.vx > 0.3 and sim.state() == "following", sim.status
                    # A grid stamped on another clock (wall time, far ahead of the simulator's)
                    # cannot vouch for the way ahead: held, until a grid on the stack's clock.
                    sim.cost_pub.put(
                        CostGrid(
                            header=Header(stamp_ns=time.time_ns()),
                            resolution_m=0.1,
                            origin=Pose2D(x=-5.0, y=-5.0),
                            data=Array.from_numpy(np.zeros((100, 300), np.uint8), "|u1"),
                        )
                    )
                    for _ in range(20):
                        cmd = sim.step()
                    assert (cmd.vx, cmd.vy, cmd.wz) == (0.0, 0.0, 0.0)
                    assert "ahead of the clock" in sim.status.message, sim.status
                    fresh_map()
                    for _ in range(20):
                        cmd = sim.step()
                    assert cmd.vx > 0.3 and sim.state() == "following", sim.status
                for _ in range(30):  # the mapper's token is gone: held again
                    cmd = sim.step()
                assert (cmd.vx, cmd.vy, cmd.wz) == (0.0, 0.0, 0.0)
                assert sim.status.message == "waiting for mapper: not running"
                assert sim.status.goal_id == "g6"  # the path was kept throughout
        finally:
            assert stop_process(proc) == 0
