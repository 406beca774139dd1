"""The safety gate every command passes before it reaches the motors, as a pure core.

In order:
1. Staleness: a pose or path older than its limit (stack time) gives an immediate zero.
2. Speed limits per axis: the robot's (`proto.robot.RobotSpec`), and forward and backward the
   gate's own, lower caps (the controller walks slower than the robot could). The translation
   is scaled as a whole so that every axis is within its limit, which keeps the direction of
   travel (clipping one axis would bend the path).
3. The robot's acceleration limits per axis against the previous command, dt from the stack
   clock; the change is again scaled as a whole.
4. Collision look-ahead: the command is held for `horizon_s` from the current pose (the exact
   arc of a constant body twist) and sampled against the cost grid. A sample is blocked when
   its cost is at least `stop_cost` (lethal, 254, by default) or when the body, a disc of the
   robot's footprint radius around the centre, would overlap a lethal cell. Scaling a twist keeps
   its arc and only slows the walk along it, so if the arc is blocked after t_hit seconds the
   whole twist is scaled by (t_hit - margin) / horizon: the robot slows as it nears the
   obstacle and stops before touching it. A walker cannot stop dead (it finishes its step and
   takes the steps its capture point needs), so the arc is followed on for the distance the
   walker reports it needs to stop (`WalkerState.stop_distance_m`), and that distance is kept
   free before the blocked place as well. When the robot already stands in a blocked place,
   only a command whose arc leaves it within the horizon, without going deeper first (higher
   cost, or closer to a lethal cell), may move: the robot can walk out, never further in.
   Safety wins over smoothness: this step may brake harder than the acceleration limit.

Costs are Nav2 uint8 values on a grid with row 0 at the bottom and `origin` the map pose of
cell (0, 0)'s corner. The gate does not rely on what the mapper's 253 band means (footpath's
mapper widens it to the planning margin, wider than the body): the body footprint is checked
against lethal cells directly, with OpenCV's exact distance transform.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import msgspec
import numpy as np
import numpy.typing as npt

from proto.messages import LETHAL_OBSTACLE, NO_INFORMATION
from proto.robot import RobotSpec
from services.controller.geometry import ZERO, Pose, Twist, integrate_twist


class GridError(ValueError):
    """A cost grid is unusable (wrong dtype or shape, bad resolution)."""


class GateConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Limits of the safety gate; the body's footprint and the robot's velocity and acceleration
    limits come with the `RobotSpec` each check is given."""

    pose_timeout_s: float = 0.5  # a pose older than this (stack time) stops the robot
    path_timeout_s: float = 0.0  # a path older than this stops the robot; 0 = paths never expire
    # Forward and backward caps below the robot's limits (the lower of the two applies): the
    # trackers cruise well under them, and a command beyond is walked no faster than this.
    max_vx_mps: float = 0.8
    max_vx_reverse_mps: float = 0.3
    horizon_s: float = 1.0  # forward simulation of each command
    stop_cost: int = LETHAL_OBSTACLE  # costs from here to 254 are never entered
    unknown_is_obstacle: bool = False  # treat 255 (and off-grid) like stop cost
    stop_margin_m: float = 0.05  # stop this far before the first stop-cost sample
    min_scale: float = 0.05  # a look-ahead scale below this is a full stop

    def __post_init__(self) -> None:
        for name in (
            "pose_timeout_s",
            "max_vx_mps",
            "max_vx_reverse_mps",
            "horizon_s",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"gate.{name} must be positive, got {getattr(self, name)}")
        for name in ("path_timeout_s", "stop_margin_m"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"gate.{name} must not be negative, got {getattr(self, name)}")
        if not 1 <= self.stop_cost <= 254:
            raise ValueError(f"gate.stop_cost must be in 1..254, got {self.stop_cost}")


class CostLookup:
    """Nav2 costs by map position: uint8 (height, width), row 0 at the bottom."""

    def __init__(
        self,
        data: npt.ArrayLike,
        resolution_m: float,
        origin_x: float = 0.0,
        origin_y: float = 0.0,
        origin_yaw: float = 0.0,
    ) -> None:
        grid = np.asarray(data)
        if grid.ndim != 2 or grid.dtype != np.uint8 or grid.size == 0:
            raise GridError(
                f"cost grid must be non-empty uint8 (height, width), got {grid.dtype} {grid.shape}"
            )
        if not resolution_m > 0.0:
            raise GridError(f"cost grid resolution must be positive, got {resolution_m}")
        self.data = grid
        self.resolution_m = resolution_m
        self.origin = (origin_x, origin_y, origin_yaw)
        self._c, self._s = math.cos(origin_yaw), math.sin(origin_yaw)
        self._lethal_distance: npt.NDArray[np.float32] | None = None

    def lethal_distance(self) -> npt.NDArray[np.float32]:
        """Distance (m) from each cell's centre to the nearest lethal cell's edge (0 on one).

        OpenCV's exact Euclidean transform gives centre-to-centre distances; half a cell
        less is the distance to that cell's nearest edge (exact along the axes, a little
        short on the diagonals, so on the safe side). Computed once per grid.
        """
        if self._lethal_distance is None:
            lethal = self.data == LETHAL_OBSTACLE
            if not lethal.any():
                self._lethal_distance = np.full(self.data.shape, np.inf, dtype=np.float32)
            else:
                free = np.where(lethal, 0, 255).astype(np.uint8)
                d = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
                edge = (d - 0.5) * np.float32(self.resolution_m)
                self._lethal_distance = np.where(lethal, 0.0, np.maximum(edge, 0.0)).astype(
                    np.float32
                )
        return self._lethal_distance

    def _cells(
        self, x: npt.ArrayLike, y: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
        dx = np.asarray(x, dtype=np.float64) - self.origin[0]
        dy = np.asarray(y, dtype=np.float64) - self.origin[1]
        gx = self._c * dx + self._s * dy  # into the grid's own axes
        gy = -self._s * dx + self._c * dy
        col = np.floor(gx / self.resolution_m).astype(np.int64)
        row = np.floor(gy / self.resolution_m).astype(np.int64)
        h, w = self.data.shape
        inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
        return row, col, inside

    def clearance_at(self, x: npt.ArrayLike, y: npt.ArrayLike) -> npt.NDArray[np.float32]:
        """Distance (m) to the nearest lethal cell at map points; off the grid is +inf."""
        row, col, inside = self._cells(x, y)
        out = np.full(np.shape(row), np.inf, dtype=np.float32)
        out[inside] = self.lethal_distance()[row[inside], col[inside]]
        return out

    def cost_at(self, x: npt.ArrayLike, y: npt.ArrayLike) -> npt.NDArray[np.uint8]:
        """Costs at map points; off the grid is NO_INFORMATION (255)."""
        row, col, inside = self._cells(x, y)
        out = np.full(np.shape(col), NO_INFORMATION, dtype=np.uint8)
        out[inside] = self.data[row[inside], col[inside]]
        return out

    def cost_at_point(self, x: float, y: float) -> int:
        return int(self.cost_at(np.array([x]), np.array([y]))[0])


class GateResult(NamedTuple):
    twist: Twist
    stopped: bool  # the gate (not the tracker) brought the command to zero
    scale: float  # look-ahead scale applied (1 = untouched)
    reason: str  # "" when untouched


def limit_speed(t: Twist, cfg: GateConfig, robot: RobotSpec) -> Twist:
    """Per-axis speed limits; translation scaled as a whole to keep its direction."""
    k = 1.0
    if t.vx >= 0.0:
        vx_cap = min(cfg.max_vx_mps, robot.max_vx_mps)
    else:
        vx_cap = min(cfg.max_vx_reverse_mps, robot.max_vx_reverse_mps)
    if abs(t.vx) > vx_cap:
        k = min(k, vx_cap / abs(t.vx))
    if abs(t.vy) > robot.max_vy_mps:
        k = min(k, robot.max_vy_mps / abs(t.vy))
    wz = max(-robot.max_wz_radps, min(robot.max_wz_radps, t.wz))
    return Twist(t.vx * k, t.vy * k, wz)


def limit_accel(t: Twist, last: Twist, dt_s: float, robot: RobotSpec) -> Twist:
    """Per-axis acceleration limits against `last`; the translational change keeps direction."""
    if dt_s <= 0.0:
        return last
    dvx, dvy = t.vx - last.vx, t.vy - last.vy
    k = 1.0
    dv_max = robot.max_accel_mps2 * dt_s
    if abs(dvx) > dv_max:
        k = min(k, dv_max / abs(dvx))
    if abs(dvy) > dv_max:
        k = min(k, dv_max / abs(dvy))
    dw_max = robot.max_yaw_accel_radps2 * dt_s
    dw = max(-dw_max, min(dw_max, t.wz - last.wz))
    return Twist(last.vx + k * dvx, last.vy + k * dvy, last.wz + dw)


def lookahead_scale(
    pose: Pose,
    t: Twist,
    costs: CostLookup,
    cfg: GateConfig,
    robot: RobotSpec,
    stop_distance_m: float = 0.0,
) -> float:
    """Largest factor in [0, 1] for `t` whose `horizon_s` arc stops short of blocked places,
    `stop_distance_m` (what the walker needs to come to rest) and the stop margin before them."""
    speed = math.hypot(t.vx, t.vy)
    if speed < 1e-9:
        return 1.0  # turning in place: the disc footprint covers the same cells
    # The arc is followed on past the horizon for as long as stopping would take.
    t_end = cfg.horizon_s + stop_distance_m / speed
    travel_m = speed * t_end
    n = max(2, math.ceil(travel_m / (0.5 * costs.resolution_m)) + 1)
    times = np.linspace(0.0, t_end, n)
    arc = integrate_twist(pose, t, times)
    c = costs.cost_at(arc[:, 0], arc[:, 1]).astype(np.int16)
    blocked = (c >= cfg.stop_cost) & (c <= LETHAL_OBSTACLE)
    if cfg.unknown_is_obstacle:
        blocked |= c == NO_INFORMATION
    clear = costs.clearance_at(arc[:, 0], arc[:, 1])
    blocked |= clear < robot.footprint_radius_m
    if not blocked.any():
        return 1.0
    if blocked[0]:
        # Already inside: only a way out is allowed, one that leaves the blocked place within
        # the horizon without going deeper first; re-entering later is checked as usual.
        free = np.flatnonzero(~blocked)
        if free.size == 0:
            return 0.0
        out = slice(0, int(free[0]))
        deeper = (c[out] > c[0]).any() or (clear[out] < clear[0] - 0.5 * costs.resolution_m).any()
        if deeper:
            return 0.0
        rest = blocked[free[0] :]
        if not rest.any():
            return 1.0
        t_hit = float(times[free[0] + int(np.argmax(rest))])
    else:
        t_hit = float(times[int(np.argmax(blocked))])
    # Stop `stop_margin_m` before the first blocked sample (its cell may start a sample early),
    # and the walker's stopping distance before that.
    t_ok = t_hit - (cfg.stop_margin_m + 0.5 * costs.resolution_m + stop_distance_m) / speed
    return max(0.0, min(1.0, t_ok / cfg.horizon_s))


def gate(
    t: Twist,
    last: Twist,
    dt_s: float,
    pose: Pose,
    costs: CostLookup | None,
    cfg: GateConfig,
    robot: RobotSpec,
    pose_age_s: float,
    path_age_s: float = 0.0,
    stop_distance_m: float = 0.0,
) -> GateResult:
    """The full gate for one command; `last` is the previous gated command, `stop_distance_m`
    the walker's reported stopping distance."""
    if pose_age_s > cfg.pose_timeout_s:
        return GateResult(ZERO, True, 0.0, f"pose is {pose_age_s:.2f} s old")
    if cfg.path_timeout_s > 0.0 and path_age_s > cfg.path_timeout_s:
        return GateResult(ZERO, True, 0.0, f"path is {path_age_s:.1f} s old")
    out = limit_accel(limit_speed(t, cfg, robot), last, dt_s, robot)
    if costs is None:
        return GateResult(out, False, 1.0, "")
    k = lookahead_scale(pose, out, costs, cfg, robot, stop_distance_m)
    if k >= 1.0:
        return GateResult(out, False, 1.0, "")
    if k < cfg.min_scale:
        moving = math.hypot(t.vx, t.vy) > 1e-9
        # Keep turning in place: it sweeps no cells and lets the tracker face a way out.
        return GateResult(Twist(0.0, 0.0, out.wz), moving, 0.0, "stop cost ahead")
    return GateResult(out.scaled(k), False, k, "slowing for cost ahead")
