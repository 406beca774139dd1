"""The planner node as a real process: goals, failures, plan requests, replanning on map updates."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterator

import numpy as np
import pytest

from proto import keys
from proto.arrays import Array
from proto.messages import (
    CircleSet,
    ControllerStatus,
    CostGrid,
    Footstep,
    FootstepPlan,
    GoalStatus,
    HeightGrid,
    Odometry,
    Path,
    PlanReply,
    PlanRequest,
    Pose2D,
    PositionGoal,
)
from proto.robot import DIGIT
from services.planner.footsteps import LEFT, FootMap, follow_path
from services.planner.node import BLOCKED_RETRY_S
from services.planner.plan import remaining_path
from services.planner.sampling import path_clearance
from services.runtime.config import RuntimeConfig
from services.runtime.node import Node
from sim.world import sole_outline
from tests import support

RES = 0.1  # m per cell, a 10 m x 10 m world
WALL_X, WALL_TOP = 5.0, 6.0  # a wall along x = 5 m from y = 0 to 6 m


def _costmap() -> CostGrid:
    costs = np.zeros((100, 100), np.uint8)
    costs[:60, 48:53] = 253
    costs[:58, 50] = 254
    return CostGrid(resolution_m=RES, data=Array.from_numpy(costs))


def _circles(extra: list[tuple[float, float, float]] = ()) -> CircleSet:  # type: ignore[assignment]
    ys = np.arange(0.1, WALL_TOP, 0.2)
    centers = [(WALL_X, y) for y in ys] + [(x, y) for x, y, _ in extra]
    radii = [0.1] * len(ys) + [r for _, _, r in extra]
    return CircleSet(
        centers=Array.from_numpy(np.array(centers), dtype="<f8"),
        radii=Array.from_numpy(np.array(radii), dtype="<f8"),
        margin_m=0.35,
        bounds=(0.0, 0.0, 10.0, 10.0),
    )


PATIENCE_S = 2.0  # how long the planner keeps a blocked goal (s; wall time, no simulator)


@pytest.fixture
def planner(router_endpoint: str) -> Iterator[subprocess.Popen[bytes]]:
    proc = support.python_process(
        [
            "-m",
            "services.planner",
            "--connect",
            router_endpoint,
            "--set",
            "time_limit_s=0.3",
            "--set",
            f"blocked_patience_s={PATIENCE_S}",
        ]
    )
    yield proc
    assert support.stop_process(proc) == 0


def _alive(node: Node) -> bool:
    key = keys.alive_key(node.robot, "planner")
    return any(r.ok is not None for r in node.session.liveliness().get(key, timeout=0.5))


def test_planner_node_end_to_end(runtime: RuntimeConfig, planner: subprocess.Popen[bytes]) -> None:
    paths: list[Path] = []
    answers: list[GoalStatus] = []
    with Node("tester", runtime) as node:
        node.subscribe(keys.PATH, lambda m, k: paths.append(m), mode="queue")
        node.subscribe(keys.GOAL_STATUS, lambda m, k: answers.append(m), mode="queue")
        costmap = node.publisher(keys.COSTMAP, latched=True)
        circles = node.publisher(keys.CIRCLES, latched=True)
        pose = node.publisher(keys.POSE)
        goals = node.publisher(keys.GOAL)
        status = node.publisher(keys.CONTROLLER_STATUS)
        support.wait_for(lambda: _alive(node), 30, "planner liveliness")
        # the token can be up before the planner's subscriptions reach the router
        support.wait_for(
            lambda: goals.has_subscribers and pose.has_subscribers, 30, "planner subscriptions"
        )
        costmap.put(_costmap())
        circles.put(_circles())
        pose.put(Odometry(x=1.0, y=1.0, yaw=0.0))

        def next_path(goal_id: str, n_before: int) -> Path:
            def arrived() -> bool:
                return any(p.goal_id == goal_id for p in paths[n_before:])

            assert node.spin(until=arrived, timeout_s=30), f"no path for {goal_id}"
            return next(p for p in paths[n_before:] if p.goal_id == goal_id)

        # A* around the wall
        goals.put(PositionGoal(goal_id="g1", x=9.0, y=1.0, planner="astar"))
        p1 = next_path("g1", 0)
        assert p1.status == "ok", p1.message
        wp = p1.waypoints.to_numpy((None, 2))
        assert wp[0].tolist() == [1.0, 1.0] and wp[-1].tolist() == [9.0, 1.0]
        assert wp[:, 1].max() > WALL_TOP and p1.min_clearance_m > 0.0
        assert p1.planner == "astar" and p1.iterations > 0 and p1.length_m > 8.0

        def answer(goal_id: str) -> GoalStatus:
            def arrived() -> bool:
                return any(a.goal_id == goal_id for a in answers)

            assert node.spin(until=arrived, timeout_s=30), f"no goal status for {goal_id}"
            return next(a for a in answers if a.goal_id == goal_id)

        a1 = answer("g1")
        assert (a1.state, a1.status, a1.length_m) == ("accepted", "ok", p1.length_m)

        # a goal inside the wall is refused with its typed status, on the goal-status key
        # only: the path key keeps the plan being followed
        n = len(paths)
        goals.put(PositionGoal(goal_id="g2", x=WALL_X, y=3.0, planner="astar"))
        a2 = answer("g2")
        assert (a2.state, a2.status) == ("refused", "goal_in_collision") and "goal" in a2.message
        node.spin(timeout_s=0.5)
        assert not [p for p in paths[n:] if p.goal_id == "g2"]
        latest = node.fetch(keys.PATH, timeout_s=2.0)
        assert isinstance(latest, Path) and latest.goal_id == "g1" and latest.status == "ok"

        # RRT* among the circles keeps the margin exactly
        n = len(paths)
        goals.put(PositionGoal(goal_id="g3", x=9.0, y=1.0, planner="rrtstar"))
        p3 = next_path("g3", n)
        assert p3.status == "ok", p3.message
        c = _circles()
        centers, radii = c.centers.to_numpy((None, 2)), c.radii.to_numpy((None,))
        assert path_clearance(p3.waypoints.to_numpy((None, 2)), centers, radii) >= 0.35
        assert p3.min_clearance_m >= 0.35

        # plan requests are answered without disturbing the active goal
        reply: PlanReply = node.request(
            keys.PLAN,
            PlanRequest(
                request_id="q1", start=Pose2D(x=1, y=1), goal=Pose2D(x=9, y=9), planner="astar"
            ),
            timeout_s=20,
        )
        assert reply.request_id == "q1" and reply.path.status == "ok"
        assert reply.path.waypoints.to_numpy((None, 2))[-1].tolist() == [9.0, 9.0]

        # a map update that leaves the path safe does not replan...
        n = len(paths)
        circles.put(_circles([(9.5, 9.5, 0.1)]))
        node.request(keys.PLAN, PlanRequest(planner="astar", goal=Pose2D(x=2, y=1)), 20)
        node.spin(timeout_s=0.5)
        assert len(paths) == n
        # ...one that puts an obstacle on it does, and the new path avoids it
        wp3 = p3.waypoints.to_numpy((None, 2))
        k = int(np.argmax(np.linalg.norm(np.diff(wp3, axis=0), axis=1)))
        block = (wp3[k] + wp3[k + 1]) / 2
        circles.put(_circles([(9.5, 9.5, 0.1), (float(block[0]), float(block[1]), 0.3)]))
        p4 = next_path("g3", n)
        assert p4.status == "ok", p4.message
        c4 = _circles([(9.5, 9.5, 0.1), (float(block[0]), float(block[1]), 0.3)])
        wp4 = p4.waypoints.to_numpy((None, 2))
        assert (
            path_clearance(wp4, c4.centers.to_numpy((None, 2)), c4.radii.to_numpy((None,))) >= 0.35
        )

        # the controller reporting "blocked" triggers a replan
        n = len(paths)
        status.put(ControllerStatus(state="blocked", goal_id="g3"))
        assert next_path("g3", n).status == "ok"

        # the goal being followed becomes unplannable (something now stands on it): the plan
        # fails, the path key gets an explicit no-plan for it and the goal is blocked...
        n, m = len(paths), len(answers)
        circles.put(_circles([(9.0, 1.0, 0.3)]))
        p5 = next_path("g3", n)
        assert p5.status == "goal_in_collision" and p5.waypoints.shape == (0, 2)
        assert node.spin(until=lambda: len(answers) > m, timeout_s=30)
        assert (answers[-1].goal_id, answers[-1].state) == ("g3", "blocked")
        # ...and planned again once the way is clear, within its patience
        n, m = len(paths), len(answers)
        circles.put(_circles([(9.5, 9.5, 0.1)]))
        assert next_path("g3", n).status == "ok"
        assert node.spin(until=lambda: len(answers) > m, timeout_s=30)
        assert (answers[-1].goal_id, answers[-1].state) == ("g3", "accepted")
        # blocked again for longer than its patience: one no-plan and one `blocked`, then
        # `failed`, and the goal is dropped (a clear way no longer brings a plan for it)
        n, m = len(paths), len(answers)
        circles.put(_circles([(9.0, 1.0, 0.3)]))
        t_blocked = time.monotonic()
        assert node.spin(until=lambda: any(a.state == "failed" for a in answers[m:]), timeout_s=30)
        assert time.monotonic() - t_blocked >= PATIENCE_S - 0.1
        # (the failure's no-plan, on another key, may come a little after its status)
        assert node.spin(until=lambda: len(paths) >= n + 2, timeout_s=10)
        assert [a.state for a in answers[m:] if a.goal_id == "g3"] == ["blocked", "failed"]
        assert [p.status for p in paths[n:]] == ["goal_in_collision", "goal_in_collision"]
        n = len(paths)
        circles.put(_circles([(9.5, 9.5, 0.1)]))
        node.spin(timeout_s=2 * BLOCKED_RETRY_S + 0.5)
        assert len(paths) == n


def test_the_planner_publishes_footsteps_along_its_path_stepping_over_a_cable(
    runtime: RuntimeConfig, planner: subprocess.Popen[bytes]
) -> None:
    plans: list[FootstepPlan] = []
    cable_x = (2.0, 2.1)  # a 5 cm high cable across the whole floor, 10 cm deep
    heights = np.zeros((100, 100))
    heights[:58, 50] = 2.0  # the wall (its lethal cells)
    heights[:, 20:21] = 0.05
    with Node("tester", runtime) as node:
        node.subscribe(keys.FOOTSTEP_PLAN, lambda m, k: plans.append(m), mode="queue")
        costmap = node.publisher(keys.COSTMAP, latched=True)
        height = node.publisher(keys.HEIGHT, latched=True)
        pose = node.publisher(keys.POSE)
        goals = node.publisher(keys.GOAL)
        support.wait_for(lambda: _alive(node), 30, "planner liveliness")
        support.wait_for(
            lambda: goals.has_subscribers and pose.has_subscribers, 30, "planner subscriptions"
        )
        costmap.put(_costmap())  # the cable is steppable: the CoM may cross it
        height.put(HeightGrid(resolution_m=RES, data=HeightGrid.encode_heights(heights)))
        pose.put(Odometry(x=1.0, y=1.0, yaw=0.0))
        goals.put(PositionGoal(goal_id="g1", x=9.0, y=1.0, planner="astar"))
        assert node.spin(until=lambda: any(p.goal_id == "g1" for p in plans), timeout_s=60)
        # The feet touch down somewhere else than the stance at the pose, the right one last:
        # the next plan starts from them, the left foot first -- exactly what the footstep
        # planner gives from those soles along the path's rest.
        steps = node.publisher(keys.FOOTSTEP)
        support.wait_for(lambda: steps.has_subscribers, 30, "planner touchdown subscription")
        left, right = (1.05, 1.2, 0.1), (1.2, 0.9, 0.05)
        steps.put(Footstep(side="left", x=left[0], y=left[1], yaw=left[2]))
        steps.put(Footstep(side="right", x=right[0], y=right[1], yaw=right[2]))
        node.spin(timeout_s=0.5)
        got: list[Path] = []
        node.subscribe(keys.PATH, lambda m, k: got.append(m), mode="queue")
        goals.put(PositionGoal(goal_id="g2", x=9.0, y=1.2, planner="astar"))
        assert node.spin(until=lambda: any(p.goal_id == "g2" for p in plans), timeout_s=60)
        assert node.spin(until=lambda: any(p.goal_id == "g2" for p in got), timeout_s=10)
    after = next(p for p in plans if p.goal_id == "g2")
    assert after.status == "ok", after.message
    path = next(p for p in got if p.goal_id == "g2")
    fm = FootMap(heights.astype(np.float32), RES, (0.0, 0.0), robot=DIGIT)
    wp = remaining_path(path.waypoints.to_numpy((None, 2)), (1.0, 1.0))
    want = follow_path(fm, wp, left, right, first=LEFT).steps
    assert int(after.sides.to_numpy((None,))[0]) == LEFT  # the right foot stands
    np.testing.assert_array_equal(after.sides.to_numpy((None,)), want["side"])
    np.testing.assert_array_equal(
        after.poses.to_numpy((None, 3)), np.stack([want["x"], want["y"], want["yaw"]], axis=1)
    )
    plan = next(p for p in plans if p.goal_id == "g1")
    assert plan.status == "ok", plan.message
    sides = plan.sides.to_numpy((None,))
    poses = plan.poses.to_numpy((None, 3))
    assert len(sides) > 20 and np.all(sides[1:] != sides[:-1])  # left and right in turn
    assert np.all(np.diff(plan.times_s.to_numpy((None,))) > 0)
    assert np.hypot(*(poses[-2:, :2].mean(axis=0) - [9.0, 1.0])) < 0.3  # standing at the goal
    # Every sole clear of the cable by the sole margin: the soles step over it, never on it.
    margin = DIGIT.stepping.sole_margin_m
    for x, y, yaw in poses:
        xs = sole_outline(x, y, yaw, plan.length_m, plan.width_m)[:, 0]
        assert xs.max() < cable_x[0] - margin + 1e-9 or xs.min() > cable_x[1] + margin - 1e-9
    assert poses[0, 0] < cable_x[0] < poses[-1, 0]  # and it did cross
