"""The simulator's built-in `goto` walker: a straight-line walk to a position, like `action-goto`.

Given a target (x, y), an optional final heading and tolerances, the walker turns in place
towards the target, walks the straight line to it (steering to hold the line, slowing down near
the end), then turns to the final heading if one was asked for. It does not avoid obstacles:
it is the simple position command the thesis used for A* waypoints. If the robot makes no
progress for `stall_s` (it is pushing against something) the walk ends as "blocked".
Pure: poses in, body-frame velocity commands out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from sim.core import NS_PER_S, Pose

WalkerState = Literal["idle", "following", "reached", "blocked"]


def wrap_angle(a: float) -> float:
    """Angle in (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


@dataclass(frozen=True)
class GotoTarget:
    goal_id: str
    x: float  # m, map frame
    y: float  # m
    yaw: float | None  # rad; None = any final heading
    position_tolerance_m: float
    yaw_tolerance_rad: float


@dataclass(frozen=True)
class WalkerConfig:
    speed_mps: float = 0.5  # cruise speed on the line
    turn_rate_radps: float = 0.6  # largest turn rate
    heading_gain: float = 1.5  # wz per rad of heading error
    slow_radius_m: float = 0.8  # speed falls linearly inside this distance
    turn_in_place_rad: float = 0.35  # above this heading error, stop and turn
    stall_s: float = 3.0  # no progress for this long -> blocked
    stall_progress_m: float = 0.05


class GotoWalker:
    """State machine: idle -> following -> reached | blocked (a new `start` restarts it)."""

    def __init__(self, config: WalkerConfig | None = None) -> None:
        self.config = config or WalkerConfig()
        self.target: GotoTarget | None = None
        self.state: WalkerState = "idle"
        self.message = ""
        self.distance_m = 0.0
        self.heading_error_rad = 0.0
        self.cross_track_m = 0.0
        self._line_start: tuple[float, float] = (0.0, 0.0)
        self._best_distance = math.inf
        self._best_ns = 0
        self._started = False
        self._aligning = False

    @property
    def active(self) -> bool:
        return self.state == "following"

    def start(self, target: GotoTarget) -> None:
        self.target = target
        self.state = "following"
        self.message = ""
        self._started = False
        self._aligning = False

    def cancel(self, reason: str) -> None:
        if self.state == "following":
            self.state = "idle"
            self.message = reason

    def update(self, pose: Pose, now_ns: int) -> tuple[float, float, float] | None:
        """The body-frame command for this instant, or None when not following."""
        tgt = self.target
        if tgt is None or self.state != "following":
            return None
        c = self.config
        if not self._started:
            self._started = True
            self._line_start = (pose.x, pose.y)
            self._best_distance = math.inf
            self._best_ns = now_ns
        dx, dy = tgt.x - pose.x, tgt.y - pose.y
        dist = math.hypot(dx, dy)
        self.distance_m = dist
        sx, sy = self._line_start
        lx, ly = tgt.x - sx, tgt.y - sy
        length = math.hypot(lx, ly)
        # Signed distance from the start->target line (left positive).
        self.cross_track_m = ((pose.x - sx) * -ly + (pose.y - sy) * lx) / length if length else 0.0
        if dist < self._best_distance - c.stall_progress_m:
            self._best_distance, self._best_ns = dist, now_ns
        # Once at the position, stay in the final turn unless pushed well away (the sway
        # moves the body a few cm while it turns in place).
        if dist <= tgt.position_tolerance_m or (
            self._aligning and dist <= 2 * tgt.position_tolerance_m + 0.05
        ):
            self._aligning = True
            if tgt.yaw is None:
                return self._finish("reached", "position reached")
            err = wrap_angle(tgt.yaw - pose.yaw)
            self.heading_error_rad = err
            if abs(err) <= tgt.yaw_tolerance_rad:
                return self._finish("reached", "pose reached")
            self._best_ns = now_ns  # turning in place is progress
            return 0.0, 0.0, self._turn(err)
        self._aligning = False
        if now_ns - self._best_ns > c.stall_s * NS_PER_S:
            return self._finish("blocked", f"no progress for {c.stall_s:g} s, {dist:.2f} m away")
        err = wrap_angle(math.atan2(dy, dx) - pose.yaw)
        self.heading_error_rad = err
        if abs(err) > c.turn_in_place_rad:
            self._best_ns = max(self._best_ns, now_ns - int(c.stall_s * NS_PER_S) // 2)
            return 0.0, 0.0, self._turn(err)
        speed = c.speed_mps * min(1.0, dist / c.slow_radius_m)
        speed = max(speed, 0.1)
        return speed * math.cos(err), 0.0, self._turn(err)

    def _turn(self, err: float) -> float:
        c = self.config
        return max(-c.turn_rate_radps, min(c.turn_rate_radps, c.heading_gain * err))

    def _finish(self, state: WalkerState, message: str) -> tuple[float, float, float]:
        self.state = state
        self.message = message
        return 0.0, 0.0, 0.0
