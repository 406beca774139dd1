"""The collision monitor's pure core: scan points and a body-frame command in, a gated command out.

The last safety layer before the walker, from the raw points of the current scan rather than
the map (a person who steps in front of the robot is in the scan before the mapper has
integrated it). It follows Nav2's collision monitor (`nav2_collision_monitor`, Macenski et al.,
"The Marathon 2: A Navigation System", IROS 2020, describes the stack it belongs to), with its
three actions, made exact for footpath's circular footprint and a walker that cannot stop dead:

- **Path of a command.** A constant body twist (vx, vy, wz) moves the body's centre along a
  straight line (wz = 0) or a circular arc of radius ρ = |v| / |wz| about the instantaneous
  centre of rotation c = (-vy / wz, vx / wz) (in `base` at the check: x forward, y left). The
  footprint is a disc of the robot's `footprint_radius_m` R about the centre, so its heading
  does not matter: a turn in place sweeps nothing, and scaling the command (every component by
  the same factor) keeps the path and only slows the walk along it. That is why gating only
  ever scales the whole command: its direction, and the path, never change.
- **Stopping length.** L = max(d_stop, |v|² / (2 a_max)): the distance the walker says it
  needs to stop now (`WalkerState.stop_distance_m`: it finishes its step and takes the steps its
  capture point needs), and never less than the braking distance of the commanded speed at
  the robot's acceleration limit (`RobotSpec.max_accel_mps2`), for a command faster than the
  gait is now.
- **Stop zone** (Nav2's STOP polygon, here swept along the command): a point within
  R + `stop_margin_m` of the path's first L metres stops the robot (gated command zero), so
  the robot, once at rest, still keeps the margin.
- **Slowdown zone** (SLOWDOWN): a point within R + `slowdown_margin_m` of the same stretch
  scales the command by `slowdown_factor`.
- **Approach** (APPROACH): the time t_c until the footprint first touches any point at the
  command (exact: the root of a quadratic on a line, an arccosine on an arc). The command is
  scaled by k so that the robot at the gated speed k|v| can walk on for
  `time_before_collision_s` T_b and then stop within L(k|v|) before touching:
  s_c = |v| t_c >= k|v| T_b + max(d_stop, (k|v|)² / (2 a_max)), i.e. the time to collision at
  the gated command, t_c / k, is at least T_b plus the time its stop takes at that speed.
  Nav2's ratio is t_c / T_b, without the stop.

A zone only counts a point that the motion brings nearer (the least distance along the path
is below the distance now): a robot walks away from a person behind it, or out of a contact,
and a turn in place is always allowed (a robot touching a wall may still turn away from
it). The most restrictive action wins (least scale; on a tie stop, then approach, then
slowdown). Gating never increases a component's magnitude or changes its sign, and a zero
command stays zero.

Scans follow REP 117: a finite range in [range_min, range_max) is a return; NaN, -inf and
ranges below range_min are invalid, +inf and ranges at or beyond range_max are no return;
both are ignored and counted. `gate_latest` stops the robot while the scan or the walker's
state is missing or older than its limit, or while most of the scan's beams are invalid (a
monitor cannot vouch for a way it does not see).
The per-point geometry runs in one numba kernel (closed forms, no time stepping), so a check
over a full scan is a single pass over its points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final, Literal

import msgspec
import numba as nb
import numpy as np
import numpy.typing as npt

from proto.messages import LaserScan
from proto.robot import Mount, RobotSpec

FloatArray = npt.NDArray[np.float64]
Action = Literal["none", "slowdown", "approach", "stop"]

# Below this yaw rate (rad/s) the path is taken as straight: over 10 s at 1 m/s the arc then
# leaves the line by at most |v| wz t² / 2 = 5e-8 m, and the arc formulas lose precision as
# ρ grows without bound.
STRAIGHT_WZ_RADPS: Final = 1e-9
# Below this speed (m/s) the body does not translate: a nanometre a second touches nothing in
# any horizon, and the arc's radius ρ = |v| / |wz| would underflow.
MIN_SPEED_MPS: Final = 1e-9
TWO_PI: Final = 2.0 * math.pi


class MonitorConfigError(ValueError):
    """Monitor settings that cannot describe zones (a negative margin, a factor above one)."""


class MonitorConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The zones beyond the footprint R (`RobotSpec.footprint_radius_m`) and the inputs' ages
    (the `[monitor.zones]` table of the stack file).

    With L = max(d_stop, |v|² / (2 a_max)) the stopping length (see the module docstring):
    stop when a point the motion nears lies within R + stop_margin_m of the path's first L
    metres; slow to slowdown_factor · cmd within R + slowdown_margin_m of it; scale by
    k = min(1, (s_c - d_stop) / (|v| T_b), a_max (√(T_b² + 2 s_c / a_max) - T_b) / |v|) where
    s_c is the path length to the footprint's first contact and T_b = time_before_collision_s.
    """

    # Body clearance kept at rest: gait sway and lidar noise are a few centimetres each.
    stop_margin_m: float = 0.05
    # The slowdown band reaches a little past the planner's safety margin (the robot table's
    # `safety_margin_m`, from the centre), so the robot slows where it passes things closely.
    slowdown_margin_m: float = 0.15
    slowdown_factor: float = 0.5  # command scale in the slowdown zone, (0, 1]
    # Time the robot may walk on at the gated speed before it must begin to stop (Nav2's
    # `time_before_collision`).
    time_before_collision_s: float = 1.0
    # Inputs older than this (stack time from their stamps) cannot vouch for the way ahead, and
    # the command is stopped: three periods of the 10 Hz scan, five of the walker's state.
    max_scan_age_s: float = 0.3
    max_walker_age_s: float = 0.5
    # A scan with a larger share of invalid beams (NaN, -inf or nearer than range_min: REP 117
    # reads -inf as "too close to measure") is blind where it matters, and the command is
    # stopped; beams with no return (open space) do not count.
    max_invalid_fraction: float = 0.5

    def __post_init__(self) -> None:
        for name in ("stop_margin_m", "slowdown_margin_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise MonitorConfigError(f"monitor.{name} must be a number >= 0, got {v}")
        if self.slowdown_margin_m < self.stop_margin_m:
            raise MonitorConfigError(
                f"monitor.slowdown_margin_m={self.slowdown_margin_m} is below "
                f"monitor.stop_margin_m={self.stop_margin_m}: the slowdown zone holds the stop zone"
            )
        if not (math.isfinite(self.slowdown_factor) and 0.0 < self.slowdown_factor <= 1.0):
            raise MonitorConfigError(
                f"monitor.slowdown_factor must be in (0, 1], got {self.slowdown_factor}"
            )
        f = self.max_invalid_fraction
        if not (math.isfinite(f) and 0.0 < f <= 1.0):
            raise MonitorConfigError(f"monitor.max_invalid_fraction must be in (0, 1], got {f}")
        for name in ("time_before_collision_s", "max_scan_age_s", "max_walker_age_s"):
            t = getattr(self, name)
            if not (math.isfinite(t) and t > 0.0):
                raise MonitorConfigError(f"monitor.{name} must be positive, got {t}")


# ------------------------------------------------------------------------------ scans
@dataclass(frozen=True)
class ScanPoints:
    """A scan's returns as points in `base` (x forward, y left), float64 (N, 2), m."""

    points: FloatArray
    invalid: int  # NaN, -inf or below range_min: ignored
    no_return: int  # +inf or at / beyond range_max: nothing hit, ignored

    @property
    def invalid_fraction(self) -> float:
        """Share of the scan's beams that were invalid (0 for a scan without beams)."""
        beams = len(self.points) + self.invalid + self.no_return
        return self.invalid / beams if beams else 0.0


@nb.njit(cache=True)
def _beams_to_points(
    r: FloatArray,
    angle_min_rad: float,
    angle_increment_rad: float,
    range_min_m: float,
    range_max_m: float,
    mount_x: float,
    mount_y: float,
) -> tuple[FloatArray, int, int]:
    """(points of the returns, invalid count, no-return count), one pass over the beams."""
    n = r.shape[0]
    out = np.empty((n, 2), np.float64)
    k = 0
    invalid = 0
    no_return = 0
    for i in range(n):
        ri = r[i]
        if math.isnan(ri) or ri < range_min_m:  # NaN, -inf, too near to measure
            invalid += 1
        elif ri >= range_max_m:  # +inf or a max-range reading: nothing hit
            no_return += 1
        else:
            a = angle_min_rad + angle_increment_rad * i
            out[k, 0] = mount_x + ri * math.cos(a)
            out[k, 1] = mount_y + ri * math.sin(a)
            k += 1
    return out[:k], invalid, no_return


def ranges_to_points(
    ranges: npt.ArrayLike,
    angle_min_rad: float,
    angle_increment_rad: float,
    range_min_m: float,
    range_max_m: float,
    mount: Mount,
) -> ScanPoints:
    """Beam i (at `angle_min + i·increment` in the sensor frame, a level sensor facing along
    base x at the mount's x, y) to a point in `base`; REP 117 ranges as the module says."""
    r = np.ascontiguousarray(ranges, dtype=np.float64).reshape(-1)
    pts, invalid, no_return = _beams_to_points(
        r,
        float(angle_min_rad),
        float(angle_increment_rad),
        float(range_min_m),
        float(range_max_m),
        mount.x_m,
        mount.y_m,
    )
    return ScanPoints(pts, invalid=int(invalid), no_return=int(no_return))


def scan_points(scan: LaserScan, mount: Mount) -> ScanPoints:
    """A `LaserScan`'s returns in `base`; `mount` is the scanner's (`RobotSpec.mounts.lidar`)."""
    return ranges_to_points(
        scan.ranges.to_numpy((None,)),
        scan.angle_min_rad,
        scan.angle_increment_rad,
        scan.range_min_m,
        scan.range_max_m,
        mount,
    )


# ------------------------------------------------------------------------------ geometry
@nb.njit(cache=True)
def _zones(
    pts: FloatArray,
    vx: float,
    vy: float,
    wz: float,
    radius: float,
    length: float,
    stop_reach: float,
    slow_reach: float,
) -> tuple[bool, bool, float, int]:
    """One pass over the points: (a point the motion nears lies within `stop_reach` of the
    centre's path over its first `length` m, likewise within `slow_reach`, the least time until
    the centre comes within `radius` of a point (inf: never), index of the nearest point)."""
    n = pts.shape[0]
    speed = math.hypot(vx, vy)
    if speed < MIN_SPEED_MPS:
        speed = 0.0
    straight = abs(wz) < STRAIGHT_WZ_RADPS
    stop = False
    slow = False
    t_min = math.inf
    i_near = -1
    r_near = math.inf
    r2 = radius * radius
    if speed > 0.0 and straight:
        ux, uy = vx / speed, vy / speed
    else:
        ux, uy = 0.0, 0.0
    if speed > 0.0 and not straight:
        cx, cy = -vy / wz, vx / wz  # centre of rotation
        rho = speed / abs(wz)
        sgn = 1.0 if wz > 0.0 else -1.0
        theta_l = length / rho  # turn over the stopping length, rad
        th_c, th_s = math.cos(sgn * theta_l), math.sin(sgn * theta_l)
        # The centre after the stopping length: the start (-c) turned by ±theta_l about c.
        ex = cx + th_c * (-cx) - th_s * (-cy)
        ey = cy + th_s * (-cx) + th_c * (-cy)
    else:
        cx = cy = rho = sgn = theta_l = ex = ey = 0.0
    for i in range(n):
        qx, qy = pts[i, 0], pts[i, 1]
        q2 = qx * qx + qy * qy
        r0 = math.sqrt(q2)
        if r0 < r_near:
            r_near = r0
            i_near = i
        if speed == 0.0:
            continue  # a turn in place sweeps nothing
        qv = qx * vx + qy * vy  # > 0: the motion nears the point now
        if straight:
            a = qx * ux + qy * uy
            if a > 0.0:
                p = min(a, length)
                dmin = math.hypot(qx - p * ux, qy - p * uy)
            else:
                dmin = r0
            if q2 <= r2:
                t = 0.0 if qv > 0.0 else math.inf
            elif qv <= 0.0:
                t = math.inf
            else:
                disc = qv * qv - speed * speed * (q2 - r2)
                # The smaller root of |q - v t|² = R², in the form without cancellation.
                t = (q2 - r2) / (qv + math.sqrt(disc)) if disc >= 0.0 else math.inf
        else:
            bx, by = qx - cx, qy - cy
            rq = math.hypot(bx, by)
            # rq - rho without cancellation: rq² - rho² = |q|² - 2 q·c (the start lies on the arc).
            dr = (q2 - 2.0 * (qx * cx + qy * cy)) / (rq + rho)
            # Angle from the start to the point about c, in the direction of the turn, [0, 2π).
            ax, ay = -cx, -cy
            gam = sgn * math.atan2(ax * by - ay * bx, ax * bx + ay * by)
            if gam < 0.0:
                gam += TWO_PI
            if theta_l >= TWO_PI or gam <= theta_l:
                dmin = abs(dr)
            else:
                dmin = min(r0, math.hypot(qx - ex, qy - ey))
            if q2 <= r2 and qv > 0.0:
                t = 0.0
            elif dr * dr > r2 or rho * rq == 0.0:
                # The arc never comes within R, or the point is the centre of rotation, at a
                # fixed distance ρ <= R from the centre all the way round.
                t = math.inf
            else:
                # Contact band |θ - γ| <= α with 1 - cos α = (R² - (rq - ρ)²) / (2 ρ rq).
                s = (r2 - dr * dr) / (4.0 * rho * rq)
                if s >= 1.0:
                    t = math.inf  # within R all the way round: in contact, walking out
                else:
                    alpha = 2.0 * math.asin(math.sqrt(s))
                    e = gam - alpha
                    if e < 0.0:
                        e += TWO_PI
                    t = e / abs(wz)
        if dmin < r0:
            if dmin < stop_reach:
                stop = True
            if dmin < slow_reach:
                slow = True
        t_min = min(t_min, t)
    return stop, slow, t_min, i_near


# ------------------------------------------------------------------------------ the check
@dataclass(frozen=True)
class Check:
    """What the monitor did with one command."""

    vx: float  # gated command, m/s forward
    vy: float  # m/s left
    wz: float  # rad/s CCW
    action: Action
    scale: float  # gated = scale · command, in [0, 1]
    nearest_x: float  # the point nearest the centre, base m (NaN without points)
    nearest_y: float
    clearance_m: float  # its distance to the footprint (inf without points; < 0 inside it)
    time_to_collision_s: float  # until the footprint touches a point at the command (inf: never)
    stop_length_m: float  # L, the length of the zones along the path
    reason: str = ""  # why the inputs could not be checked (then a stop), else empty


def stop_length(speed_mps: float, stop_distance_m: float, spec: RobotSpec) -> float:
    """L = max(d_stop, v² / (2 a_max)), m (see the module docstring)."""
    return max(stop_distance_m, speed_mps * speed_mps / (2.0 * spec.max_accel_mps2))


def approach_scale(
    speed_mps: float, t_collision_s: float, stop_distance_m: float, spec: RobotSpec, t_b: float
) -> float:
    """The largest k in [0, 1] with s_c >= k|v| T_b + max(d_stop, (k|v|)² / (2 a_max))."""
    if speed_mps <= 0.0 or not math.isfinite(t_collision_s):
        return 1.0
    s_c = speed_mps * t_collision_s
    a = spec.max_accel_mps2
    k_walker = (s_c - stop_distance_m) / (speed_mps * t_b)
    k_braking = a * (math.sqrt(t_b * t_b + 2.0 * s_c / a) - t_b) / speed_mps
    return min(1.0, max(0.0, min(k_walker, k_braking)))


def check_command(
    points: npt.ArrayLike,
    vx: float,
    vy: float,
    wz: float,
    stop_distance_m: float,
    spec: RobotSpec,
    cfg: MonitorConfig,
) -> Check:
    """Gate the body-frame command (vx, vy, wz) against scan `points` (N, 2) in `base`, m, with
    the walker's stopping distance now `stop_distance_m` (m)."""
    for name, v in (("vx", vx), ("vy", vy), ("wz", wz), ("stop_distance_m", stop_distance_m)):
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v}")
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
    d_stop = max(0.0, stop_distance_m)
    speed = math.hypot(vx, vy)
    length = stop_length(speed, d_stop, spec)
    radius = spec.footprint_radius_m
    stop, slow, t_c, i_near = _zones(
        pts,
        vx,
        vy,
        wz,
        radius,
        length,
        radius + cfg.stop_margin_m,
        radius + cfg.slowdown_margin_m,
    )
    # Least scale wins; listed so that on a tie the stricter action is named.
    candidates: list[tuple[float, Action]] = [
        (0.0 if stop else 1.0, "stop"),
        (approach_scale(speed, t_c, d_stop, spec, cfg.time_before_collision_s), "approach"),
        (cfg.slowdown_factor if slow else 1.0, "slowdown"),
    ]
    scale, action = min(candidates, key=lambda c: c[0])  # min keeps the first of equals
    if scale >= 1.0:
        scale, action = 1.0, "none"
    if i_near >= 0:
        nx, ny = float(pts[i_near, 0]), float(pts[i_near, 1])
        clearance = math.hypot(nx, ny) - radius
    else:
        nx = ny = math.nan
        clearance = math.inf
    return Check(
        vx=vx * scale,
        vy=vy * scale,
        wz=wz * scale,
        action=action,
        scale=scale,
        nearest_x=nx,
        nearest_y=ny,
        clearance_m=clearance,
        time_to_collision_s=float(t_c),
        stop_length_m=length,
    )


def _age_reason(what: str, stamp_ns: int, now_ns: int, limit_s: float) -> str:
    """Why an input stamped `stamp_ns` is stale at `now_ns`, or "" when it is fresh."""
    age_s = (now_ns - stamp_ns) * 1e-9
    if age_s > limit_s:
        return f"{what} {age_s:.2f} s old"
    if age_s < -limit_s:
        return f"{what} stamped {-age_s:.2f} s ahead of the clock"
    return ""


def gate_latest(
    scan: ScanPoints | None,
    scan_stamp_ns: int,
    stop_distance_m: float | None,
    walker_stamp_ns: int,
    now_ns: int,
    vx: float,
    vy: float,
    wz: float,
    spec: RobotSpec,
    cfg: MonitorConfig,
) -> Check:
    """`check_command` on the latest scan's points and stopping distance, if they are fresh at
    `now_ns` (stack clock); a missing or stale input, or a scan with too many invalid beams,
    stops the robot, naming the reason. An input stamped further ahead of the clock than its
    limit is on another clock: its age is unknown, so it is stale too."""
    if scan is None:
        reason = "no scan yet"
    elif scan.invalid_fraction > cfg.max_invalid_fraction:
        reason = f"scan blind: {scan.invalid} of its beams invalid"
    elif stop_distance_m is None:
        reason = "no walker state yet"
    else:
        reason = _age_reason("scan", scan_stamp_ns, now_ns, cfg.max_scan_age_s) or _age_reason(
            "walker state", walker_stamp_ns, now_ns, cfg.max_walker_age_s
        )
    if reason or scan is None or stop_distance_m is None:
        return Check(
            vx=0.0,
            vy=0.0,
            wz=0.0,
            action="stop",
            scale=0.0,
            nearest_x=math.nan,
            nearest_y=math.nan,
            clearance_m=math.inf,
            time_to_collision_s=math.inf,
            stop_length_m=0.0,
            reason=reason,
        )
    return check_command(scan.points, vx, vy, wz, stop_distance_m, spec, cfg)


def warm_up() -> None:
    """Load (or compile) the kernels for every branch on tiny inputs, so that a node's first
    scan and command are not held up by numba (`services.warmup` calls it too once listed)."""
    mount = RobotSpec().mounts.lidar
    sp = ranges_to_points(np.array([1.0, math.nan, math.inf]), 0.0, 0.1, 0.1, 20.0, mount)
    for wz in (0.0, 0.5):
        check_command(sp.points, 0.5, 0.0, wz, 0.3, RobotSpec(), MonitorConfig())
