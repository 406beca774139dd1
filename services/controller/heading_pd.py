"""The thesis's PD heading controller (section 3.3, equations 3.1-3.6), as a pure core.

For the current waypoint (x_d, y_d) and the measured pose (x, y, theta):

    theta_d = atan2(y_d - y, x_d - x)                      (3.1)
    v_x^d   = v0 cos(theta_d)                              (3.2)
    v_y^d   = v0 sin(theta_d)                              (3.3)
    e_yaw   = theta_d - theta, wrapped to (-pi, pi]        (3.4)
    de_yaw  = (e_yaw - e_yaw_prev) / dt                    (3.5)
    omega_d = Kp e_yaw + Kd de_yaw                         (3.6)

The thesis treats the robot as a particle, so (3.2)-(3.3) are map-frame velocities: the robot
walks straight at the waypoint at speed v0 whatever its heading, while (3.6) turns the body to
face it. Footpath's command is body-frame (Digit's `action-move`), so the map-frame velocity is
rotated by -theta before it is sent; the command's speed and direction in the world are exactly
(3.2)-(3.3). dt comes from the pose stamps. The waypoint advances when the robot is within
`waypoint_radius_m` of it; at the last waypoint the controller stops inside `goal_radius_m`
(and, when the goal has a heading, turns in place to it with the same PD law).

Two small, documented deviations keep the literal equations well behaved: the difference in
(3.5) is wrapped too (the error itself is wrapped, so a crossing of +-pi would otherwise read as
a 2 pi jump), and on the first step of a path (no previous error) de_yaw is 0.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import msgspec
import numpy.typing as npt

from services.controller.geometry import Polyline, Pose, Twist, map_to_body, wrap_angle


class HeadingPDConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Gains and radii of the thesis controller."""

    v0_mps: float = 0.4  # constant walking speed v0 of (3.2)-(3.3), m/s
    kp: float = 1.5  # Kp of (3.6), 1/s
    kd: float = 0.05  # Kd of (3.6), dimensionless (rad/s per rad/s)
    waypoint_radius_m: float = 0.25  # switch to the next waypoint inside this distance
    goal_radius_m: float = 0.05  # stop at the last waypoint inside this distance
    reset_derivative_on_switch: bool = False  # thesis: no; True avoids the kick at a switch

    def __post_init__(self) -> None:
        for name in ("v0_mps", "waypoint_radius_m", "goal_radius_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"heading_pd.{name} must be positive, got {getattr(self, name)}")


class PDTerms(NamedTuple):
    """Every quantity of equations 3.1-3.6 for one step."""

    theta_d: float  # (3.1), rad
    vx_map: float  # (3.2), m/s, map frame
    vy_map: float  # (3.3), m/s, map frame
    e_yaw: float  # (3.4), rad
    e_yaw_dot: float  # (3.5), rad/s
    omega: float  # (3.6), rad/s
    vx_body: float  # (3.2)-(3.3) rotated into the body frame, m/s
    vy_body: float


def pd_terms(
    pose: Pose,
    target: tuple[float, float],
    v0_mps: float,
    kp: float,
    kd: float,
    e_prev: float | None,
    dt_s: float,
) -> PDTerms:
    """Equations 3.1-3.6 for one pose, one target waypoint and the previous yaw error."""
    theta_d = math.atan2(target[1] - pose.y, target[0] - pose.x)  # (3.1)
    vx_map = v0_mps * math.cos(theta_d)  # (3.2)
    vy_map = v0_mps * math.sin(theta_d)  # (3.3)
    e = wrap_angle(theta_d - pose.yaw)  # (3.4)
    e_dot = 0.0 if e_prev is None or dt_s <= 0.0 else wrap_angle(e - e_prev) / dt_s  # (3.5)
    omega = kp * e + kd * e_dot  # (3.6)
    vxb, vyb = map_to_body(vx_map, vy_map, pose.yaw)
    return PDTerms(theta_d, vx_map, vy_map, e, e_dot, omega, vxb, vyb)


class TrackerOutput(NamedTuple):
    """What a path tracker asks for on one step (before the safety gate)."""

    twist: Twist  # body frame
    waypoint_index: int  # index into the path's original waypoints
    heading_error_rad: float
    at_end: bool  # the position phase is over: at the end of the path (maybe still turning)


class HeadingPD:
    """The thesis controller, stepping from waypoint to waypoint along one path."""

    name = "heading_pd"

    def __init__(self, cfg: HeadingPDConfig) -> None:
        self.cfg = cfg
        self._path: Polyline | None = None
        self._goal_yaw: float | None = None
        self._index = 0
        self._e_prev: float | None = None
        self._e_dot = 0.0
        self._stamp_prev: int | None = None
        self.last_terms: PDTerms | None = None

    def reset(self, waypoints: npt.ArrayLike, goal_yaw_rad: float | None = None) -> None:
        """Start following a new path (the first waypoint is normally the robot's start)."""
        self._path = Polyline(waypoints)
        self._goal_yaw = goal_yaw_rad
        self._index = 0
        self._e_prev = None
        self._e_dot = 0.0
        self._stamp_prev = None
        self.last_terms = None

    @property
    def path(self) -> Polyline | None:
        return self._path

    def set_goal_yaw(self, goal_yaw_rad: float | None) -> None:
        """Change the final heading (None = any) without restarting the path."""
        self._goal_yaw = goal_yaw_rad

    def step(self, pose: Pose, stamp_ns: int) -> TrackerOutput:
        """One control step for the pose measured at `stamp_ns` (ns on the stack clock)."""
        path = self._path
        if path is None:
            return TrackerOutput(Twist(), 0, 0.0, True)
        cfg = self.cfg
        last = path.n_points - 1
        if self._stamp_prev is None and self._index == 0 and last > 0:
            # First step: waypoints behind the robot's place along the path are already passed
            # (a replanned path starts where the robot was when planning began).
            proj = path.project(pose.x, pose.y)
            past_start = proj.s_m > path.s_at[proj.segment] + 1e-6
            self._index = proj.segment + 1 if past_start else proj.segment
        switched = False
        while self._index < last and (
            math.hypot(path.points[self._index, 0] - pose.x, path.points[self._index, 1] - pose.y)
            < cfg.waypoint_radius_m
        ):
            self._index += 1
            switched = True
        if switched and cfg.reset_derivative_on_switch:
            self._e_prev = None
        target = (float(path.points[self._index, 0]), float(path.points[self._index, 1]))
        dist = math.hypot(target[0] - pose.x, target[1] - pose.y)
        original_index = int(
            min(len(path.waypoint_index) - 1, int(path.waypoint_index.searchsorted(self._index)))
        )
        if self._index == last and dist <= cfg.goal_radius_m:
            return self._final_turn(pose, stamp_ns, original_index)
        same_pose = self._stamp_prev is not None and stamp_ns == self._stamp_prev
        dt_s = 0.0 if self._stamp_prev is None else (stamp_ns - self._stamp_prev) * 1e-9
        terms = pd_terms(pose, target, cfg.v0_mps, cfg.kp, cfg.kd, self._e_prev, dt_s)
        if same_pose:  # no new measurement since the last step: keep the last derivative
            terms = terms._replace(
                e_yaw_dot=self._e_dot, omega=cfg.kp * terms.e_yaw + cfg.kd * self._e_dot
            )
        else:
            self._e_prev, self._e_dot, self._stamp_prev = terms.e_yaw, terms.e_yaw_dot, stamp_ns
        self.last_terms = terms
        return TrackerOutput(
            Twist(terms.vx_body, terms.vy_body, terms.omega), original_index, terms.e_yaw, False
        )

    def _final_turn(self, pose: Pose, stamp_ns: int, index: int) -> TrackerOutput:
        """At the last waypoint: stop, or turn in place to the goal heading with (3.4)-(3.6)."""
        if self._goal_yaw is None:
            return TrackerOutput(Twist(), index, 0.0, True)
        e = wrap_angle(self._goal_yaw - pose.yaw)
        dt_s = 0.0 if self._stamp_prev is None else (stamp_ns - self._stamp_prev) * 1e-9
        e_dot = 0.0 if self._e_prev is None or dt_s <= 0.0 else wrap_angle(e - self._e_prev) / dt_s
        if dt_s > 0.0 or self._stamp_prev is None:
            self._e_prev, self._e_dot, self._stamp_prev = e, e_dot, stamp_ns
        return TrackerOutput(Twist(0.0, 0.0, self.cfg.kp * e + self.cfg.kd * e_dot), index, e, True)
