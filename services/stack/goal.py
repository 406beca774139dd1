"""`footpath goal X Y`: send a position goal to a running stack and report the planner's answer
(its goal status: accepted with the plan's figures, or refused with the reason)."""

from __future__ import annotations

import argparse
import math
import time
import typing
from typing import Any

from proto import keys
from proto.messages import GoalStatus, PlannerName, PositionGoal
from services.runtime.config import RuntimeConfig
from services.runtime.node import Node

PLANNERS: tuple[str, ...] = typing.get_args(PlannerName)


def finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def send_goal(node: Node, goal: PositionGoal, wait_s: float) -> GoalStatus | None:
    """Publish `goal` once the planner is listening; return the planner's answer to it (None
    if none came in time)."""
    answers: list[GoalStatus] = []
    node.subscribe(
        keys.GOAL_STATUS,
        lambda m, k: answers.append(m) if m.goal_id == goal.goal_id else None,
        mode="queue",
    )
    pub = node.publisher(keys.GOAL)
    # Wait (briefly) for a subscriber so the goal is not published into the void.
    deadline = time.monotonic() + min(wait_s, 5.0)
    while not pub.has_subscribers and time.monotonic() < deadline:
        node.spin_once(0.05)
    pub.put(goal)
    node.spin(until=lambda: bool(answers), timeout_s=wait_s)
    return answers[0] if answers else None


def run(args: argparse.Namespace) -> int:
    connect = tuple(args.connect) if args.connect else RuntimeConfig().connect
    rt = RuntimeConfig(robot=args.robot, connect=connect, clock="wall")
    goal = PositionGoal(
        goal_id=f"cli-{time.time_ns()}",
        x=args.x,
        y=args.y,
        yaw=args.yaw,
        planner=args.planner,
        position_tolerance_m=args.tolerance,
    )
    with Node("cli", rt) as node:
        answer = send_goal(node, goal, args.wait)
    if answer is None:
        print(f"goal ({args.x}, {args.y}) sent; no answer from the planner within {args.wait} s")
        return 1
    if answer.state != "accepted":
        print(f"goal ({args.x}, {args.y}) {answer.state}: {answer.status}: {answer.message}")
        return 1
    print(
        f"goal ({args.x}, {args.y}): path by {answer.planner}, {answer.length_m:.2f} m, "
        f"{answer.waypoints} waypoints, planned in {answer.planning_time_ms:.1f} ms, "
        f"min clearance {answer.min_clearance_m:.2f} m"
    )
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("goal", help="send a position goal to a running stack")
    p.add_argument("x", type=finite, help="goal x, m (map frame)")
    p.add_argument("y", type=finite, help="goal y, m (map frame)")
    p.add_argument("--yaw", type=finite, default=None, help="final heading, rad (default: any)")
    p.add_argument("--planner", choices=PLANNERS, default="astar")
    p.add_argument("--tolerance", type=finite, default=0.25, help="position tolerance, m")
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    p.add_argument("--connect", action="append", metavar="ENDPOINT")
    p.add_argument(
        "--wait", type=float, default=10.0, help="seconds to wait for the planner's path"
    )
    p.set_defaults(run=run)
