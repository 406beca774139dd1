"""Planar geometry shared by the controller cores: angles, frames, twists and path polylines.

Pure numpy/float code, no I/O. Frames follow docs/design.md: `map` (x east, y north, yaw CCW from
+x) and `base` (x forward, y left). A body twist (vx, vy, wz) held constant moves the robot
along a circular arc (a straight line when wz = 0); `integrate_twist` gives that arc in closed
form, which is both the kinematic model of the tests and the gate's forward simulation.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


class PathError(ValueError):
    """A path's waypoints are unusable (wrong shape, non-finite values, no points)."""


class Pose(NamedTuple):
    """A planar pose in `map`: x, y in m, yaw in rad."""

    x: float
    y: float
    yaw: float


class Twist(NamedTuple):
    """A body-frame velocity: vx forward and vy left in m/s, wz CCW in rad/s."""

    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0

    @property
    def is_zero(self) -> bool:
        return self.vx == 0.0 and self.vy == 0.0 and self.wz == 0.0

    def scaled(self, k: float) -> Twist:
        return Twist(self.vx * k, self.vy * k, self.wz * k)


ZERO = Twist()


def wrap_angle(a: float) -> float:
    """`a` wrapped to (-pi, pi] (rad)."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


def map_to_body(vx_map: float, vy_map: float, yaw: float) -> tuple[float, float]:
    """A map-frame velocity expressed in the body frame of a robot at heading `yaw`."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * vx_map + s * vy_map, -s * vx_map + c * vy_map


def body_to_map(vx: float, vy: float, yaw: float) -> tuple[float, float]:
    """A body-frame velocity expressed in `map` for a robot at heading `yaw`."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * vx - s * vy, s * vx + c * vy


def integrate_twist(pose: Pose, twist: Twist, t_s: npt.ArrayLike) -> FloatArray:
    """Poses (K, 3) reached after holding `twist` for each time in `t_s` (s), exactly.

    Holding a constant body twist is a rigid motion with constant rate: the translation is the
    body velocity rotated by the heading swept so far, integrated in closed form.
    """
    t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
    dth = twist.wz * t
    small = np.abs(dth) < 1e-9
    # sin(dth)/wz and (1 - cos(dth))/wz, with their t -> 0 limits where the arc is straight.
    safe_w = twist.wz if twist.wz != 0.0 else 1.0
    a = np.where(small, t, np.sin(dth) / safe_w)
    b = np.where(small, 0.5 * twist.wz * t * t, (1.0 - np.cos(dth)) / safe_w)
    dx_body = a * twist.vx - b * twist.vy
    dy_body = b * twist.vx + a * twist.vy
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    out = np.empty((t.size, 3))
    out[:, 0] = pose.x + c * dx_body - s * dy_body
    out[:, 1] = pose.y + s * dx_body + c * dy_body
    out[:, 2] = pose.yaw + dth
    return out


class Projection(NamedTuple):
    """The closest point of a polyline to a query point."""

    s_m: float  # arc length of the closest point from the path's start, m
    x: float  # closest point, map frame, m
    y: float
    segment: int  # index of the segment holding the closest point
    cross_track_m: float  # signed distance to the path, left of the direction of travel positive
    heading_rad: float  # direction of that segment


class Polyline:
    """A path as a polyline with arc lengths; consecutive duplicate waypoints are merged."""

    def __init__(self, waypoints: npt.ArrayLike) -> None:
        pts = np.asarray(waypoints, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] == 0:
            raise PathError(f"waypoints must have shape (N>=1, 2), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise PathError("waypoints hold NaN or inf")
        keep = np.ones(len(pts), dtype=bool)
        keep[1:] = np.hypot(*(pts[1:] - pts[:-1]).T) > 1e-9
        self.points: FloatArray = pts[keep]
        self.waypoint_index: npt.NDArray[np.intp] = np.cumsum(keep) - 1  # original -> merged
        d = np.diff(self.points, axis=0)
        self.seg_len: FloatArray = np.hypot(d[:, 0], d[:, 1])
        self.seg_dir: FloatArray = (
            d / self.seg_len[:, None] if len(d) else np.zeros((0, 2), dtype=np.float64)
        )
        self.seg_heading: FloatArray = np.arctan2(d[:, 1], d[:, 0])
        self.s_at: FloatArray = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.length_m = float(self.s_at[-1])

    @property
    def n_points(self) -> int:
        return len(self.points)

    @property
    def end(self) -> tuple[float, float]:
        return float(self.points[-1, 0]), float(self.points[-1, 1])

    def point_at(self, s_m: float) -> tuple[float, float]:
        """The point at arc length `s_m` (clamped to the path)."""
        if self.n_points == 1:
            return self.end
        s = min(max(s_m, 0.0), self.length_m)
        i = int(np.clip(np.searchsorted(self.s_at, s, side="right") - 1, 0, len(self.seg_len) - 1))
        p = self.points[i] + self.seg_dir[i] * (s - self.s_at[i])
        return float(p[0]), float(p[1])

    def segment_at(self, s_m: float) -> int:
        if self.n_points == 1:
            return 0
        s = min(max(s_m, 0.0), self.length_m)
        return int(
            np.clip(np.searchsorted(self.s_at, s, side="right") - 1, 0, len(self.seg_len) - 1)
        )

    def project(
        self, x: float, y: float, s_hint_m: float | None = None, window_m: float = 2.0
    ) -> Projection:
        """The closest point to (x, y); with a hint, only segments within `window_m` of it.

        The window keeps the projection from jumping to another leg of a path that passes
        close to itself (a zig-zag or a U-turn), which would skip or repeat part of the path.
        """
        if self.n_points == 1:
            ex, ey = self.end
            return Projection(0.0, ex, ey, 0, 0.0, 0.0)
        lo, hi = 0, len(self.seg_len)
        if s_hint_m is not None:
            lo = int(np.searchsorted(self.s_at, s_hint_m - window_m, side="right")) - 1
            hi = int(np.searchsorted(self.s_at, s_hint_m + window_m, side="left")) + 1
            lo, hi = max(lo, 0), min(hi, len(self.seg_len))
        a = self.points[lo:hi]
        u = self.seg_dir[lo:hi]
        rel = np.array([x, y]) - a
        t = np.clip(np.einsum("ij,ij->i", rel, u), 0.0, self.seg_len[lo:hi])
        foot = a + u * t[:, None]
        dist = np.hypot(foot[:, 0] - x, foot[:, 1] - y)
        k = int(np.argmin(dist))
        i = lo + k
        fx, fy = float(foot[k, 0]), float(foot[k, 1])
        side = u[k, 0] * (y - fy) - u[k, 1] * (x - fx)
        cross = float(dist[k]) if side >= 0.0 else -float(dist[k])
        return Projection(float(self.s_at[i] + t[k]), fx, fy, i, cross, float(self.seg_heading[i]))
