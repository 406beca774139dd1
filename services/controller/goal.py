"""Goal and progress checks for the controller, as pure cores.

`GoalChecker` decides when the goal is reached: within the position tolerance (and the yaw
tolerance, when the goal has a heading) once the tracker has finished its approach, or while
inside the tolerances and stalled there. Once reached it stays reached until the robot leaves
the tolerances by a hysteresis band, so the robot does not start and stop at the goal.

`ProgressMonitor` reports "blocked" when a progress figure (metres along the path) has not
improved by `min_progress_m` for `blocked_after_s` of stack time, so the planner can replan.
Times are stamps in ns on the stack clock, never wall time.
"""

from __future__ import annotations

import msgspec


class GoalConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Tolerances and progress limits."""

    position_tolerance_m: float = 0.25  # default when the goal does not say
    yaw_tolerance_rad: float = 0.25  # default when the goal does not say
    hysteresis_m: float = 0.10  # leave "reached" only beyond tolerance + this
    hysteresis_rad: float = 0.10
    stalled_reached_s: float = 2.0  # inside the tolerances without progress this long = reached
    blocked_after_s: float = 10.0  # no progress for this long = blocked
    min_progress_m: float = 0.10  # what counts as progress, m along the path

    def __post_init__(self) -> None:
        for name in ("position_tolerance_m", "yaw_tolerance_rad", "blocked_after_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"goal.{name} must be positive, got {getattr(self, name)}")
        for name in ("hysteresis_m", "hysteresis_rad", "stalled_reached_s", "min_progress_m"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"goal.{name} must not be negative, got {getattr(self, name)}")


class GoalChecker:
    """Goal reached with tolerances and hysteresis."""

    def __init__(
        self, position_tolerance_m: float, yaw_tolerance_rad: float, cfg: GoalConfig
    ) -> None:
        self.position_tolerance_m = position_tolerance_m
        self.yaw_tolerance_rad = yaw_tolerance_rad
        self.cfg = cfg
        self.reached = False

    def update(
        self,
        distance_m: float,
        yaw_error_rad: float | None,
        tracker_at_end: bool,
        stalled_s: float = 0.0,
    ) -> bool:
        """New reached state; `yaw_error_rad` None = any final heading is fine."""
        yaw_err = 0.0 if yaw_error_rad is None else abs(yaw_error_rad)
        if self.reached:
            if (
                distance_m > self.position_tolerance_m + self.cfg.hysteresis_m
                or yaw_err > self.yaw_tolerance_rad + self.cfg.hysteresis_rad
            ):
                self.reached = False
        else:
            inside = distance_m <= self.position_tolerance_m and yaw_err <= self.yaw_tolerance_rad
            settled = tracker_at_end or stalled_s >= self.cfg.stalled_reached_s
            self.reached = inside and settled
        return self.reached


class ProgressMonitor:
    """No progress for a while = blocked."""

    def __init__(self, blocked_after_s: float, min_progress_m: float) -> None:
        self.blocked_after_ns = int(blocked_after_s * 1e9)
        self.min_progress_m = min_progress_m
        self._best: float | None = None
        self._since_ns: int | None = None

    def reset(self) -> None:
        self._best = None
        self._since_ns = None

    def update(self, progress_m: float, stamp_ns: int) -> bool:
        """Feed the current progress; True when it has stalled for `blocked_after_s`."""
        if self._best is None or self._since_ns is None:
            self._best, self._since_ns = progress_m, stamp_ns
            return False
        if progress_m >= self._best + self.min_progress_m:
            self._best, self._since_ns = progress_m, stamp_ns
            return False
        return stamp_ns - self._since_ns >= self.blocked_after_ns

    def stalled_s(self, stamp_ns: int) -> float:
        """Stack seconds since the last progress."""
        if self._since_ns is None:
            return 0.0
        return max(0.0, (stamp_ns - self._since_ns) * 1e-9)
