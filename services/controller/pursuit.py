"""A holonomic regulated pursuit tracker: the default controller, as a pure core.

Digit walks sideways as well as forwards, so unlike a car-like pure pursuit this tracker does
not have to steer onto the path: it walks along the path's direction and sidesteps back onto
it, and turns the body independently to face the way it is walking.

- Speed profile (computed once per path): the path is sampled every `profile_step_m`, its
  direction is smoothed over `smoothing_window_m` (chord headings, so a polyline corner
  becomes a gentle turn), the curvature k gives a speed cap sqrt(a_lat / |k|) (Nav2 Regulated
  Pure Pursuit slows for curvature the same way), and a backward pass limits deceleration so
  the robot is already slow when it reaches a corner or the end of the path.
- Each step: project the robot onto the path (within a window around the last projection, so
  a zig-zag's neighbouring leg never captures it), take the smoothed direction a little ahead
  (`lead_time_s` of travel) as the walking direction at the profile speed, and add a lateral
  correction -k_lateral * cross_track along the left normal. The speed is also scaled down
  when the robot stands in high cost (near obstacles), like RPP's cost regulation.
- Heading: yaw rate = k_yaw * (direction `yaw_lead_m` ahead - yaw) + curvature feed-forward.
- End: within `approach_m` of the last waypoint the tracker steers straight at it with a
  speed proportional to the distance (never below `min_speed_mps`) and reports `at_end` inside
  `stop_radius_m`; then it turns in place to the goal heading if the goal has one.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
import numpy.typing as npt

from proto.messages import INSCRIBED_INFLATED_OBSTACLE, LETHAL_OBSTACLE
from proto.robot import DIGIT, RobotSpec
from services.controller.geometry import (
    FloatArray,
    Polyline,
    Pose,
    Projection,
    Twist,
    map_to_body,
    wrap_angle,
)
from services.controller.heading_pd import TrackerOutput


class PursuitConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Speeds, gains and look-aheads of the pursuit tracker."""

    max_speed_mps: float = 0.5  # cruise speed along the path, m/s
    min_speed_mps: float = 0.05  # never creep slower than this while following, m/s
    max_lateral_accel_mps2: float = 0.25  # curvature regulation: v <= sqrt(a / |k|)
    max_decel_mps2: float = 0.4  # the profile brakes before corners and the end, m/s^2
    smoothing_window_m: float = 0.3  # chord length that smooths the path's direction, m
    profile_step_m: float = 0.05  # sampling of the speed profile along the path, m
    lead_time_s: float = 0.25  # walking direction taken this far ahead in travel time, s
    k_lateral: float = 2.0  # lateral correction gain, 1/s
    max_lateral_mps: float = 0.25  # cap on the lateral correction speed, m/s
    k_yaw: float = 2.0  # heading gain, 1/s
    yaw_lead_m: float = 0.3  # the body faces the path direction this far ahead, m
    face_path: bool = True  # turn the body to face the walking direction
    approach_m: float = 0.15  # final approach: steer straight at the last waypoint inside this
    k_goal: float = 1.5  # final approach speed per metre of distance, 1/s
    stop_radius_m: float = 0.03  # the position phase ends inside this distance, m
    projection_window_m: float = 1.0  # search window around the last projection, m
    slow_cost: int = 128  # costs from here up to lethal scale the speed down linearly ...
    min_obstacle_scale: float = 0.4  # ... to this fraction at inscribed/lethal cost

    def __post_init__(self) -> None:
        for name in (
            "max_speed_mps",
            "min_speed_mps",
            "max_lateral_accel_mps2",
            "max_decel_mps2",
            "smoothing_window_m",
            "profile_step_m",
            "stop_radius_m",
            "projection_window_m",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"pursuit.{name} must be positive, got {getattr(self, name)}")
        if self.min_speed_mps > self.max_speed_mps:
            raise ValueError("pursuit.min_speed_mps must not exceed pursuit.max_speed_mps")
        if not 0.0 < self.min_obstacle_scale <= 1.0:
            raise ValueError("pursuit.min_obstacle_scale must be in (0, 1]")


class SpeedProfile:
    """Smoothed heading, curvature and speed cap sampled along a polyline."""

    def __init__(self, path: Polyline, cfg: PursuitConfig) -> None:
        n = max(2, math.ceil(path.length_m / cfg.profile_step_m) + 1)
        self.s: FloatArray = np.linspace(0.0, path.length_m, n)
        half = 0.5 * cfg.smoothing_window_m
        a = np.array([path.point_at(si - half) for si in self.s])
        b = np.array([path.point_at(si + half) for si in self.s])
        d = b - a
        heading = np.arctan2(d[:, 1], d[:, 0])
        self.heading: FloatArray = np.unwrap(heading)
        ds = max(float(self.s[1] - self.s[0]), 1e-9)
        self.curvature: FloatArray = np.gradient(self.heading, ds)
        v = np.sqrt(cfg.max_lateral_accel_mps2 / np.maximum(np.abs(self.curvature), 1e-9))
        v = np.minimum(v, cfg.max_speed_mps)
        v[-1] = 0.0
        two_a_ds = 2.0 * cfg.max_decel_mps2 * ds
        for i in range(n - 2, -1, -1):  # brake ahead of corners and of the end
            v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + two_a_ds))
        self.speed: FloatArray = v

    def heading_at(self, s_m: float) -> float:
        return float(np.interp(s_m, self.s, self.heading))

    def curvature_at(self, s_m: float) -> float:
        return float(np.interp(s_m, self.s, self.curvature))

    def speed_at(self, s_m: float) -> float:
        return float(np.interp(s_m, self.s, self.speed))


def obstacle_scale(cost: int | None, cfg: PursuitConfig) -> float:
    """Speed factor for the cost under the robot: 1 in free space, less near obstacles."""
    if cost is None or cost < cfg.slow_cost or cost > LETHAL_OBSTACLE:  # None/255: no slow-down
        return 1.0
    top = INSCRIBED_INFLATED_OBSTACLE
    frac = min(1.0, (cost - cfg.slow_cost) / max(1, top - cfg.slow_cost))
    return 1.0 - frac * (1.0 - cfg.min_obstacle_scale)


class Pursuit:
    """The pursuit tracker following one path."""

    name = "pursuit"

    def __init__(self, cfg: PursuitConfig, robot: RobotSpec = DIGIT) -> None:
        self.cfg = cfg
        self.max_wz_radps = robot.max_wz_radps  # the yaw rate asked for stays within the robot's
        self._path: Polyline | None = None
        self._profile: SpeedProfile | None = None
        self._goal_yaw: float | None = None
        self._s = 0.0
        self._started = False
        self.last_projection: Projection | None = None

    def reset(self, waypoints: npt.ArrayLike, goal_yaw_rad: float | None = None) -> None:
        self._path = Polyline(waypoints)
        self._profile = SpeedProfile(self._path, self.cfg) if self._path.n_points > 1 else None
        self._goal_yaw = goal_yaw_rad
        self._s = 0.0
        self.last_projection = None
        self._started = False

    @property
    def path(self) -> Polyline | None:
        return self._path

    def set_goal_yaw(self, goal_yaw_rad: float | None) -> None:
        """Change the final heading (None = any) without restarting the path."""
        self._goal_yaw = goal_yaw_rad

    def step(self, pose: Pose, stamp_ns: int, cost_here: int | None = None) -> TrackerOutput:
        """One control step (`stamp_ns` unused: this law needs no derivative)."""
        path, prof, cfg = self._path, self._profile, self.cfg
        if path is None:
            return TrackerOutput(Twist(), 0, 0.0, True)
        proj = path.project(
            pose.x, pose.y, self._s if self._started else None, cfg.projection_window_m
        )
        self._started = True
        self._s = proj.s_m
        self.last_projection = proj
        index = int(min(path.n_points - 1, proj.segment + 1))
        original_index = int(np.searchsorted(path.waypoint_index, index))
        ex, ey = path.end
        dist_end = math.hypot(ex - pose.x, ey - pose.y)
        path_heading = prof.heading_at(proj.s_m) if prof is not None else pose.yaw
        heading_error = wrap_angle(path_heading - pose.yaw)
        if dist_end <= cfg.stop_radius_m:
            if self._goal_yaw is None:
                return TrackerOutput(Twist(), original_index, heading_error, True)
            e = wrap_angle(self._goal_yaw - pose.yaw)
            wz = float(np.clip(cfg.k_yaw * e, -self.max_wz_radps, self.max_wz_radps))
            return TrackerOutput(Twist(0.0, 0.0, wz), original_index, e, True)
        scale = obstacle_scale(cost_here, cfg)
        if prof is None or path.length_m - proj.s_m <= cfg.approach_m:
            # Final approach: straight at the last waypoint, slowing in proportion.
            cap = prof.speed_at(proj.s_m) if prof is not None else cfg.max_speed_mps
            speed = min(max(cap, cfg.min_speed_mps), max(cfg.min_speed_mps, cfg.k_goal * dist_end))
            speed *= scale
            vx_map = speed * (ex - pose.x) / dist_end
            vy_map = speed * (ey - pose.y) / dist_end
            face = prof.heading_at(path.length_m) if prof is not None else pose.yaw
            wz = cfg.k_yaw * wrap_angle(face - pose.yaw) if cfg.face_path else 0.0
        else:
            lead_m = cfg.lead_time_s * cfg.max_speed_mps
            speed = min(prof.speed_at(proj.s_m), prof.speed_at(proj.s_m + lead_m))
            speed = max(speed, cfg.min_speed_mps) * scale
            direction = prof.heading_at(proj.s_m + cfg.lead_time_s * speed)
            v_n = float(
                np.clip(
                    -cfg.k_lateral * proj.cross_track_m, -cfg.max_lateral_mps, cfg.max_lateral_mps
                )
            )
            v_t = math.sqrt(max(speed * speed - v_n * v_n, 0.0)) if abs(v_n) < speed else 0.0
            v_t = max(v_t, 0.5 * cfg.min_speed_mps)  # keep moving along while correcting
            c, s = math.cos(direction), math.sin(direction)
            vx_map = v_t * c - v_n * s
            vy_map = v_t * s + v_n * c
            if cfg.face_path:
                face = prof.heading_at(proj.s_m + cfg.yaw_lead_m)
                wz = cfg.k_yaw * wrap_angle(face - pose.yaw) + v_t * prof.curvature_at(proj.s_m)
            else:
                wz = 0.0
        wz = float(np.clip(wz, -self.max_wz_radps, self.max_wz_radps))
        vx, vy = map_to_body(vx_map, vy_map, pose.yaw)
        return TrackerOutput(Twist(vx, vy, wz), original_index, heading_error, False)
