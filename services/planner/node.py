"""Planner node: plans on goals, keeps the path safe as the map changes, answers plan requests.

    python -m services.planner [--config STACK.toml] [--set key=value] [--connect EP]

- On a `PositionGoal` (keys.GOAL) it plans from the latest pose (keys.POSE) with the goal's
  planner: A* (`astar`, `astar_thesis`) on the latest cost grid (keys.COSTMAP) or a sampling
  planner (compiled RRT / RRT-Connect / RRT* / Informed RRT* / BIT* / PRM*, `compiled.py`)
  among the latest circles (keys.CIRCLES). The goal waits until a pose and the map it
  needs have arrived. Every answer goes on keys.GOAL_STATUS (latched), as an action server
  answers a goal: `accepted` with the plan's figures, `refused` with the planner's status and
  message (the goal is not taken up: the robot goes on with the plan it follows), `blocked`
  when the goal being followed can no longer be planned, and `failed` when it still cannot
  after `blocked_patience_s` of stack time (the goal is then dropped). keys.PATH (latched)
  only ever holds the plan being followed, or an explicit no-plan (a failure status) for a
  followed goal that is blocked or failed (the robot stops), so a restarted controller
  fetching it resumes the right plan.
- On each map update the part of the current path still ahead of the robot is re-checked;
  the node replans only when it has become unsafe (and every `replan_period_s` if set). A
  blocked goal is retried on every update of its map and every `BLOCKED_RETRY_S`; the no-plan
  and the `blocked` status go out once, when it becomes blocked.
- Along every plan it publishes (with `footsteps` on and a height grid in, keys.HEIGHT) the
  footsteps that walk it (`services.planner.footsteps.follow_path`, every sole checked
  against the height grid, from where the feet last touched down, keys.FOOTSTEP, or the
  walker's starting stance at the pose), latched on keys.FOOTSTEP_PLAN: the
  soles, or the footstep planner's failure (e.g. `no_footholds`) with its message. The
  height grid's columns not yet seen count as floor, as the live cost grid's unknown cells
  count as free. For a robot on footstep plans (`RobotSpec.command_interface`) they are
  planned again on every new height grid while a path is followed: what was not yet seen may
  turn out to be a cable, and the walker executes the latest plan.
- A controller status `blocked` for the current goal triggers a replan; `reached` ends it.
- keys.PLAN answers `PlanRequest`s on the latest maps without touching the current goal.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import msgspec
import numpy as np
import numpy.typing as npt

from proto import keys
from proto.arrays import Array
from proto.messages import (
    CircleSet,
    ControllerStatus,
    CostGrid,
    Footstep,
    GoalStatus,
    HeightGrid,
    Odometry,
    Path,
    PlanReply,
    PlanRequest,
    PositionGoal,
)
from proto.messages import FootstepPlan as FootstepPlanMsg
from proto.robot import RobotSpec
from services.planner.astar import AStarGrid, AStarOptions
from services.planner.errors import InvalidRequest, PlanningError
from services.planner.footsteps import LEFT, RIGHT, FootMap, Pose, follow_path, stance_at
from services.planner.footsteps import warm_up as footsteps_warm_up
from services.planner.plan import (
    GRID_PLANNERS,
    GridFrame,
    PlanOutcome,
    circle_path_safe,
    grid_path_safe,
    path_prefix,
    plan_astar,
    plan_circles,
    remaining_path,
    usable_circles,
    usable_grid,
)
from services.planner.sampling import CircleIndex, SamplingOptions
from services.runtime.node import Node
from services.runtime.service import service_main

log = logging.getLogger("footpath.planner")

CLEARANCE_CAP_M = 1.0e6  # reported when a world has no obstacles (messages carry finite floats)


class PlannerConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Settings of the planner node (`[planner]` table)."""

    weight: float = 3.0  # A*: graded-cost weight (step cost = length × (1 + weight·c/252))
    unknown_cost: int = -1  # A*: cost given to unknown cells, -1 = impassable
    # Sampling plans keep the circle set's margin: the robot's safety margin (the `[robot]`
    # table) the mapper built it for. Sampling paths are shortest paths, so they run along the
    # margin's edge; this much more clearance leaves room for the walker's tracking error and
    # sway (A* gets the same from the graded inflation costs). Plan requests from clients use
    # their margin as given.
    tracking_buffer_m: float = 0.05
    time_limit_s: float = 0.5  # sampling time budget per plan
    max_iterations: int = 0  # sampling iteration budget (0 = time only)
    range_m: float = 3.0  # RRT-family steering step, m
    seed: int = 0
    replan_period_s: float = 0.0  # replan the active goal this often (0 = only when unsafe)
    check_on_map_update: bool = True  # re-check the remaining path on every map update
    # A goal being followed that cannot be planned any more is `blocked`, not failed, for this
    # long (s of stack time): the robot stops and waits while the planner tries again on every
    # map update and every `BLOCKED_RETRY_S`, since what blocks the way may move on (a person
    # in a corridor), as Nav2's navigator waits and retries before it aborts. 0 = fail at once.
    blocked_patience_s: float = 10.0
    footsteps: bool = True  # plan the footsteps along every path (needs keys.HEIGHT)
    # A robot on footstep plans walks the first this many metres of the path's rest, planned
    # again on every height grid: what lies farther may not be mapped yet (columns not seen
    # count as floor), and a walker that cannot take a replan up stops where its plan ends,
    # on soles planned near where the sensors look, never far out on an old map.
    footstep_horizon_m: float = 2.5
    robot: RobotSpec = msgspec.field(default_factory=RobotSpec)  # soles and step limits


BLOCKED_RETRY_S = 0.5  # s of stack time between attempts on a blocked goal (a live map's rate)


class _Maps:
    """The latest maps, with their prepared planning structures (built lazily, once each)."""

    def __init__(self, cfg: PlannerConfig) -> None:
        self.cfg = cfg
        self.costmap: CostGrid | None = None
        self.circles: CircleSet | None = None
        self._grid: dict[str, AStarGrid] = {}
        self._index: dict[float, CircleIndex] = {}

    def set_costmap(self, msg: CostGrid) -> None:
        self.costmap, self._grid = msg, {}

    def set_circles(self, msg: CircleSet) -> None:
        self.circles, self._index = msg, {}

    def frame(self) -> GridFrame:
        m = self._need_costmap()
        h, w = m.data.shape
        return GridFrame(m.resolution_m, m.origin.x, m.origin.y, m.origin.yaw, w, h)

    def costs(self) -> npt.NDArray[np.uint8]:
        return self._need_costmap().data.to_numpy((None, None)).astype(np.uint8)

    def _need_costmap(self) -> CostGrid:
        if self.costmap is None:
            raise InvalidRequest("no cost grid received yet (keys.COSTMAP)")
        return self.costmap

    def grid(self, planner: str) -> AStarGrid:
        if planner not in self._grid:
            unknown = None if self.cfg.unknown_cost < 0 else self.cfg.unknown_cost
            opts = AStarOptions(
                weight=self.cfg.weight,
                unknown_cost=unknown,
                variant="thesis" if planner == "astar_thesis" else "strict",
            )
            self._grid[planner] = AStarGrid(self.costs(), opts)
        return self._grid[planner]

    def margin(self, requested: float | None) -> float:
        if requested is not None:
            return requested
        return self._need_circles().margin_m + self.cfg.tracking_buffer_m

    def _need_circles(self) -> CircleSet:
        if self.circles is None:
            raise InvalidRequest("no circle set received yet (keys.CIRCLES)")
        return self.circles

    def index(self, margin_m: float) -> CircleIndex:
        if margin_m not in self._index:
            c = self._need_circles()
            centers = c.centers.to_numpy((None, 2))
            radii = c.radii.to_numpy((None,))
            self._index[margin_m] = CircleIndex(centers, radii, margin_m, _bounds(c))
        return self._index[margin_m]

    def has_map_for(self, planner: str) -> bool:
        return (self.costmap if planner in GRID_PLANNERS else self.circles) is not None


def _bounds(c: CircleSet) -> tuple[float, float, float, float]:
    xmin, ymin, xmax, ymax = c.bounds
    if xmax > xmin and ymax > ymin:
        return c.bounds
    centers = c.centers.to_numpy((None, 2))
    radii = c.radii.to_numpy((None,))
    if len(centers) == 0:
        raise InvalidRequest("circle set has neither circles nor bounds")
    pad = float(np.max(radii)) + 1.0
    lo = centers.min(axis=0) - pad
    hi = centers.max(axis=0) + pad
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def plan_once(
    maps: _Maps,
    planner: str,
    start: tuple[float, float],
    goal: tuple[float, float],
    *,
    margin_m: float | None = None,
    seed: int | None = None,
    time_limit_s: float | None = None,
    max_iterations: int | None = None,
) -> PlanOutcome:
    """Plan on the latest maps; raises a PlanningError (InvalidRequest when a map is missing)."""
    cfg = maps.cfg
    if planner in GRID_PLANNERS:
        return plan_astar(
            maps.costs(), maps.frame(), start, goal, grid=maps.grid(planner), planner=planner
        )
    margin = maps.margin(margin_m)
    opts = SamplingOptions(
        planner=planner,
        margin_m=margin,
        seed=cfg.seed if seed is None else seed,
        time_limit_s=cfg.time_limit_s if time_limit_s is None else time_limit_s,
        max_iterations=cfg.max_iterations if max_iterations is None else max_iterations,
        range_m=cfg.range_m,
    )
    return plan_circles(maps.index(margin), start, goal, opts)


def outcome_to_path(outcome: PlanOutcome, goal_id: str) -> Path:
    return Path(
        goal_id=goal_id,
        status="ok",
        planner=outcome.planner,
        waypoints=Array.from_numpy(outcome.waypoints, dtype="<f8"),
        cost=outcome.cost,
        length_m=outcome.length_m,
        planning_time_ms=outcome.planning_time_ms,
        iterations=outcome.iterations,
        min_clearance_m=min(outcome.min_clearance_m, CLEARANCE_CAP_M),
    )


def failure_to_path(exc: PlanningError, planner: str, goal_id: str) -> Path:
    return Path(
        goal_id=goal_id,
        status=exc.status,
        message=str(exc),
        planner=planner,
        waypoints=Array.from_numpy(np.zeros((0, 2)), dtype="<f8"),
    )


def _goal_status(path: Path, refused: bool, blocked: bool = False) -> GoalStatus:
    """The goal answer that goes with `path` (a plan, or a failure: of a new goal `refused`, of
    the goal being followed `blocked` while the planner still tries, else `failed`)."""
    ok = path.status == "ok"
    return GoalStatus(
        goal_id=path.goal_id,
        state="accepted"
        if ok
        else ("refused" if refused else ("blocked" if blocked else "failed")),
        status=path.status,
        message=path.message,
        planner=path.planner,
        length_m=path.length_m,
        planning_time_ms=path.planning_time_ms,
        waypoints=path.waypoints.shape[0],
        min_clearance_m=path.min_clearance_m,
    )


class PlannerNode:
    """The planner's state machine on one Node (all handlers run on the node's loop)."""

    def __init__(self, node: Node, cfg: PlannerConfig) -> None:
        self.node, self.cfg = node, cfg
        self.maps = _Maps(cfg)
        self.goal: PositionGoal | None = None
        self.pending = False  # a goal waits for a pose or a map
        self.path: Path | None = None  # the latest successful path for the active goal
        self.pose: Odometry | None = None
        self.plans = 0
        self._first_plan_owed = False  # the pending goal has not been answered yet
        self._refused_keys: set[str] = set()
        self._blocked_since_ns: int | None = None  # stack time the followed goal got blocked
        self.pub = node.publisher(keys.PATH)
        self.status_pub = node.publisher(keys.GOAL_STATUS)
        self.height: HeightGrid | None = None
        self._footmap: FootMap | None = None  # of `height`, built when first needed
        self._stepped: Path | None = None  # the path whose footsteps were last published
        # The soles where they last touched down (map frame: x, y m, yaw rad), and the side of
        # the latest touchdown: the stance foot, so the other one steps next.
        self.feet: dict[str, tuple[float, float, float]] = {}
        self.stance_side = ""
        if cfg.footsteps:
            # Load the footstep kernels now: compiling them on the first path (without numba's
            # cache) would hold that answer back for tens of seconds.
            footsteps_warm_up()
            self.steps_pub = node.publisher(keys.FOOTSTEP_PLAN)
            node.subscribe(keys.HEIGHT, self.on_height, mode="latest", fetch_latest=True)
            node.subscribe(keys.FOOTSTEP, self.on_touchdown, mode="queue", depth=64)
        node.subscribe(keys.POSE, self.on_pose, mode="latest")
        node.subscribe(keys.COSTMAP, self.on_costmap, mode="latest", fetch_latest=True)
        node.subscribe(keys.CIRCLES, self.on_circles, mode="latest", fetch_latest=True)
        # fetch_latest: after a restart, pick up the goal the stack is working on (latched by
        # the mission runner or `make up`) and replan it from the current pose.
        node.subscribe(keys.GOAL, self.on_goal, mode="queue", fetch_latest=True)
        node.subscribe(keys.CONTROLLER_STATUS, self.on_status, mode="queue")
        node.serve(keys.PLAN, self.on_plan_request)
        if cfg.replan_period_s > 0:
            node.every(cfg.replan_period_s, self.on_period)
        if cfg.blocked_patience_s > 0:
            node.every(BLOCKED_RETRY_S, self.on_blocked_retry)

    # ------------------------------------------------------------------ inputs
    def on_pose(self, msg: Odometry, key: str) -> None:
        self.pose = msg
        if self.pending:
            self.replan("pose")

    def _refuse(self, key: str, what: str) -> None:
        self.node.values["refused_inputs"] = self.node.values.get("refused_inputs", 0.0) + 1
        if key not in self._refused_keys:
            self._refused_keys.add(key)
            log.warning("ignoring unusable %s on %s (further ones are only counted)", what, key)

    def on_goal(self, msg: PositionGoal, key: str) -> None:
        # A new goal replaces the current one only once it has a path: a goal that cannot be
        # planned (inside an obstacle, off the map, unreachable) is refused with its status
        # and leaves the robot on its way, as an action server refuses a bad goal.
        previous = (self.goal, self.path, self._blocked_since_ns)
        self.goal, self.path, self.pending = msg, None, True
        self._blocked_since_ns = None
        self.replan("goal", new_goal=True)
        if self.path is None and not self.pending and previous[1] is not None:
            self.goal, self.path, self._blocked_since_ns = previous

    def on_costmap(self, msg: CostGrid, key: str) -> None:
        if not usable_grid(msg):
            self._refuse(key, f"cost grid of shape {msg.data.shape}, dtype {msg.data.dtype}")
            return
        self.maps.set_costmap(msg)
        self._map_updated(grid=True)

    def on_height(self, msg: HeightGrid, key: str) -> None:
        if not usable_grid(msg):
            self._refuse(key, f"height grid of shape {msg.data.shape}, dtype {msg.data.dtype}")
            return
        self.height, self._footmap = msg, None
        # A path planned before the first height grid came gets its footsteps now; a walker on
        # footstep plans gets them replanned on every new map, from where its feet are (what
        # was unknown may now be a cable).
        if self.path is not None and (
            self.path is not self._stepped or self.cfg.robot.command_interface == "footsteps"
        ):
            self.plan_footsteps(self.path)

    def on_touchdown(self, msg: Footstep, key: str) -> None:
        if not all(math.isfinite(v) for v in (msg.x, msg.y, msg.yaw)):
            self._refuse(key, "touchdown with a non-finite pose")
            return
        self.feet[msg.side] = (msg.x, msg.y, msg.yaw)
        self.stance_side = msg.side

    def on_circles(self, msg: CircleSet, key: str) -> None:
        if not usable_circles(msg):
            self._refuse(key, f"circles of shapes {msg.centers.shape} and {msg.radii.shape}")
            return
        self.maps.set_circles(msg)
        self._map_updated(grid=False)

    def on_status(self, msg: ControllerStatus, key: str) -> None:
        if self.goal is None or (msg.goal_id and msg.goal_id != self.goal.goal_id):
            return
        if msg.state == "blocked":
            self.replan("blocked")
        elif msg.state == "reached":
            self.goal, self.pending = None, False

    def on_period(self, now_ns: int) -> None:
        if self.goal is not None:
            self.replan("period")

    def on_blocked_retry(self, now_ns: int) -> None:
        if self.goal is not None and self._blocked_since_ns is not None:
            self.replan("blocked")

    def on_plan_request(self, req: PlanRequest) -> PlanReply:
        start, goal = (req.start.x, req.start.y), (req.goal.x, req.goal.y)
        try:
            outcome = plan_once(
                self.maps,
                req.planner,
                start,
                goal,
                margin_m=req.margin_m,
                seed=req.seed,
                time_limit_s=req.time_limit_s,
                max_iterations=req.max_iterations,
            )
            path = outcome_to_path(outcome, req.request_id)
        except PlanningError as exc:
            path = failure_to_path(exc, req.planner, req.request_id)
        return PlanReply(request_id=req.request_id, path=path)

    # ------------------------------------------------------------------ logic
    def _map_updated(self, grid: bool) -> None:
        goal = self.goal
        if goal is None:
            return
        uses_grid = goal.planner in GRID_PLANNERS
        if uses_grid != grid:
            return
        if self.pending or self.path is None:
            self.replan("map")  # waiting for this map, or the last attempt failed: try again
            return
        if self.cfg.check_on_map_update and not self.path_safe():
            self.replan("unsafe")

    def path_safe(self) -> bool:
        """Whether the rest of the current path is still safe on the latest map."""
        if self.path is None or self.goal is None:
            return True
        wp = self.path.waypoints.to_numpy((None, 2))
        if self.pose is not None:
            wp = remaining_path(wp, (self.pose.x, self.pose.y))
        try:
            if self.goal.planner in GRID_PLANNERS:
                return grid_path_safe(
                    self.maps.costs(), self.maps.frame(), wp, self.cfg.unknown_cost >= 0
                )
            return circle_path_safe(self.maps.index(self.maps.margin(None)), wp)
        except PlanningError:
            return False

    def replan(self, reason: str, new_goal: bool = False) -> None:
        """Plan the current goal from the latest pose and answer it. `new_goal`: the goal has
        just arrived (or is still waiting for its first plan), so a failure refuses it rather
        than failing a plan being followed."""
        goal = self.goal
        if goal is None:
            return
        if self.pose is None or not self.maps.has_map_for(goal.planner):
            self.pending = True  # planned as soon as the pose and the map are in
            self._first_plan_owed = self._first_plan_owed or new_goal
            return
        new_goal = new_goal or self._first_plan_owed
        self.pending = self._first_plan_owed = False
        start = (self.pose.x, self.pose.y)
        try:
            outcome = plan_once(self.maps, goal.planner, start, (goal.x, goal.y))
            msg = outcome_to_path(outcome, goal.goal_id)
            self.path = msg
            if self._blocked_since_ns is not None:
                log.info("goal %r: the way is open again", goal.goal_id)
            self._blocked_since_ns = None
        except PlanningError as exc:
            msg = failure_to_path(exc, goal.planner, goal.goal_id)
            self.path = None
            self.node.values["failures"] = self.node.values.get("failures", 0.0) + 1
            log.warning("goal %r (%s): %s", goal.goal_id, reason, exc)
        self.plans += 1
        self.node.values["plans"] = float(self.plans)
        self.node.values["last_planning_ms"] = msg.planning_time_ms
        # Refusing a new goal leaves the path key to the plan being followed; a followed goal
        # that cannot be planned any more gets its explicit no-plan there (the robot stops).
        refused = msg.status != "ok" and new_goal
        blocked = again = False
        if msg.status != "ok" and not refused:
            now = self.node.clock.now_ns()
            again = self._blocked_since_ns is not None
            if self._blocked_since_ns is None:
                self._blocked_since_ns = now
            waited_s = (now - self._blocked_since_ns) / 1e9
            blocked = waited_s < self.cfg.blocked_patience_s
            if not blocked:  # given up: the goal is dropped, and the failure is final
                self.goal, self._blocked_since_ns = None, None
                self.node.values["failed_goals"] = self.node.values.get("failed_goals", 0.0) + 1
        if blocked and again:
            return  # still blocked: the no-plan and the status are out already
        if not refused:
            self.pub.put(msg)
        self.status_pub.put(_goal_status(msg, refused, blocked))
        if msg.status == "ok":
            self.plan_footsteps(msg)
        log.info(
            "goal %r: %s by %s (%s): %d waypoints, %.2f m, %.1f ms",
            goal.goal_id,
            msg.status,
            goal.planner,
            reason,
            msg.waypoints.shape[0],
            msg.length_m,
            msg.planning_time_ms,
        )

    def _start_stance(self) -> tuple[Pose, Pose, int | None]:
        """The soles to plan from, and the side that steps first: where the feet last touched
        down (the stance foot stays, the other one steps next), or, before any touchdown, the
        stance the walker starts in at the latest pose."""
        if "left" in self.feet and "right" in self.feet:
            first = RIGHT if self.stance_side == "left" else LEFT
            return self.feet["left"], self.feet["right"], first
        assert self.pose is not None
        left, right = stance_at(self.pose.x, self.pose.y, self.pose.yaw, self.cfg.robot)
        return left, right, None

    def plan_footsteps(self, path: Path) -> None:
        """Footsteps along `path` from the feet (`_start_stance`), published (or the failure)."""
        if not self.cfg.footsteps or self.height is None or self.pose is None:
            return
        h = self.height
        env = self.cfg.robot.envelope
        try:
            if self._footmap is None:
                self._footmap = FootMap(
                    h.heights_m(), h.resolution_m, (h.origin.x, h.origin.y), robot=self.cfg.robot
                )
            left, right, first = self._start_stance()
            wp = remaining_path(path.waypoints.to_numpy((None, 2)), (self.pose.x, self.pose.y))
            if self.cfg.robot.command_interface == "footsteps":
                wp = path_prefix(wp, self.cfg.footstep_horizon_m)
            plan = follow_path(self._footmap, wp, left, right, first=first)
            steps = plan.steps
            msg = FootstepPlanMsg(
                goal_id=path.goal_id,
                sides=Array.from_numpy(np.ascontiguousarray(steps["side"]), dtype="|u1"),
                poses=Array.from_numpy(
                    np.stack([steps["x"], steps["y"], steps["yaw"]], axis=1), dtype="<f8"
                ),
                times_s=Array.from_numpy(np.ascontiguousarray(steps["time_s"]), dtype="<f8"),
                method=plan.method,
                planning_time_ms=plan.planning_time_ms,
                length_m=env.sole_length_m,
                width_m=env.sole_width_m,
            )
        except PlanningError as exc:
            log.warning("goal %r: no footsteps along its path: %s", path.goal_id, exc)
            empty = np.zeros((0, 3))
            msg = FootstepPlanMsg(
                goal_id=path.goal_id,
                status=exc.status,
                message=str(exc),
                sides=Array.from_numpy(np.zeros(0, np.uint8), dtype="|u1"),
                poses=Array.from_numpy(empty, dtype="<f8"),
                times_s=Array.from_numpy(np.zeros(0), dtype="<f8"),
                length_m=env.sole_length_m,
                width_m=env.sole_width_m,
            )
        self._stepped = path
        self.node.values["footsteps"] = float(msg.sides.shape[0])
        self.node.values["footstep_planning_ms"] = msg.planning_time_ms
        self.steps_pub.put(msg)


def setup(node: Node, cfg: PlannerConfig) -> None:
    PlannerNode(node, cfg)


def main(argv: Sequence[str] | None = None) -> int:
    return service_main("planner", PlannerConfig, setup, argv, description=__doc__)
