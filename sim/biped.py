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
- **Footstep plans: the divergent component of motion** (Englsberger, Ott and Albu-Schäffer,
  "Three-Dimensional Bipedal Walking Control Based on Divergent Component of Motion", IEEE
  Transactions on Robotics 31(2), 2015; Englsberger, Ott, Roa, Albu-Schäffer and Hirzinger,
  "Bipedal walking control based on Capture Point dynamics", IEEE/RSJ IROS 2011). `follow`
  takes absolute soles (side, x, y, yaw) in walking order, as Digit's research controllers
  do, and every touchdown lands exactly on the next one. The DCM (the capture point)
  xi = c + v / w obeys xi' = w (xi - p). Reference: the centre of pressure at each stance
  sole's centre f_i for a whole step; the DCM at the last touchdown is the midpoint of the
  last two soles (captured: the walker stands), and backwards xi_eos[i-1] = f_i +
  exp(-wT) (xi_eos[i] - f_i); during the step on f_i, xi_ref(t) = f_i + exp(w (t - T))
  (xi_eos[i] - f_i). Feedback (the ankle strategy): p = f_i + (1 + k / w) (xi - xi_ref), so
  the error decays as exp(-k t), clipped to the stance sole (less `cop_margin_m`, in its
  frame). Held at the sole's edge d, the error obeys e' = w (e - d), so it is back to zero
  within a step only if |e| <= d (1 - exp(-wT)) along each sole axis: a larger error at a
  touchdown aborts the plan into the capture stop (`footstep_status`). Gait initiation from
  standing: a constant centre of pressure in the support rectangle takes xi to the first
  step's initial DCM (the shortest time from half a step for which it stays inside), then
  single support on the foot that does not take the first step. The body turns at a constant
  rate over each step to the mean heading of the two soles at touchdown. The swing foot
  steps over: it rises vertically to `step_over_apex_m`, moves (position and yaw, linearly) only
  at the apex, and comes down vertically onto its sole, so away from its lift-off and landing
  footprints it is at the apex -- what the footstep planner checks the swept cells against.
  Walking by velocity, `follow` takes over from the swing under way, which turns to its new
  landing from where it is. A capture stop (or an obstacle pushing the robot off the plan)
  aborts the plan; a swing under way still lands on its planned sole, and the capture stop
  then runs until the walker stands.

Gait (velocity mode; footstep plans as above): single-support steps of `step_period_s` (the
robot's stepping limits, `RobotSpec.stepping`, like every step limit here) with instantaneous
double support; gait initiation from standing shifts the centre of pressure onto the first
swing foot (heel, when walking forward) until the CoM is on the sway orbit, then lifts it. The
swing foot follows a raised-cosine arc to its (continuously re-planned) landing point with an
apex of `swing_apex_m`. Sway, the one-step response delay and the stopping distance all come
out of these dynamics; nothing is added.

Frames: `map` (x east, y north, yaw CCW). Commands are body-frame (vx forward, vy left, wz).
Time advances in ticks of a fixed `dt_s`; a step is a whole number of ticks, so runs repeat
to the bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Annotated, Literal, NamedTuple

import msgspec

from proto.robot import DIGIT, RobotSpec

Side = Literal["left", "right"]
Mode = Literal["standing", "starting", "walking"]
FootstepStatus = Literal["none", "executing", "done", "aborted"]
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
    # Footstep plans: the DCM error decays as exp(-k t), k = this / step_period_s. Three per
    # step leaves exp(-3) of an error after one step; more buys little, since a large error
    # clips the centre of pressure to the sole's edge, the fastest recovery there is, and the
    # tick loop (error factor 1 - (exp(w dt) - 1) k / w per tick) stays far from unstable.
    dcm_gain_per_step: Pos = 3.0
    cop_margin_m: NonNeg = 0.01  # the planned centre of pressure stays this far inside a sole


class FootstepPlanError(ValueError):
    """A footstep plan `Biped.follow` refuses: malformed, or a step beyond the limits."""


# A plan taken up while walking is first walked this many steps on a copy: one the DCM
# feedback cannot hold from the motion now is refused, and the plan under way goes on.
FOLLOW_LOOKAHEAD_STEPS = 3


class PlannedStep(NamedTuple):
    """A sole of a footstep plan (map frame)."""

    side: Side
    x: float  # m, sole centre
    y: float  # m
    yaw: float  # rad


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


def _other(side: Side) -> Side:
    return "left" if side == "right" else "right"


def _smooth(u: float) -> float:
    """0 to 1 with zero slope at both ends, u in [0, 1]."""
    return (1 - math.cos(math.pi * u)) / 2


def _mean_heading(a: float, b: float) -> float:
    return math.atan2(math.sin(a) + math.sin(b), math.cos(a) + math.cos(b))


# Of a step-over swing, the part spent rising vertically to the apex (as much again coming
# down): the rest moves across at the apex.
_LIFT_FRACTION = 0.2
_LIMIT_TOL = 1e-9  # m, rad: a planner's step exactly at a limit passes its round-off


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
        # Footstep plans: the DCM reference's growth exp(w (t - T)) at each tick of a step, the
        # feedback gain k (1/s), the centre of pressure's reach in a sole (forward, lateral
        # half sizes, m) and the largest DCM error at a touchdown that reach takes back within
        # the next step (module docstring), in the landing sole's frame.
        self._ref_exp = [math.exp(w * (k * dt_s - self.T)) for k in range(self.n_step + 1)]
        self.dcm_gain = c.dcm_gain_per_step / self.T
        env = robot.envelope
        self._cop_half = (
            max(0.0, env.sole_length_m / 2 - c.cop_margin_m),
            max(0.0, env.sole_width_m / 2 - c.cop_margin_m),
        )
        recover = 1 - 1 / self._expT
        self.dcm_bound_m = (self._cop_half[0] * recover, self._cop_half[1] * recover)
        self._n_lift = max(1, round(_LIFT_FRACTION * self.n_step))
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
        # Footstep plans (`follow`): the plan, where it stands and why it stopped.
        self.footstep_status: FootstepStatus = "none"
        self.footstep_message = ""
        self.dcm_error_m = (0.0, 0.0)  # at the last planned touchdown: forward, lateral (m)
        self._plan: tuple[PlannedStep, ...] = ()
        self._xi_eos: tuple[tuple[float, float], ...] = ()  # DCM at each planned touchdown
        self._next = 0  # index of the next planned touchdown
        self._plan_on = False  # the plan drives the walker (also a swing finishing after abort)
        self._stopping = False  # an aborted plan's capture stop: held until standing
        self._stopping_on_plan = False  # a stop asked for: the plan ends two steps on
        self._swing_k0 = 0  # tick of the step at which the step-over swing left `_liftoff`
        self._yaw0, self._yaw_td = self.yaw, self.yaw  # heading then, and at the touchdown
        self._n_init = 0  # ticks of the plan's gait initiation

    @property
    def swing(self) -> Side:
        return "left" if self.stance == "right" else "right"

    @property
    def time_s(self) -> float:
        return self.ticks * self.dt

    @property
    def steps_left(self) -> int:
        """Planned touchdowns not yet made."""
        return len(self._plan) - self._next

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
        if self._plan_on:
            # The soles moved off the map positions of the plan: it cannot land on them any
            # more. Its references move with the robot so the swing under way stays balanced.
            self._plan = tuple(f._replace(x=f.x + dx, y=f.y + dy) for f in self._plan)
            self._xi_eos = tuple((x + dx, y + dy) for x, y in self._xi_eos)
            if self.footstep_status == "executing":
                self._abort(f"pushed {math.hypot(dx, dy):.3f} m off the plan by an obstacle")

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
        the setpoint drops to zero at once instead of ramping). Returns a touchdown, if any.

        With a footstep plan executing, `cmd` is ignored and the plan is walked; `capture`
        stops it on planned soles (`_stop_on_plan`)."""
        if self._plan_on:
            if capture and self.footstep_status == "executing":
                self._stop_on_plan()
            if self._plan_on:
                return self._plan_tick()
        if self._stopping:
            if self.mode == "standing":
                self._stopping = False
            else:
                capture = True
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

    # ------------------------------------------------------------------ footstep plans
    def follow(self, steps: Sequence[tuple[str, float, float, float]]) -> None:
        """Start walking the footstep plan `steps` (side "left" / "right", x, y (m), yaw (rad):
        absolute soles in `map`, in walking order), replacing any plan. Standing, the first
        step's foot swings first; walking, the next step is the plan's first step of the foot
        swinging now (a swing under way turns to it), and earlier steps are skipped. Raises
        `FootstepPlanError` (and changes nothing) for a malformed plan, a step beyond the
        stepping limits from the sole it steps from (the first: the current stance sole), a
        plan the walker cannot take up from its motion now (`FOLLOW_LOOKAHEAD_STEPS` walked in
        a copy first: a replan that asks for a stop within a step, say), or any plan during
        the velocity capture stop that follows an aborted one (until it stands)."""
        if self._stopping:
            raise FootstepPlanError(
                "the walker is making a capture stop: a plan is taken once it stands"
            )
        if self.mode == "walking":
            trial = self._copy()
            trial._follow(steps)
            for _ in range(FOLLOW_LOOKAHEAD_STEPS * self.n_step + 1):
                if trial.footstep_status != "executing" or len(trial.footsteps) >= (
                    FOLLOW_LOOKAHEAD_STEPS
                ):
                    break
                trial.step((0.0, 0.0, 0.0))
            if trial.footstep_status == "aborted":
                raise FootstepPlanError(
                    f"the walker cannot take this plan up from its motion now: "
                    f"{trial.footstep_message}"
                )
        self._follow(steps)

    def _copy(self) -> Biped:
        """A copy to try things on: the original's state is rebound in it, never mutated."""
        sim = Biped.__new__(Biped)
        sim.__dict__.update(self.__dict__)
        sim.feet = dict(self.feet)
        sim.footsteps = []
        return sim

    def _follow(self, steps: Sequence[tuple[str, float, float, float]]) -> None:
        plan, xi_eos, init = self._prepare(steps)
        walking = self.mode == "walking"
        # Valid: from here on the state changes.
        self._plan, self._xi_eos, self._next = plan, xi_eos, 0
        self.footstep_status, self.footstep_message = "executing", ""
        self._stopping = self._stopping_on_plan = False
        self.sp = (0.0, 0.0, 0.0)  # velocity mode resumes from rest after the plan
        if walking:
            # The swing under way turns to the plan from where it is, continuously; the body
            # turns from its heading now.
            self._liftoff = self.swing_foot()
            self._swing_k0 = self.k
            self._plan_on = True
            self._aim()
            return
        # Both feet down (standing, or a gait initiation under way): start afresh.
        assert init is not None
        n_init, cop = init
        self._plan_on = True
        self.stance = _other(plan[0].side)
        self.mode, self.k, self._n_init = "starting", 0, n_init
        self.px, self.py = cop
        self.wz = 0.0
        self.target = FootPose(plan[0].x, plan[0].y, 0.0, plan[0].yaw)
        self._liftoff = self.feet[self.swing]

    def check_plan(self, steps: Sequence[tuple[str, float, float, float]]) -> None:
        """Raise `FootstepPlanError` if `follow(steps)` would refuse the plan now; change
        nothing either way."""
        self._prepare(steps)

    def _prepare(
        self, steps: Sequence[tuple[str, float, float, float]]
    ) -> tuple[
        tuple[PlannedStep, ...],
        tuple[tuple[float, float], ...],
        tuple[int, tuple[float, float]] | None,
    ]:
        """The plan from the next step on, its DCMs and (standing) its gait initiation, or
        `FootstepPlanError`; the state is left alone."""
        plan = self._parse_plan(steps)
        walking = self.mode == "walking"
        if walking:
            j = next((i for i, f in enumerate(plan) if f.side == self.swing), None)
            if j is None:
                raise FootstepPlanError(
                    f"footstep plan has no {self.swing} step: the {self.swing} foot is swinging"
                )
            plan = plan[j:]
        stance = _other(plan[0].side)
        prev = self.feet[stance]
        for i, f in enumerate(plan):
            why = self._limit_breach(prev.x, prev.y, prev.yaw, f)
            if why:
                frm = f"step {i - 1}" if i else f"the {stance} sole now"
                raise FootstepPlanError(f"footstep plan step {i} ({f.side}) from {frm}: {why}")
            prev = FootPose(f.x, f.y, 0.0, f.yaw)
        xi_eos, xi_ini = self._dcm_plan(self.feet[stance], plan)
        return plan, xi_eos, None if walking else self._initiation(xi_ini)

    @staticmethod
    def _parse_plan(steps: Sequence[tuple[str, float, float, float]]) -> tuple[PlannedStep, ...]:
        try:
            items = list(steps)
        except TypeError as exc:
            raise FootstepPlanError(f"footstep plan must be a sequence of steps: {exc}") from exc
        if not items:
            raise FootstepPlanError("footstep plan is empty")
        out: list[PlannedStep] = []
        for i, item in enumerate(items):
            try:
                side, x, y, yaw = item
                vals = (float(x), float(y), float(yaw))
            except (TypeError, ValueError) as exc:
                raise FootstepPlanError(
                    f"footstep plan step {i} must be (side, x, y, yaw), got {item!r}"
                ) from exc
            if side not in ("left", "right"):
                raise FootstepPlanError(
                    f"footstep plan step {i}: side must be 'left' or 'right', got {side!r}"
                )
            if not all(math.isfinite(v) for v in vals):
                raise FootstepPlanError(f"footstep plan step {i}: x, y, yaw must be finite")
            if out and out[-1].side == side:
                raise FootstepPlanError(
                    f"footstep plan step {i}: two {side} steps in a row (the feet alternate)"
                )
            out.append(PlannedStep("left" if side == "left" else "right", *vals))
        return tuple(out)

    def _limit_breach(self, sx: float, sy: float, syaw: float, f: PlannedStep) -> str:
        """Why sole `f` breaks the stepping limits from the stance sole (sx, sy, syaw), or ""."""
        st = self.robot.stepping
        co, s = math.cos(syaw), math.sin(syaw)
        dx, dy = f.x - sx, f.y - sy
        fwd, lat = co * dx + s * dy, -s * dx + co * dy
        lat_own = lat if f.side == "left" else -lat  # towards its own side
        turn = abs(_wrap(f.yaw - syaw))
        if not -st.step_length_back_m - _LIMIT_TOL <= fwd <= st.step_length_max_m + _LIMIT_TOL:
            return (
                f"forward {fwd:.3f} m outside [-{st.step_length_back_m}, {st.step_length_max_m}] m"
            )
        if not st.step_width_min_m - _LIMIT_TOL <= lat_own <= st.step_width_max_m + _LIMIT_TOL:
            return (
                f"width {lat_own:.3f} m outside [{st.step_width_min_m}, "
                f"{st.step_width_max_m}] m on its own side"
            )
        if turn > st.turn_per_step_max_rad + _LIMIT_TOL:
            return f"turn {turn:.3f} rad above {st.turn_per_step_max_rad} rad"
        return ""

    def _dcm_plan(
        self, f0: FootPose, plan: tuple[PlannedStep, ...]
    ) -> tuple[tuple[tuple[float, float], ...], tuple[float, float]]:
        """The DCM at each planned touchdown (backwards from the midpoint of the last two
        soles) and at the start of the step on the stance sole `f0` (module docstring)."""
        c = 1 / self._expT
        soles = [(f0.x, f0.y), *((f.x, f.y) for f in plan)]
        n = len(plan)
        eos: list[tuple[float, float]] = [(0.0, 0.0)] * n
        (ax, ay), (bx, by) = soles[-2], soles[-1]
        eos[-1] = ((ax + bx) / 2, (ay + by) / 2)
        for i in range(n - 1, 0, -1):  # step i stands on soles[i] and ends at eos[i]
            fx, fy = soles[i]
            eos[i - 1] = (fx + c * (eos[i][0] - fx), fy + c * (eos[i][1] - fy))
        fx, fy = soles[0]
        return tuple(eos), (fx + c * (eos[0][0] - fx), fy + c * (eos[0][1] - fy))

    def _initiation(self, xi_ini: tuple[float, float]) -> tuple[int, tuple[float, float]]:
        """Gait initiation: the ticks and the constant centre of pressure in the support
        rectangle that take the capture point to `xi_ini`. About a fixed p, xi(t) - p =
        exp(wt) (xi(0) - p), so p = xi(0) + (xi(0) - xi_ini) / (exp(wt) - 1): from half a step,
        the shortest whole-tick time that keeps p inside (a longer time moves p towards xi(0),
        which standing lies inside)."""
        mx, my, h, hf, hl = self.support_box()
        m = self.config.cop_margin_m
        hf, hl = max(hf - m, hf / 2), max(hl - m, hl / 2)
        co, s = math.cos(h), math.sin(h)
        x0, y0 = self.capture_point()
        ex, ey = x0 - xi_ini[0], y0 - xi_ini[1]
        for n in range(max(1, self.n_step // 2), 20 * self.n_step + 1):
            g = 1 / math.expm1(self.w * n * self.dt)
            px, py = x0 + g * ex, y0 + g * ey
            f, lat = co * (px - mx) + s * (py - my), -s * (px - mx) + co * (py - my)
            if abs(f) <= hf and abs(lat) <= hl:
                return n, (px, py)
        raise FootstepPlanError(
            "cannot start the footstep plan from this stance: the first step's initial capture "
            "point is out of reach of a centre of pressure within the support of both feet"
        )

    def _aim(self) -> None:
        """The swing's landing is the next planned sole; the body turns from its heading now
        to the mean heading of the two soles at the touchdown."""
        f = self._plan[self._next]
        self.target = FootPose(f.x, f.y, 0.0, f.yaw)
        self._yaw0 = self.yaw
        self._yaw_td = _mean_heading(self.feet[self.stance].yaw, f.yaw)

    def _stop_on_plan(self) -> None:
        """A stop asked for while a plan executes: the plan ends with the swing under way and
        the step after it (soles the planner checked), then the other foot squares up beside
        the last at the nominal width; the DCM reference is planned anew to come to rest
        between those two. Cheaper in steps than the velocity capture stop, which places the
        feet wherever the pendulum needs them (perhaps on what the plan steps over); the
        squaring sole is the one not checked against the map, half a stride behind the plan's
        next. Before the first step (gait initiation), both feet are still down: a capture
        stop there stands at once."""
        if self._stopping_on_plan:
            return
        if self.mode != "walking":
            self._abort("capture stop")
            return
        self._stopping_on_plan = True
        self.footstep_message = "stopping on the plan"
        keep = self._next + 2
        plan = self._plan
        if len(plan) <= keep + 1:
            return  # it ends within three steps, squared up at its goal
        last = plan[keep - 1]
        side = _other(last.side)
        w = self.robot.stepping.step_width_m * (1.0 if side == "left" else -1.0)
        square = PlannedStep(
            side, last.x - math.sin(last.yaw) * w, last.y + math.cos(last.yaw) * w, last.yaw
        )
        self._plan = (*plan[:keep], square)
        # The DCMs from the step under way on depend only on the soles from it on.
        self._xi_eos, _ = self._dcm_plan(self.feet[self.stance], self._plan)

    def _abort(self, message: str) -> None:
        """Stop walking the plan: a capture stop, held until the walker stands. A swing under
        way still lands on its planned sole: it is on a step-over path the planner checked, a
        new landing would sweep cells nobody checked, and the centre of pressure off the sole's
        centre is not the point contact the one-step-ahead placement needs; the stop starts at
        that touchdown, at most a step later, and `stop_prediction` follows it tick by tick."""
        self.footstep_status, self.footstep_message = "aborted", message
        self._stopping = True
        if self.mode == "starting" or self.k == self._swing_k0 == 0:
            self._hand_over()  # no swing under way: both feet are down

    def _hand_over(self) -> None:
        """The velocity controller takes over with both feet down: standing if captured,
        else its capture stop, stepping from the stance foot."""
        self._plan_on = False
        if self._in_support(*self.capture_point(), self.config.stand_margin_m):
            self.mode, self.wz, self.k = "standing", 0.0, 0
            return
        self.mode, self.k = "walking", 0
        f = self.feet[self.stance]
        self.px, self.py = f.x, f.y
        self._liftoff = self.target = self.feet[self.swing]

    def _plan_tick(self) -> Footstep | None:
        """One tick of a footstep plan: gait initiation about a fixed centre of pressure, or
        single support with the DCM feedback on the stance sole."""
        self.ticks += 1
        n = self.n_step
        if self.mode == "starting":
            self._pendulum(self.px, self.py)
            self.k += 1
            if self.k >= self._n_init:
                self.mode, self.k, self._swing_k0 = "walking", 0, 0
                self._liftoff = self.feet[self.swing]
                self._aim()
            return None
        f = self.feet[self.stance]
        xe, ye = self._xi_eos[self._next]
        grow = self._ref_exp[self.k]
        xi_x, xi_y = self.capture_point()
        g = 1 + self.dcm_gain / self.w
        dx = g * (xi_x - (f.x + grow * (xe - f.x)))
        dy = g * (xi_y - (f.y + grow * (ye - f.y)))
        co, s = math.cos(f.yaw), math.sin(f.yaw)
        a, b = self._cop_half
        df = _clip(co * dx + s * dy, -a, a)
        dl = _clip(-s * dx + co * dy, -b, b)
        self.px, self.py = f.x + co * df - s * dl, f.y + s * df + co * dl
        self._pendulum(self.px, self.py)
        self.k += 1
        turn = _wrap(self._yaw_td - self._yaw0)
        self.wz = turn / ((n - self._swing_k0) * self.dt)
        if self.k < n:
            self.yaw = _wrap(self._yaw0 + turn * (self.k - self._swing_k0) / (n - self._swing_k0))
            return None
        self.yaw = self._yaw_td
        return self._plan_touchdown()

    def _plan_touchdown(self) -> Footstep:
        side, t = self.swing, self.target
        self.feet[side] = t
        step = Footstep(side, t.x, t.y, t.yaw, self.time_s)
        self.footsteps.append(step)
        xe, ye = self._xi_eos[self._next]
        self._next += 1
        self.stance, self.k, self._swing_k0 = side, 0, 0
        self._liftoff = self.feet[self.swing]
        # The DCM error the next step starts with, in the landing sole's frame.
        xi_x, xi_y = self.capture_point()
        co, s = math.cos(t.yaw), math.sin(t.yaw)
        ef, el = co * (xi_x - xe) + s * (xi_y - ye), -s * (xi_x - xe) + co * (xi_y - ye)
        self.dcm_error_m = (ef, el)
        if self.footstep_status != "executing":
            self._hand_over()  # the swing that finished after an abort
            return step
        if self.steps_left == 0:
            if self._in_support(xi_x, xi_y, self.config.stand_margin_m):
                self.footstep_status = "done"
                self._plan_on = False
                self.mode, self.wz = "standing", 0.0
            else:
                self._abort(
                    "not captured at the last touchdown (the capture point is outside the "
                    "support of the last two soles): capture stop"
                )  # both feet are down: the abort hands over at once
            return step
        bf, bl = self.dcm_bound_m
        if abs(ef) > bf or abs(el) > bl:
            self._abort(
                f"DCM error ({ef:+.3f}, {el:+.3f}) m (forward, lateral) at touchdown "
                f"{self._next} is beyond what the {side} sole recovers in a step "
                f"(±{bf:.3f}, ±{bl:.3f} m): capture stop"
            )
            return step
        self._aim()
        return step

    def _step_over(self) -> FootPose:
        """The step-over swing from `_liftoff` (left at tick `_swing_k0`, possibly in the air)
        to the landing: up vertically to the apex, across at the apex (position and yaw
        linear, as the planner sweeps them), down vertically onto the sole."""
        a, b = self._liftoff, self.target
        apex = self.robot.stepping.step_over_apex_m
        m = self.n_step - self._swing_k0  # ticks from the lift-off to the touchdown
        u = self.k - self._swing_k0
        up = self._n_lift * max(0.0, apex - a.z) / apex
        down = float(self._n_lift)
        if up + down > m:  # a swing re-aimed late: no time to cross at the apex
            up, down = up * m / (up + down), down * m / (up + down)
        if u < up:
            return FootPose(a.x, a.y, a.z + (apex - a.z) * _smooth(u / up), a.yaw)
        if u > m - down:
            return FootPose(b.x, b.y, apex * (1 - _smooth((u - (m - down)) / down)), b.yaw)
        span = m - down - up
        r = _smooth((u - up) / span) if span > 0 else 1.0
        if r >= 1.0:
            return FootPose(b.x, b.y, apex, b.yaw)
        dyaw = _wrap(b.yaw - a.yaw)
        return FootPose(a.x + (b.x - a.x) * r, a.y + (b.y - a.y) * r, apex, a.yaw + dyaw * r)

    # ------------------------------------------------------------------ outputs
    def swing_foot(self) -> FootPose:
        """The swing foot now: a raised-cosine arc from lift-off to the planned landing, or,
        walking a footstep plan, the step-over profile (`_step_over`)."""
        if self.mode != "walking":
            return self.feet[self.swing]
        if self._plan_on:
            return self._step_over()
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
        footstep controller; a footstep plan stopped on its soles) until it stands, and the
        farthest the CoM got on the way (m)."""
        c0x, c0y = self.cx, self.cy
        sim = self._copy()
        far = 0.0
        zero = (0.0, 0.0, 0.0)
        budget = 40 * self.n_step  # ticks: a capture stop takes a few steps; this bounds it
        while budget > 0 and sim.mode != "standing":
            # A footstep plan is stopped on its soles at the first tick (in the copy only: its
            # state is rebound, never mutated) and walked tick by tick to its end.
            if sim.mode == "walking" and not sim._plan_on:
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
