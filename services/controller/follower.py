"""The controller's decision for one tick: tracker + goal/progress checks + safety gate.

`Follower` is pure (no I/O, no clocks of its own): the node, the tests and the benchmark feed
it the path, the pose with its stamp, the cost grid and the tick time, and get back the gated
body command and the status figures. States: idle (no path), following, reached, blocked (no
progress for a while; held at zero until a new path arrives) and stopped_by_gate (stale pose or
path, or stop cost ahead).
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

import msgspec
import numpy as np
import numpy.typing as npt

from proto.robot import RobotSpec
from services.controller.gate import CostLookup, GateConfig, gate, limit_accel
from services.controller.geometry import ZERO, Polyline, Pose, Twist, wrap_angle
from services.controller.goal import GoalChecker, GoalConfig, ProgressMonitor
from services.controller.heading_pd import HeadingPD, HeadingPDConfig
from services.controller.pursuit import Pursuit, PursuitConfig

State = Literal["idle", "following", "reached", "blocked", "stopped_by_gate"]
ControllerName = Literal["pursuit", "heading_pd"]


class FollowerConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Which tracker, and the settings of every part."""

    controller: ControllerName = "pursuit"
    heading_pd: HeadingPDConfig = msgspec.field(default_factory=HeadingPDConfig)
    pursuit: PursuitConfig = msgspec.field(default_factory=PursuitConfig)
    goal: GoalConfig = msgspec.field(default_factory=GoalConfig)
    gate: GateConfig = msgspec.field(default_factory=GateConfig)
    robot: RobotSpec = msgspec.field(default_factory=RobotSpec)  # footprint and limits


class Decision(NamedTuple):
    """One tick's command and status."""

    twist: Twist  # gated body-frame command
    state: State
    message: str
    waypoint_index: int
    cross_track_m: float
    heading_error_rad: float
    distance_to_goal_m: float


class Follower:
    """Follows one path at a time with the configured tracker."""

    def __init__(self, cfg: FollowerConfig) -> None:
        self.cfg = cfg
        self.tracker: HeadingPD | Pursuit = (
            HeadingPD(cfg.heading_pd)
            if cfg.controller == "heading_pd"
            else Pursuit(cfg.pursuit, cfg.robot)
        )
        self.goal_id = ""
        self.path: Polyline | None = None
        self.path_stamp_ns = 0
        self.goal_yaw: float | None = None
        self.costs: CostLookup | None = None
        self.stop_distance_m = 0.0  # the walker's, from its last WalkerState (0 before one)
        self._goal = GoalChecker(
            cfg.goal.position_tolerance_m, cfg.goal.yaw_tolerance_rad, cfg.goal
        )
        self._progress = ProgressMonitor(cfg.goal.blocked_after_s, cfg.goal.min_progress_m)
        self._blocked = False
        self._last = ZERO
        self._last_ns: int | None = None
        self._s_hint: float | None = None
        self.idle_message = "no path"
        self.hold_reason = ""  # set: stop and wait (a service the robot relies on is down)

    @property
    def controller_name(self) -> str:
        return self.tracker.name

    def set_path(
        self,
        waypoints: npt.ArrayLike,
        stamp_ns: int,
        goal_id: str = "",
        goal_yaw_rad: float | None = None,
        position_tolerance_m: float | None = None,
        yaw_tolerance_rad: float | None = None,
    ) -> None:
        """Follow a new path from its start (replacing any current one)."""
        pts = np.asarray(waypoints, dtype=np.float64)
        self.path = Polyline(pts)
        self.tracker.reset(pts, goal_yaw_rad)
        self.path_stamp_ns = stamp_ns
        self.goal_id = goal_id
        self.goal_yaw = goal_yaw_rad
        g = self.cfg.goal
        self._goal = GoalChecker(
            position_tolerance_m or g.position_tolerance_m,
            yaw_tolerance_rad or g.yaw_tolerance_rad,
            g,
        )
        self._progress.reset()
        self._blocked = False
        self._s_hint = None

    def set_goal_heading(
        self,
        goal_yaw_rad: float | None,
        position_tolerance_m: float | None = None,
        yaw_tolerance_rad: float | None = None,
    ) -> None:
        """Update the current goal's heading/tolerances without restarting the path."""
        self.goal_yaw = goal_yaw_rad
        self.tracker.set_goal_yaw(goal_yaw_rad)
        if position_tolerance_m is not None:
            self._goal.position_tolerance_m = position_tolerance_m
        if yaw_tolerance_rad is not None:
            self._goal.yaw_tolerance_rad = yaw_tolerance_rad

    def clear_path(self, message: str = "no path") -> None:
        self.path = None
        self.goal_id = ""
        self.idle_message = message
        self._blocked = False

    def hold(self, reason: str) -> None:
        """Stop and wait while `reason` is set (""  = go on); the path is kept.

        Waiting is not lack of progress: the progress monitor starts afresh on release.
        """
        if self.hold_reason and not reason:
            self._progress.reset()
        self.hold_reason = reason

    def set_costs(self, costs: CostLookup | None) -> None:
        self.costs = costs

    def set_stop_distance(self, stop_distance_m: float) -> None:
        """The walker's latest stopping distance (m), kept free by the gate's look-ahead."""
        self.stop_distance_m = stop_distance_m

    def _dt_s(self, now_ns: int) -> float:
        if self._last_ns is None:
            return 0.05  # first command: one nominal period of acceleration from rest
        return max(0.0, min(0.25, (now_ns - self._last_ns) * 1e-9))

    def _emit(self, twist: Twist, now_ns: int) -> Twist:
        self._last, self._last_ns = twist, now_ns
        return twist

    def _soft_stop(self, now_ns: int) -> Twist:
        """Come to rest within the acceleration limits (a normal stop, not an emergency)."""
        return self._emit(limit_accel(ZERO, self._last, self._dt_s(now_ns), self.cfg.robot), now_ns)

    def step(self, pose: Pose | None, pose_stamp_ns: int, now_ns: int) -> Decision:
        """The gated command for tick time `now_ns` given the latest pose and its stamp."""
        path = self.path
        if pose is None:
            return Decision(
                self._emit(ZERO, now_ns),
                "idle" if path is None else "stopped_by_gate",
                "no pose yet",
                0,
                0.0,
                0.0,
                0.0,
            )
        pose_age_s = max(0.0, (now_ns - pose_stamp_ns) * 1e-9)
        if pose_age_s > self.cfg.gate.pose_timeout_s:  # never move, not even to brake, on it
            return Decision(
                self._emit(ZERO, now_ns),
                "idle" if path is None else "stopped_by_gate",
                f"pose is {pose_age_s:.2f} s old",
                0,
                0.0,
                0.0,
                0.0,
            )
        if path is None:
            return Decision(self._soft_stop(now_ns), "idle", self.idle_message, 0, 0.0, 0.0, 0.0)
        if self.hold_reason:
            return Decision(
                self._soft_stop(now_ns), "stopped_by_gate", self.hold_reason, 0, 0.0, 0.0, 0.0
            )
        proj = path.project(pose.x, pose.y, self._s_hint, self.cfg.pursuit.projection_window_m)
        self._s_hint = proj.s_m
        ex, ey = path.end
        dist = math.hypot(ex - pose.x, ey - pose.y)
        yaw_err = None if self.goal_yaw is None else wrap_angle(self.goal_yaw - pose.yaw)
        path_age_s = max(0.0, (now_ns - self.path_stamp_ns) * 1e-9)
        if self._blocked:
            return Decision(
                self._soft_stop(now_ns),
                "blocked",
                "no progress; waiting for a new path",
                0,
                proj.cross_track_m,
                0.0,
                dist,
            )
        cost_here = self.costs.cost_at_point(pose.x, pose.y) if self.costs is not None else None
        if isinstance(self.tracker, Pursuit):
            out = self.tracker.step(pose, pose_stamp_ns, cost_here)
        else:
            out = self.tracker.step(pose, pose_stamp_ns)
        stalled_s = self._progress.stalled_s(now_ns)
        if self._goal.update(dist, yaw_err, out.at_end, stalled_s):
            self._progress.reset()
            return Decision(
                self._soft_stop(now_ns),
                "reached",
                "",
                out.waypoint_index,
                proj.cross_track_m,
                out.heading_error_rad,
                dist,
            )
        progress = (
            proj.s_m
            if yaw_err is None or not out.at_end
            else path.length_m + (math.pi - abs(yaw_err))
        )
        if self._progress.update(progress, now_ns):
            self._blocked = True
            return Decision(
                self._soft_stop(now_ns),
                "blocked",
                f"no progress for {self.cfg.goal.blocked_after_s:g} s",
                out.waypoint_index,
                proj.cross_track_m,
                out.heading_error_rad,
                dist,
            )
        g = gate(
            out.twist,
            self._last,
            self._dt_s(now_ns),
            pose,
            self.costs,
            self.cfg.gate,
            self.cfg.robot,
            pose_age_s,
            path_age_s,
            self.stop_distance_m,
        )
        self._emit(g.twist, now_ns)
        state: State = "stopped_by_gate" if g.stopped else "following"
        return Decision(
            g.twist,
            state,
            g.reason,
            out.waypoint_index,
            proj.cross_track_m,
            out.heading_error_rad,
            dist,
        )
