"""The controller process of a robot on footstep plans, on a real router (wall clock).

A stand-in planner publishes a path and footstep plans; the test plays the simulator's pose.
The controller must hold the robot (zero commands) while it has no footstep plan for the path
it follows, stream the plan for that path to the walker once it comes (keys.FOOTSTEP_CMD, the
same soles), go (non-zero commands), count a touchdown off every planned sole, hold again on
a failed plan (no footholds), and keep running after a malformed plan.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from proto import keys
from proto.arrays import Array
from proto.messages import (
    ControllerStatus,
    Diagnostics,
    FootSide,
    Footstep,
    FootstepPlan,
    Header,
    Odometry,
    Path,
    VelocityCommand,
)
from services.runtime.node import Node
from tests import support
from tests.support import python_process, stop_process

ROBOT = "feet"  # its own key space: the other controller tests' process is on the same router


@pytest.fixture(scope="module")
def controller(router_endpoint: str) -> Iterator[subprocess.Popen[bytes]]:
    proc = python_process(
        [
            "-m",
            "services.controller",
            "--connect",
            router_endpoint,
            "--robot",
            ROBOT,
            "--set",
            'robot.command_interface="footsteps"',
        ]
    )
    try:
        yield proc
    finally:
        assert stop_process(proc) == 0


def _plan(
    goal_id: str, n: int, status: str = "ok", poses_shape: tuple[int, int] | None = None
) -> FootstepPlan:
    xs = 0.15 * np.arange(1, n + 1)
    ys = np.where(np.arange(n) % 2 == 0, -0.14, 0.14)
    poses = np.stack([xs, ys, np.zeros(n)], axis=1)
    if poses_shape is not None:
        poses = np.zeros(poses_shape)
    return FootstepPlan(
        header=Header(stamp_ns=time.time_ns()),
        goal_id=goal_id,
        status=status,  # type: ignore[arg-type]
        message="" if status == "ok" else "the test has no footholds",
        sides=Array.from_numpy((np.arange(n) % 2 == 0).astype(np.uint8), "|u1"),
        poses=Array.from_numpy(poses, "<f8"),
        times_s=Array.from_numpy(0.4 * np.arange(1, n + 1), "<f8"),
    )


def test_footstep_plans_are_streamed_and_gate_the_robot(
    controller: subprocess.Popen[bytes], router_endpoint: str
) -> None:
    with Node("feettest", support.runtime_for(router_endpoint, robot=ROBOT)) as node:
        cmds: list[VelocityCommand] = []
        streamed: list[FootstepPlan] = []
        status: list[ControllerStatus] = []
        node.subscribe(keys.CMD_VEL, lambda m, k: cmds.append(m), mode="queue")
        node.subscribe(keys.FOOTSTEP_CMD, lambda m, k: streamed.append(m), mode="queue")
        node.subscribe(keys.CONTROLLER_STATUS, lambda m, k: status.append(m), mode="queue")
        pose_pub = node.publisher(keys.POSE)
        path_pub = node.publisher(keys.PATH, latched=True)
        plan_pub = node.publisher(keys.FOOTSTEP_PLAN, latched=True)

        def spin_until(what: Callable[[], bool], timeout_s: float, why: str) -> None:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                assert controller.poll() is None, "controller exited"
                pose_pub.put(
                    Odometry(header=Header(stamp_ns=time.time_ns()), x=0.0, y=0.0, yaw=0.0)
                )
                node.spin_once(0.02)
                if what():
                    return
            last = status[-1] if status else None
            raise AssertionError(f"{why} within {timeout_s} s; last status {last}")

        def moving() -> bool:
            return bool(cmds) and abs(cmds[-1].vx) + abs(cmds[-1].wz) > 1e-6

        def held(reason: str) -> Callable[[], bool]:
            def check() -> bool:
                return bool(status) and reason in status[-1].message and not moving()

            return check

        spin_until(lambda: bool(status), 20.0, "no status")
        path_pub.put(
            Path(
                header=Header(stamp_ns=time.time_ns()),
                goal_id="g1",
                waypoints=Array.from_numpy(np.array([[0.0, 0.0], [3.0, 0.0]]), "<f8"),
            )
        )
        # A path, but no footsteps for it yet: hold.
        spin_until(held("waiting for footsteps"), 10.0, "no hold without footsteps")
        assert not streamed
        # A plan for another goal changes nothing.
        plan_pub.put(_plan("other", 6))
        spin_until(held("waiting for footsteps"), 5.0, "a plan for another goal released it")
        assert not streamed
        # The plan for the path: streamed, the same soles, and the robot goes.
        plan = _plan("g1", 8)
        plan_pub.put(plan)
        spin_until(lambda: bool(streamed) and moving(), 10.0, "plan not streamed, or no go")
        np.testing.assert_array_equal(
            streamed[-1].poses.to_numpy((None, 3)), plan.poses.to_numpy((None, 3))
        )
        np.testing.assert_array_equal(
            streamed[-1].sides.to_numpy((None,)), plan.sides.to_numpy((None,))
        )
        assert streamed[-1].goal_id == "g1"
        # Touchdowns are watched against the plan: one on a planned sole passes, one 5 cm off
        # every planned sole of its side is counted.
        diags: list[Diagnostics] = []
        node.subscribe(keys.diagnostics("controller"), lambda m, k: diags.append(m), mode="queue")
        touch = node.publisher(keys.FOOTSTEP)
        support.wait_for(lambda: touch.has_subscribers, 10, "touchdown subscription")
        x0, y0, yaw0 = plan.poses.to_numpy((None, 3))[0]
        side0: FootSide = "left" if int(plan.sides.to_numpy((None,))[0]) == 0 else "right"
        touch.put(Footstep(side=side0, x=float(x0), y=float(y0), yaw=float(yaw0)))
        spin_until(lambda: len(diags) >= 2, 10.0, "no diagnostics")
        assert diags[-1].values.get("footstep_deviations", 0.0) == 0.0
        touch.put(Footstep(side=side0, x=float(x0) + 0.05, y=float(y0), yaw=float(yaw0)))
        spin_until(
            lambda: bool(diags) and diags[-1].values.get("footstep_deviations", 0.0) == 1.0,
            10.0,
            "the deviation was not counted",
        )
        # A malformed plan is refused; the controller goes on with the plan it had.
        plan_pub.put(_plan("g1", 4, poses_shape=(3, 3)))
        n = len(streamed)
        spin_until(lambda: len(cmds) > 20, 5.0, "no commands after a malformed plan")
        assert len(streamed) == n and moving()
        # No footholds: hold, stream nothing.
        plan_pub.put(_plan("g1", 0, status="no_footholds"))
        spin_until(held("no footsteps: no_footholds"), 10.0, "no hold on a failed plan")
        assert len(streamed) == n
