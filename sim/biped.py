"""A reduced-order biped: the pelvis rides an angular-momentum inverted pendulum over footsteps.

Pure (floats in, floats out; no MuJoCo): `sim.core` poses the robot's MuJoCo bodies from it.
The model, as published:

- **Linear inverted pendulum** (Kajita, Kanehiro, Kaneko, Yokoi and Hirukawa, "The 3D Linear
  Inverted Pendulum Mode: A simple modeling for a biped walking pattern generation", IEEE/RSJ
  IROS 2001, pp. 239-246): the centre of mass (CoM, the pelvis) moves at a constant height H
  over a point contact p, so each horizontal axis obeys x'' = w^2 (x - p), w = sqrt(g / H).
- **ALIP**, the same pendulum written with the angular momentum L about the contact point as
  the state instead of the CoM velocity (Gong and Grizzle, "Zero Dynamics, Pendulum Models, and
  Angular Momentum in Feedforward and Feedback Control of Bipedal Locomotion", ASME J. Dynamic
  Systems, Measurement, and Control 144(12), 2022; and "One-Step-Ahead Prediction of Angular
  Momentum about the Contact Point for Control of Bipedal Locomotion: Validation in a
  LIP-inspired Controller", IEEE ICRA 2021 -- the controller used on Cassie and Digit):

      d/dt [x_c, L] = [L / (m H), m g x_c],     x_c = CoM - contact (m), L (kg m^2 / s)

  whose flow over a time t is the matrix A(t) = [[cosh wt, sinh wt / (m H w)],
  [m H w sinh wt, cosh wt]]. For a point mass at constant height L = m H v, and L is
  continuous through an instantaneous touchdown (the new contact point does not change it),
  which is what makes L the better variable to plan with.
- **One-step-ahead foot placement** (Gong and Grizzle): during a step, predict L at its end,
  L^- = [A(T - t) (x_c, L)]_2; choose the next foot so that L at the end of the *next* step is
  the desired L_des of the commanded gait:  x_c^+ = (L_des - cosh(wT) L^-) / (m H w sinh(wT)),
  p_next = CoM^- - x_c^+. Periodic gaits give L_des in closed form: sagittal
  m H w (v T / 2) coth(wT / 2) for an average speed v, frontal the same for the sideways speed
  plus the sway -/+ m H w (W / 2) tanh(wT / 2) of a step width W (the sign by the next stance
  foot). The placement is clipped to the step-length, step-width (feet never cross) and
  turn-per-step limits, so large changes take several steps.
- **Capture point** (Pratt, Carff, Drakunov and Goswami, "Capture Point: A Step toward Humanoid
  Push Recovery", IEEE-RAS Humanoids 2006): xi = CoM + v / w, the point to step on to come to
  rest. Standing (both feet down) the centre of pressure may lie anywhere in the support
  polygon; a capture-point regulator (p = xi + (k / w)(xi - target), clipped to the polygon)
  brings the CoM to rest between the feet. A walker is captured at a touchdown when its
  capture point lies in the polygon of both feet: it then stands. It cannot stop dead:
  `stop_prediction` rolls the step-to-step map forward under a zero command and gives where
  it comes to rest and the farthest the CoM gets on the way.

Gait: single-support steps of `step_period_s` (the robot's stepping limits,
`RobotSpec.stepping`, like every step limit here) with instantaneous double support; gait
initiation from standing shifts the centre of pressure onto the first swing foot (heel, when
walking forward) until the CoM is on the sway orbit, then lifts it. The swing foot follows a
raised-cosine arc to its (continuously re-planned) landing point with an apex of
`swing_apex_m`. Sway, the one-step response delay and the stopping distance all come out of
these dynamics; nothing is added.

Frames: `map` (x east, y north, yaw CCW). Commands are body-frame (vx forward, vy left, wz).
Time advances in ticks of a fixed `dt_s`; a step is a whole number of ticks, so runs repeat
to the bit.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, NamedTuple

import msgspec

from proto.robot import DIGIT, RobotSpec

Side = Literal["left", "right"]
Mode = Literal["standing", "starting", "walking"]
Pos = Annotated[float, msgspec.Meta(gt=0.0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]


class BipedConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Digit-like pendulum and controller parameters (SI units); the body's mass, soles,
    acceleration limits and stepping limits (step period, lengths, widths, turn per step, swing
    apex: `RobotSpec.stepping`) are the robot's (`proto.robot.RobotSpec`, given to `Biped`)."""

    com_height_m: Pos = 0.95  # pelvis / CoM height H, constant
    gravity_mps2: Pos = 9.81
    # Turning at speed needs the feet placed outwards to lean into the turn, which the step
    # widths bound: the yaw rate is held to |v| |wz| <= this (a centripetal acceleration).
    turn_accel_max_mps2: Pos = 0.35
    side_speed_max_mps: Pos = 0.25  # side-stepping: the narrow step stays above the min width
    stand_gain_per_s: Pos = 4.0  # capture-point regulator while standing
    stand_margin_m: NonNeg = 0.01  # captured only with the capture point this far inside
    capture_margin_m: NonNeg = 0.015  # a foot lands at least this far outside the capture point


class Footstep(NamedTuple):
    """A touchdown: where a sole landed (map frame)."""

    side: Side
    x: float  # m, sole centre
    y: float  # m
    yaw: float  # rad
    time_s: float  # model time of the touchdown


class FootPose(NamedTuple):
    x: float  # m, sole centre on the ground (map frame)
    y: float
    z: float  # m, sole bottom above the floor (0 when planted)
    yaw: float  # rad


class StopPrediction(NamedTuple):
    """Where a zero command brings the walker to rest, from now."""

    rest_x: float  # m, CoM at rest (map frame)
    rest_y: float
    distance_m: float  # farthest planar distance the CoM gets from where it is now
    steps: int  # touchdowns before it stands
    time_s: float  # until the capture point is in the support polygon (standing begins)


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


class Biped:
    """The walker's state and its update; see the module docstring."""

    def __init__(
        self,
        config: BipedConfig,
        dt_s: float,
        x: float = 0.0,
        y: float = 0.0,
        yaw: float = 0.0,
        robot: RobotSpec = DIGIT,
    ) -> None:
        c = self.config = config
        self.robot = robot
        period = robot.stepping.step_period_s
        self.dt = dt_s
        self.n_step = round(period / dt_s)
        if self.n_step < 2 or abs(self.n_step * dt_s - period) > 1e-9:
            raise ValueError(
                f"step_period_s={period} must be a whole number (>= 2) of {dt_s} s ticks"
            )
        self.T = self.n_step * dt_s
        self.H = c.com_height_m
        self.w = math.sqrt(c.gravity_mps2 / c.com_height_m)
        self.mHw = robot.mass_kg * c.com_height_m * self.w
        w = self.w
        self._ch_dt, self._sh_dt = math.cosh(w * dt_s), math.sinh(w * dt_s)
        self._chT, self._shT = math.cosh(w * self.T), math.sinh(w * self.T)
        self._expT = math.exp(w * self.T)
        self._coth_half = 1.0 / math.tanh(w * self.T / 2)
        self._tanh_half = math.tanh(w * self.T / 2)
        # Gait initiation from rest midway between the feet: the centre of pressure on the
        # first swing foot for t1 pushes the CoM towards the stance foot until it lies on the
        # in-place sway orbit (turning point (W/2) / cosh(wT/2) from the stance foot); solving
        # the orbit's invariant r^2 - (r'/w)^2 = d^2 gives cosh(w t1) = 1 + tanh^2(wT/2) / 4,
        # independent of W. The first step then starts at the orbit's phase t0, so it is short.
        big_c = 1 + self._tanh_half**2 / 4
        t1 = math.acosh(big_c) / w
        t0 = self.T / 2 - math.acosh((2 - big_c) * math.cosh(w * self.T / 2)) / w
        self.n_start = max(1, round(t1 / dt_s))
        self.k_first = min(self.n_step - 1, max(0, round(t0 / dt_s)))
        self.footsteps: list[Footstep] = []
        self.place(x, y, yaw)

    # ------------------------------------------------------------------ state
    def place(self, x: float, y: float, yaw: float) -> None:
        """Standing at rest at (x, y, yaw), feet side by side at the nominal width."""
        self.cx, self.cy = float(x), float(y)
        self.vx = self.vy = 0.0
        self.yaw = float(yaw)
        self.wz = 0.0
        self.sp = (0.0, 0.0, 0.0)  # ramped body-frame setpoint (vx, vy, wz)
        self.mode: Mode = "standing"
        s, co = math.sin(yaw), math.cos(yaw)
        h = self.robot.stepping.step_width_m / 2
        self.feet: dict[Side, FootPose] = {
            "left": FootPose(x - s * h, y + co * h, 0.0, yaw),
            "right": FootPose(x + s * h, y - co * h, 0.0, yaw),
        }
        self.stance: Side = "right"
        self.k = 0  # ticks into the current phase
        self.ticks = 0
        self.px, self.py = self.cx, self.cy  # centre of pressure (contact point)
        self._liftoff = self.feet["left"]
        self.target = self.feet["left"]  # swing foot's planned landing

    @property
    def swing(self) -> Side:
        return "left" if self.stance == "right" else "right"

    @property
    def time_s(self) -> float:
        return self.ticks * self.dt

    def capture_point(self) -> tuple[float, float]:
        """Instantaneous capture point xi = CoM + v / w (map frame, m)."""
        return self.cx + self.vx / self.w, self.cy + self.vy / self.w

    def body_velocity(self) -> tuple[float, float]:
        """CoM velocity in the body frame (m/s, forward and left)."""
        co, s = math.cos(self.yaw), math.sin(self.yaw)
        return co * self.vx + s * self.vy, -s * self.vx + co * self.vy

    def shift(self, dx: float, dy: float) -> None:
        """Move the whole robot (CoM, feet, contact) by (dx, dy) m: an obstacle pushing it."""
        self.cx += dx
        self.cy += dy
        self.px += dx
        self.py += dy
        for side, f in self.feet.items():
            self.feet[side] = f._replace(x=f.x + dx, y=f.y + dy)
        a, t = self._liftoff, self.target
        self._liftoff = a._replace(x=a.x + dx, y=a.y + dy)
        self.target = t._replace(x=t.x + dx, y=t.y + dy)

    # ------------------------------------------------------------------ the ALIP step map
    def _flow(self, x: float, L: float, ch: float, sh: float) -> tuple[float, float]:
        """ALIP flow A(t) applied to one axis (x_c in m, L in kg m^2/s)."""
        return ch * x + sh * L / self.mHw, self.mHw * sh * x + ch * L

    def desired_momentum(
        self, vx: float, vy: float, next_stance: Side, yaw: float
    ) -> tuple[float, float]:
        """L_des (map frame, per axis: the momentum that drives x and y) at the end of a step
        on `next_stance`, for the periodic gait of body-frame speed (vx, vy) heading `yaw`."""
        lx = self.mHw * (vx * self.T / 2) * self._coth_half
        sway = self.mHw * (self.robot.stepping.step_width_m / 2) * self._tanh_half
        # At the end of a left stance the CoM swings right (towards the next, right, foot).
        ly = self.mHw * (vy * self.T / 2) * self._coth_half + (
            -sway if next_stance == "left" else sway
        )
        co, s = math.cos(yaw), math.sin(yaw)
        return co * lx - s * ly, s * lx + co * ly

    def plan_footstep(
        self,
        cx: float,
        cy: float,
        vx: float,
        vy: float,
        px: float,
        py: float,
        remaining_s: float,
        setpoint: tuple[float, float, float],
        yaw_td: float,
        swing: Side,
    ) -> FootPose:
        """One-step-ahead placement of the `swing` foot for a stance contact at (px, py), the
        CoM at (cx, cy) moving at (vx, vy), `remaining_s` before touchdown, landing at heading
        `yaw_td`, for the body-frame `setpoint` (vx, vy) of the next step."""
        c, st = self.config, self.robot.stepping
        w = self.w
        ch, sh = math.cosh(w * remaining_s), math.sinh(w * remaining_s)
        # Predicted state at the end of this step (L = m H v for a point mass).
        xe, Lx = self._flow(cx - px, self.mHw / w * vx, ch, sh)
        ye, Ly = self._flow(cy - py, self.mHw / w * vy, ch, sh)
        # L_des is the momentum at the end of the *next* step: in the heading of that time.
        lxd, lyd = self.desired_momentum(
            setpoint[0], setpoint[1], swing, yaw_td + setpoint[2] * self.T
        )
        xp = (lxd - self._chT * Lx) / (self.mHw * self._shT)
        yp = (lyd - self._chT * Ly) / (self.mHw * self._shT)
        fx, fy = px + xe - xp, py + ye - yp  # p_next = CoM^- - x_c^+
        # Reach and width limits in the landing heading's frame (the feet never cross).
        co, s = math.cos(yaw_td), math.sin(yaw_td)
        dx, dy = fx - px, fy - py
        fwd = _clip(co * dx + s * dy, -st.step_length_back_m, st.step_length_max_m)
        lat = -s * dx + co * dy
        # Sideways the next foot cannot cross over to catch the CoM, so the placement keeps
        # the gait capturable one step ahead (a viability window, before the deadbeat aim):
        # land outside the capture point at touchdown xi^- (so the CoM falls back inwards
        # over this foot), but not so far that, grown by e^{wT} over the step, the capture
        # point leaves the next foot's reach.
        xi_x, xi_y = xe + Lx / self.mHw, ye + Ly / self.mHw  # xi - p = x_c + v / w
        lat_xi = -s * xi_x + co * xi_y
        m = c.capture_margin_m
        reach = max(st.step_width_max_m - m, 0.0) / self._expT
        if swing == "left":
            lat = _clip(lat, lat_xi + m, lat_xi + max(reach, m))
            lat = _clip(lat, st.step_width_min_m, st.step_width_max_m)
        else:
            lat = _clip(lat, lat_xi - max(reach, m), lat_xi - m)
            lat = _clip(lat, -st.step_width_max_m, -st.step_width_min_m)
        return FootPose(px + co * fwd - s * lat, py + s * fwd + co * lat, 0.0, yaw_td)

    def support_box(self) -> tuple[float, float, float, float, float]:
        """The standing support region: centre x, y, heading, forward and lateral half sizes
        (m): a rectangle inside the convex hull of both soles."""
        lf, rf = self.feet["left"], self.feet["right"]
        mx, my = (lf.x + rf.x) / 2, (lf.y + rf.y) / 2
        h = math.atan2(math.sin(lf.yaw) + math.sin(rf.yaw), math.cos(lf.yaw) + math.cos(rf.yaw))
        co, s = math.cos(h), math.sin(h)
        dx, dy = lf.x - rf.x, lf.y - rf.y
        dfwd, dlat = co * dx + s * dy, -s * dx + co * dy
        env = self.robot.envelope
        half_f = max(0.0, env.sole_length_m / 2 - abs(dfwd) / 2)
        half_l = abs(dlat) / 2 + env.sole_width_m / 2
        return mx, my, h, half_f, half_l

    def _in_support(self, x: float, y: float, margin: float) -> bool:
        mx, my, h, hf, hl = self.support_box()
        co, s = math.cos(h), math.sin(h)
        f, lat = co * (x - mx) + s * (y - my), -s * (x - mx) + co * (y - my)
        return abs(f) <= hf - margin and abs(lat) <= hl - margin

    # ------------------------------------------------------------------ update
    def step(self, cmd: tuple[float, float, float], capture: bool = False) -> Footstep | None:
        """Advance one tick under the body-frame command (vx, vy, wz), already within the
        robot's limits. `capture`: stop as fast as the dynamics allow (the watchdog's stop:
        the setpoint drops to zero at once instead of ramping). Returns a touchdown, if any."""
        c, dt = self.config, self.dt
        self.ticks += 1
        if capture:
            self.sp = (0.0, 0.0, 0.0)
        else:
            r = self.robot
            dv, dw = r.max_accel_mps2 * dt, r.max_yaw_accel_radps2 * dt
            sx, sy, sw = self.sp
            speed = math.hypot(sx, sy)
            turn = r.stepping.turn_per_step_max_rad
            wz_cap = min(turn / self.T, c.turn_accel_max_mps2 / max(speed, 1e-9))
            tw = _clip(cmd[2], -wz_cap, wz_cap)
            self.sp = (
                sx + _clip(cmd[0] - sx, -dv, dv),
                sy
                + _clip(_clip(cmd[1], -c.side_speed_max_mps, c.side_speed_max_mps) - sy, -dv, dv),
                sw + _clip(tw - sw, -dw, dw),
            )
        moving = abs(self.sp[0]) + abs(self.sp[1]) > 1e-6 or abs(self.sp[2]) > 1e-6
        if self.mode == "standing":
            # Gait initiation assumes the CoM at rest between the feet: a walker that has just
            # caught itself settles first.
            if moving and self._settled():
                self._start()
            else:
                self._stand()
                return None
        if self.mode == "starting":
            self._pendulum(self.px, self.py)
            self.k += 1
            if self.k >= self.n_start:
                self.mode, self.k = "walking", self.k_first
                self.px, self.py = self.feet[self.stance].x, self.feet[self.stance].y
                self._liftoff = self.feet[self.swing]
            return None
        # Walking: single support on the stance foot.
        self.wz = self.sp[2]
        self.yaw = _wrap(self.yaw + self.wz * dt)
        self._pendulum(self.px, self.py)
        self.k += 1
        remaining = (self.n_step - self.k) * dt
        self.target = self.plan_footstep(
            self.cx,
            self.cy,
            self.vx,
            self.vy,
            self.px,
            self.py,
            remaining,
            self.sp,
            _wrap(self.yaw + self.wz * remaining),
            self.swing,
        )
        if self.k < self.n_step:
            return None
        return self._touchdown(moving)

    def _pendulum(self, px: float, py: float) -> None:
        """One tick of the pendulum about a fixed contact (closed form, exact)."""
        ch, sh, w = self._ch_dt, self._sh_dt, self.w
        x, y = self.cx - px, self.cy - py
        self.cx = px + ch * x + sh * self.vx / w
        self.vx = w * sh * x + ch * self.vx
        self.cy = py + ch * y + sh * self.vy / w
        self.vy = w * sh * y + ch * self.vy

    def _touchdown(self, moving: bool) -> Footstep:
        side = self.swing
        t = self.target
        self.feet[side] = t
        step = Footstep(side, t.x, t.y, t.yaw, self.time_s)
        self.footsteps.append(step)
        xi = self.capture_point()
        if not moving and self._in_support(*xi, self.config.stand_margin_m):
            self.mode, self.wz = "standing", 0.0
        else:
            self.stance, self.k = side, 0
            self.px, self.py = t.x, t.y
            self._liftoff = self.feet[self.swing]
        return step

    def _settled(self) -> bool:
        mx, my, *_ = self.support_box()
        xi_x, xi_y = self.capture_point()
        return math.hypot(xi_x - mx, xi_y - my) < 0.02 and math.hypot(self.vx, self.vy) < 0.05

    def _start(self) -> None:
        """Gait initiation: pick the first swing foot and put the centre of pressure on it."""
        vx, vy, wz = self.sp
        first: Side = "left" if (vy > 1e-6 or (abs(vy) <= 1e-6 and wz > 1e-6)) else "right"
        self.stance = "right" if first == "left" else "left"
        f = self.feet[first]
        half = self.robot.envelope.sole_length_m / 2
        heel = -half if vx > 1e-6 else half if vx < -1e-6 else 0.0
        self.px = f.x + math.cos(f.yaw) * heel
        self.py = f.y + math.sin(f.yaw) * heel
        self.mode, self.k = "starting", 0
        self.target = self.feet[first]
        self._liftoff = self.feet[first]

    def _stand(self) -> None:
        """Both feet down: the capture-point regulator with the centre of pressure clipped to
        the support rectangle; exactly at rest once the error is negligible."""
        mx, my, h, hf, hl = self.support_box()
        xi_x, xi_y = self.capture_point()
        ex, ey = xi_x - mx, xi_y - my
        if abs(ex) + abs(ey) < 5e-4 and abs(self.vx) + abs(self.vy) < 5e-4:
            self.cx, self.cy, self.vx, self.vy = mx, my, 0.0, 0.0
            self.px, self.py = mx, my
            return
        g = self.config.stand_gain_per_s / self.w
        px, py = xi_x + g * ex, xi_y + g * ey
        co, s = math.cos(h), math.sin(h)
        f = _clip(co * (px - mx) + s * (py - my), -hf, hf)
        lat = _clip(-s * (px - mx) + co * (py - my), -hl, hl)
        self.px, self.py = mx + co * f - s * lat, my + s * f + co * lat
        self._pendulum(self.px, self.py)

    # ------------------------------------------------------------------ outputs
    def swing_foot(self) -> FootPose:
        """The swing foot now: a raised-cosine arc from lift-off to the planned landing."""
        if self.mode != "walking":
            return self.feet[self.swing]
        phi = self.k / self.n_step
        a, b = self._liftoff, self.target
        s = (1 - math.cos(math.pi * phi)) / 2
        z = self.robot.stepping.swing_apex_m * (1 - math.cos(2 * math.pi * phi)) / 2
        dyaw = _wrap(b.yaw - a.yaw)
        return FootPose(a.x + (b.x - a.x) * s, a.y + (b.y - a.y) * s, z, a.yaw + dyaw * s)

    def foot_poses(self) -> dict[Side, FootPose]:
        """Both soles now (the stance foot planted, the swing foot on its arc)."""
        if self.mode != "walking":
            return dict(self.feet)
        out = dict(self.feet)
        out[self.swing] = self.swing_foot()
        return out

    def capture_rollout(self) -> tuple[Biped, float]:
        """A copy of the model stepped under a capture stop (zero setpoint at once, the same
        footstep controller) until it stands, and the farthest the CoM got on the way (m)."""
        c0x, c0y = self.cx, self.cy
        sim = Biped.__new__(Biped)
        sim.__dict__.update(self.__dict__)
        sim.feet = dict(self.feet)
        sim.footsteps = []
        far = 0.0
        zero = (0.0, 0.0, 0.0)
        budget = 40 * self.n_step  # ticks: a capture stop takes a few steps; this bounds it
        while budget > 0 and sim.mode != "standing":
            if sim.mode == "walking":
                # Under a capture stop the setpoint is zero and the heading fixed, and the
                # landing planned at the step's last tick depends only on the state then: the
                # ticks before it are the pendulum alone, the same arithmetic as `step`
                # without the plans it would overwrite.
                # The loop is `_pendulum` written out on locals: this runs at the walker
                # state's rate, and the test holds it to `step` bit for bit.
                sim.sp, sim.wz = zero, 0.0
                n = max(0, min(sim.n_step - 1 - sim.k, budget - 1))
                ch, sh, w = sim._ch_dt, sim._sh_dt, sim.w
                px, py, yaw = sim.px, sim.py, sim.yaw
                cx, cy, vx, vy = sim.cx, sim.cy, sim.vx, sim.vy
                for _ in range(n):
                    yaw = _wrap(yaw)
                    x, y = cx - px, cy - py
                    cx = px + ch * x + sh * vx / w
                    vx = w * sh * x + ch * vx
                    cy = py + ch * y + sh * vy / w
                    vy = w * sh * y + ch * vy
                    far = max(far, math.hypot(cx - c0x, cy - c0y))
                sim.cx, sim.cy, sim.vx, sim.vy, sim.yaw = cx, cy, vx, vy, yaw
                sim.k += n
                sim.ticks += n
                budget -= n
            sim.step(zero, capture=True)
            budget -= 1
            far = max(far, math.hypot(sim.cx - c0x, sim.cy - c0y))
        return sim, far

    def stop_prediction(self) -> StopPrediction:
        """Where a capture stop from now ends: `capture_rollout` to the moment the walker
        stands, then a bound on the way to rest (the pendulum in closed form tick by tick up
        to there): where the CoM comes to rest, the farthest it gets on the way, the
        touchdowns and the time until it stands."""
        c0x, c0y = self.cx, self.cy
        sim, far = self.capture_rollout()
        # Standing, the regulator brings the CoM to rest at the feet's midpoint: along each
        # axis of the support frame the capture point moves monotonically to it and the CoM
        # chases the capture point, so the CoM stays in the box spanned by where it stands
        # now, the capture point and the midpoint; the farthest corner bounds the way there.
        mx, my, h, _, _ = sim.support_box()
        xi_x, xi_y = sim.capture_point()
        co, s = math.cos(h), math.sin(h)

        def local(x: float, y: float) -> tuple[float, float]:
            return co * (x - mx) + s * (y - my), -s * (x - mx) + co * (y - my)

        pts = [local(sim.cx, sim.cy), local(xi_x, xi_y), (0.0, 0.0)]
        for f in (min(p[0] for p in pts), max(p[0] for p in pts)):
            for lat in (min(p[1] for p in pts), max(p[1] for p in pts)):
                x, y = mx + co * f - s * lat, my + s * f + co * lat
                far = max(far, math.hypot(x - c0x, y - c0y))
        return StopPrediction(mx, my, far, len(sim.footsteps), sim.time_s - self.time_s)
