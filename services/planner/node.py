"""Planner node: goals in, strictly safe paths out, replanning when the map makes a path unsafe.

    python -m services.planner --connect tcp/127.0.0.1:7447

On a `PositionGoal` it plans from the latest pose on the latest map with the goal's planner:
A* on the mapper's cost grid, or an OMPL planner among the mapper's circles. The `Path` is
published (latched, so a controller that restarts gets it at once) with its statistics and a
status; failures are paths too (`goal_in_collision`, `no_path`, ...) with a clear message. On
every map update the remaining part of the path is checked against the new map and replanned
only when it has become unsafe; a controller reporting `blocked` also triggers a replan. The
`plan` queryable answers `PlanRequest`s from other clients on the same latest map.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

import msgspec
import numpy as np
import numpy.typing as npt

from proto import keys
from proto.arrays import Array
from proto.messages import (
    CircleSet,
    ControllerStatus,
    CostGrid,
    Odometry,
    Path,
    PlanReply,
    PlanRequest,
    PositionGoal,
)
from services.planner import core, sampling
from services.planner.errors import PlanningError
from services.runtime.node import Node
from services.runtime.service import service_main

log = logging.getLogger("footpath.planner")


class PlannerConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Settings of the `[planner]` table."""

    margin_m: float = 0.35  # sampling planners: least distance from path to any circle edge
    astar_weight: float = 3.0  # graded-cost weight of A* (0 = shortest path)
    unknown_cost: int = -1  # cost of unknown cells for A*: -1 impassable, 0..252 graded
    time_limit_s: float = 1.0  # sampling planners' budget per plan
    max_iterations: int = 0  # 0 = time budget only
    seed: int = 1
    range_m: float = 1.0  # RRT-family step
    replan_period_s: float = 0.0  # also replan every period while following (0 = only when unsafe)
    blocked_replan_s: float = 2.0  # least stack time between replans caused by `blocked`
    check_step_m: float = 0.05  # spacing of the remaining-path safety check


@dataclass
class _Active:
    goal: PositionGoal
    waypoints: npt.NDArray[np.float64]  # (N, 2)
    planner: str
    planned_ns: int
    index: int = 0  # segment the robot is on


class PlannerNode:
    """The planner's state and handlers (bus-free logic lives in `services.planner.core`)."""

    def __init__(self, node: Node, cfg: PlannerConfig) -> None:
        self.node = node
        self.cfg = cfg
        self.pose: Odometry | None = None
        self.costmap: CostGrid | None = None
        self.circles: CircleSet | None = None
        self.pending: PositionGoal | None = None
        self.active: _Active | None = None
        self.last_blocked_replan_ns = 0
        self.paths = node.publisher(keys.PATH, latched=True)
        self._grid: core.GridPlanner | None = None
        self._circles: core.CirclePlanner | None = None
        node.subscribe(keys.POSE, self.on_pose, mode="latest")
        node.subscribe(keys.COSTMAP, self.on_costmap, mode="latest", fetch_latest=True)
        node.subscribe(keys.CIRCLES, self.on_circles, mode="latest", fetch_latest=True)
        node.subscribe(keys.GOAL, self.on_goal, mode="queue")
        node.subscribe(keys.CONTROLLER_STATUS, self.on_status, mode="latest")
        node.serve(keys.PLAN, self.on_request)
        if cfg.replan_period_s > 0:
            node.every(cfg.replan_period_s, self.on_period)
        node.values.update(plans=0.0, replans=0.0, failures=0.0)

    # ------------------------------------------------------------------ inputs
    def on_pose(self, msg: Odometry, key: str) -> None:
        self.pose = msg
        if self.active is not None:
            self.active.index = core.progress_index(
                self.active.waypoints, (msg.x, msg.y), self.active.index
            )
        self._try_pending()

    def on_costmap(self, msg: CostGrid, key: str) -> None:
        self.costmap = msg
        self._grid = None  # rebuilt lazily for the next A* query
        self._check_active("costmap")
        self._try_pending()

    def on_circles(self, msg: CircleSet, key: str) -> None:
        self.circles = msg
        self._circles = None
        self._check_active("circles")
        self._try_pending()

    def on_goal(self, goal: PositionGoal, key: str) -> None:
        # The current goal stays active until the new one has a path: a goal that cannot be
        # planned (inside an obstacle, off the map, unreachable) is refused with its status
        # and leaves the robot on its way, as an action server refuses a bad goal.
        self.pending = goal
        self._try_pending()

    def on_status(self, msg: ControllerStatus, key: str) -> None:
        a = self.active
        if a is None or msg.goal_id != a.goal.goal_id:
            return
        if msg.state == "reached":
            self.active = None
        elif msg.state == "blocked":
            now = self.node.clock.now_ns()
            if now - self.last_blocked_replan_ns >= self.cfg.blocked_replan_s * 1e9:
                self.last_blocked_replan_ns = now
                self._replan("the controller reported blocked")

    def on_period(self, now_ns: int) -> None:
        if self.active is not None:
            self._replan("periodic replan")

    def on_request(self, req: PlanRequest) -> PlanReply:
        goal = PositionGoal(goal_id=req.request_id, x=req.goal.x, y=req.goal.y, planner=req.planner)
        margin = req.margin_m if req.margin_m is not None else self.cfg.margin_m
        path = self._plan(
            goal,
            (req.start.x, req.start.y),
            margin=margin,
            seed=req.seed,
            time_limit_s=req.time_limit_s,
            max_iterations=req.max_iterations,
        )
        return PlanReply(request_id=req.request_id, path=path)

    # ------------------------------------------------------------------ planning
    def _ready_for(self, planner: str) -> bool:
        if self.pose is None:
            return False
        return (self.costmap if core.is_grid_planner(planner) else self.circles) is not None

    def _try_pending(self) -> None:
        goal = self.pending
        if goal is None or not self._ready_for(goal.planner):
            return
        self.pending = None
        self._plan_and_publish(goal)

    def _plan_and_publish(self, goal: PositionGoal, replan: bool = False) -> None:
        assert self.pose is not None
        path = self._plan(goal, (self.pose.x, self.pose.y))
        self.node.values["plans"] += 1
        if replan:
            self.node.values["replans"] += 1
        if path.status == "ok":
            self.active = _Active(
                goal,
                path.waypoints.to_numpy((None, 2)).copy(),
                path.planner,
                self.node.clock.now_ns(),
            )
        else:
            self.node.values["failures"] += 1
            if replan:  # the goal being followed can no longer be reached safely
                self.active = None
            log.warning("goal %s: %s: %s", goal.goal_id, path.status, path.message)
        self.paths.put(path)

    def _replan(self, why: str) -> None:
        a = self.active
        if a is None or self.pose is None:
            return
        log.info("goal %s: replanning (%s)", a.goal.goal_id, why)
        self._plan_and_publish(a.goal, replan=True)

    def _check_active(self, source: str) -> None:
        a = self.active
        if a is None or self.pose is None:
            return
        remaining = np.vstack([[self.pose.x, self.pose.y], a.waypoints[a.index + 1 :]])
        if core.is_grid_planner(a.planner):
            if (
                source == "costmap"
                and self.costmap is not None
                and not core.grid_path_safe(self.costmap, remaining, self.cfg.check_step_m)
            ):
                self._replan("the new costmap blocks the remaining path")
        elif (
            source == "circles"
            and self.circles is not None
            and not core.circles_path_safe(self.circles, remaining, self.cfg.margin_m)
        ):
            self._replan("the new circles cut the remaining path")

    def _plan(
        self,
        goal: PositionGoal,
        start_xy: tuple[float, float],
        *,
        margin: float | None = None,
        seed: int | None = None,
        time_limit_s: float | None = None,
        max_iterations: int | None = None,
    ) -> Path:
        t0 = time.perf_counter()
        try:
            if core.is_grid_planner(goal.planner):
                if self.costmap is None:
                    raise core.InvalidRequest("no cost grid from the mapper yet")
                if self._grid is None:
                    self._grid = core.GridPlanner(
                        self.costmap,
                        weight=self.cfg.astar_weight,
                        unknown_cost=None if self.cfg.unknown_cost < 0 else self.cfg.unknown_cost,
                    )
                result = self._grid.plan(
                    start_xy,
                    (goal.x, goal.y),
                    variant="thesis" if goal.planner == "astar_thesis" else "strict",
                )
            else:
                if self.circles is None:
                    raise core.InvalidRequest("no circle set from the mapper yet")
                if self._circles is None:
                    self._circles = core.CirclePlanner(self.circles)
                options = sampling.SamplingOptions(
                    planner=goal.planner,
                    margin_m=self.cfg.margin_m if margin is None else margin,
                    seed=self.cfg.seed if seed is None else seed,
                    time_limit_s=self.cfg.time_limit_s if time_limit_s is None else time_limit_s,
                    max_iterations=self.cfg.max_iterations
                    if max_iterations is None
                    else max_iterations,
                    range_m=self.cfg.range_m,
                )
                result = self._circles.plan(start_xy, (goal.x, goal.y), options)
        except PlanningError as exc:
            return Path(
                goal_id=goal.goal_id,
                status=exc.status,
                message=str(exc),
                planner=goal.planner,
                waypoints=Array.from_numpy(np.zeros((0, 2)), "<f8"),
                planning_time_ms=(time.perf_counter() - t0) * 1e3,
            )
        elapsed_ms = (time.perf_counter() - t0) * 1e3
        wp = result.waypoints
        return Path(
            goal_id=goal.goal_id,
            status="ok",
            planner=goal.planner,
            waypoints=Array.from_numpy(wp, "<f8"),
            cost=float(result.cost),
            length_m=float(np.sum(np.hypot(*np.diff(wp, axis=0).T))) if len(wp) > 1 else 0.0,
            planning_time_ms=elapsed_ms,
            iterations=int(result.iterations),
            min_clearance_m=float(result.min_clearance_m)
            if math.isfinite(result.min_clearance_m)
            else 0.0,
        )


def setup(node: Node, cfg: PlannerConfig) -> None:
    PlannerNode(node, cfg)


def main(argv: Sequence[str] | None = None) -> int:
    return service_main("planner", PlannerConfig, setup, argv, description=__doc__)


if __name__ == "__main__":
    sys.exit(main())
