"""The reduced-order biped: pendulum step map, velocity tracking, capture stops, gait limits."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from proto.robot import DIGIT, RobotSpec, Stepping
from sim.biped import Biped, BipedConfig, Footstep

DT = 0.01
ST = DIGIT.stepping  # the stepping limits the biped reads from the robot table


def walk(b: Biped, cmd: tuple[float, float, float], seconds: float) -> list[Footstep]:
    out = []
    for _ in range(round(seconds / DT)):
        fs = b.step(cmd)
        if fs is not None:
            out.append(fs)
    return out


def until_touchdown(b: Biped, cmd: tuple[float, float, float]) -> Footstep:
    for _ in range(10 * b.n_step):
        fs = b.step(cmd)
        if fs is not None:
            return fs
    raise AssertionError("no touchdown")


def test_step_to_step_map_matches_the_pendulums_closed_form() -> None:
    """Over one step the CoM follows x(T) = p + (x0 - p) cosh wT + (v0 / w) sinh wT and
    v(T) = (x0 - p) w sinh wT + v0 cosh wT about the stance foot (Kajita et al. 2001)."""
    cfg = BipedConfig()
    b = Biped(cfg, DT)
    walk(b, (0.4, 0.1, 0.2), 2.0)
    until_touchdown(b, (0.4, 0.1, 0.2))
    w, T = math.sqrt(cfg.gravity_mps2 / cfg.com_height_m), ST.step_period_s
    for _ in range(5):
        p = (b.px, b.py)
        c0, v0 = (b.cx, b.cy), (b.vx, b.vy)
        until_touchdown(b, (0.4, 0.1, 0.2))
        for i, (ce, ve) in enumerate(((b.cx, b.vx), (b.cy, b.vy))):
            x0 = c0[i] - p[i]
            assert ce == pytest.approx(
                p[i] + x0 * math.cosh(w * T) + v0[i] / w * math.sinh(w * T), abs=1e-12
            )
            assert ve == pytest.approx(
                x0 * w * math.sinh(w * T) + v0[i] * math.cosh(w * T), abs=1e-12
            )


def test_one_step_ahead_placement_reaches_the_desired_momentum_in_one_step() -> None:
    """ALIP deadbeat: with the setpoint settled, the angular momentum at the end of the step
    after a placement is the periodic gait's L_des, sagittal and frontal (with its sway)."""
    cfg = BipedConfig()
    b = Biped(cfg, DT)
    walk(b, (0.5, 0.0, 0.0), 3.0)
    mHw = DIGIT.mass_kg * cfg.com_height_m * b.w
    T = b.T
    for _ in range(4):
        fs = until_touchdown(b, (0.5, 0.0, 0.0))
        # The stance that just ended was the other foot's; the CoM swings towards `fs`.
        ended_on = "left" if fs.side == "right" else "right"
        L = (mHw / b.w * b.vx, mHw / b.w * b.vy)
        lx = mHw * (0.5 * T / 2) / math.tanh(b.w * T / 2)
        sway = mHw * (ST.step_width_m / 2) * math.tanh(b.w * T / 2)
        ly = -sway if ended_on == "left" else sway
        assert L[0] == pytest.approx(lx, rel=1e-9)
        assert L[1] == pytest.approx(ly, rel=1e-9)
    # Steady gait: steps of v T, the feet the nominal width apart.
    steps = walk(b, (0.5, 0.0, 0.0), 2.0)
    xs = [s.x for s in steps]
    assert np.diff(xs) == pytest.approx(0.5 * T, abs=1e-9)
    ys = [s.y for s in steps]
    assert np.abs(np.diff(ys)) == pytest.approx(ST.step_width_m, abs=1e-9)


@pytest.mark.parametrize(
    "cmd", [(0.6, 0.0, 0.0), (0.4, 0.2, 0.0), (-0.3, 0.0, 0.0), (0.0, -0.25, 0.0)]
)
def test_a_constant_command_is_tracked_within_5_percent_after_three_steps(
    cmd: tuple[float, float, float],
) -> None:
    b = Biped(BipedConfig(), DT)
    steps = walk(b, cmd, 8.0)
    # Average CoM velocity over each two-step stride (one full sway cycle), from touchdowns.
    com = []
    b2 = Biped(BipedConfig(), DT)
    for _ in range(round(8.0 / DT)):
        if b2.step(cmd) is not None:
            com.append((b2.cx, b2.cy, b2.time_s))
    assert len(steps) > 12
    speed = math.hypot(cmd[0], cmd[1])
    for i in range(3, len(com) - 2):
        (x0, y0, t0), (x1, y1, t1) = com[i], com[i + 2]
        vx, vy = (x1 - x0) / (t1 - t0), (y1 - y0) / (t1 - t0)
        assert math.hypot(vx - cmd[0], vy - cmd[1]) <= 0.05 * speed, (i, vx, vy)


def test_turning_is_tracked_and_limited_per_step() -> None:
    cfg = BipedConfig()
    b = Biped(cfg, DT)
    walk(b, (0.3, 0.0, 0.5), 2.0)
    y0, t0 = b.yaw, b.time_s
    walk(b, (0.3, 0.0, 0.5), 2.0)
    assert math.remainder(b.yaw - y0, 2 * math.pi) / (b.time_s - t0) == pytest.approx(0.5, rel=1e-6)
    # A faster command is held to the turn-per-step limit.
    walk(b, (0.3, 0.0, 3.0), 2.0)
    y0, t0 = b.yaw, b.time_s
    steps = walk(b, (0.3, 0.0, 3.0), 2.0)
    rate = math.remainder(b.yaw - y0, 2 * math.pi) / (b.time_s - t0)
    assert rate == pytest.approx(ST.turn_per_step_max_rad / ST.step_period_s, rel=1e-6)
    turns = [
        abs(math.remainder(b_.yaw - a.yaw, 2 * math.pi)) for a, b_ in itertools.pairwise(steps)
    ]
    assert max(turns) <= ST.turn_per_step_max_rad + 1e-9


@pytest.mark.parametrize("seed", [4, 8, 9])
def test_the_feet_never_cross_and_the_walker_never_falls(seed: int) -> None:
    """Random commands of a path tracker's range (forward, sideways, turning, changed every
    0.2-1.5 s, with watchdog-like capture stops now and then): every touchdown keeps the
    width, reach and turn limits, and the pendulum stays over its feet."""
    cfg = BipedConfig()
    b = Biped(cfg, DT)
    rng = np.random.default_rng(seed)
    n = 0
    worst = 0.0
    for _ in range(80):
        cmd = (
            float(rng.uniform(-0.3, 0.8)),
            float(rng.uniform(-0.25, 0.25)),
            float(rng.uniform(-0.8, 0.8)),
        )
        capture = bool(rng.random() < 0.15)
        for _ in range(round(rng.uniform(0.2, 1.5) / DT)):
            fs = b.step(cmd, capture=capture)
            worst = max(worst, math.hypot(b.cx - b.px, b.cy - b.py))
            if fs is None:
                continue
            n += 1
            other = b.feet["right" if fs.side == "left" else "left"]
            c, s = math.cos(fs.yaw), math.sin(fs.yaw)
            dx, dy = fs.x - other.x, fs.y - other.y
            fwd, lat = c * dx + s * dy, -s * dx + c * dy
            if fs.side == "left":
                assert lat >= ST.step_width_min_m - 1e-9
            else:
                assert lat <= -ST.step_width_min_m + 1e-9
            assert -ST.step_length_back_m - 1e-9 <= fwd <= ST.step_length_max_m + 1e-9
            turn = abs(math.remainder(fs.yaw - other.yaw, 2 * math.pi))
            assert turn <= ST.turn_per_step_max_rad + 1e-6
    assert n > 100
    # Never fell: the CoM stays within a leg's reach of its contact point (a pendulum that
    # a step cannot capture runs away exponentially).
    assert worst < 0.45


def test_stopping_from_full_speed_ends_within_the_predicted_capture_distance() -> None:
    cfg = BipedConfig()
    b = Biped(cfg, DT)
    walk(b, (1.0, 0.0, 0.0), 4.0)
    for k in range(b.n_step):  # stop at every phase of a step
        if k:
            b.step((1.0, 0.0, 0.0))
        s = Biped.__new__(Biped)
        s.__dict__.update(b.__dict__)
        s.feet, s.footsteps = dict(b.feet), []
        pred = s.stop_prediction()
        x0, y0 = s.cx, s.cy
        speed = math.hypot(s.vx, s.vy)
        far = 0.0
        for _ in range(round(10.0 / DT)):
            s.step((0.0, 0.0, 0.0), capture=True)
            far = max(far, math.hypot(s.cx - x0, s.cy - y0))
        assert s.mode == "standing" and s.vx == 0.0 and s.vy == 0.0
        assert far <= pred.distance_m + 1e-9
        assert (s.cx, s.cy) == pytest.approx((pred.rest_x, pred.rest_y), abs=1e-9)
        # A walker cannot stop dead: it takes steps, and goes at least past its capture
        # point's offset less the reach of the centre of pressure within a sole.
        assert 1 <= len(s.footsteps) == pred.steps <= 4
        assert far >= speed / b.w - DIGIT.envelope.sole_length_m / 2
        # Standing, the CoM rests between the soles.
        assert s._in_support(s.cx, s.cy, 0.0)


def _copy(b: Biped) -> Biped:
    s = Biped.__new__(Biped)
    s.__dict__.update(b.__dict__)
    s.feet, s.footsteps = dict(b.feet), []
    return s


@pytest.mark.parametrize("cmd", [(1.0, 0.0, 0.0), (0.6, 0.1, 0.4), (-0.3, -0.2, -0.5)])
def test_the_capture_rollout_is_the_tick_by_tick_capture_stop_to_the_bit(
    cmd: tuple[float, float, float],
) -> None:
    """The stop prediction's rollout skips the landing plans a tick-by-tick stop would
    overwrite; where it ends is where stepping the model under a capture stop ends, bit for
    bit, at every phase of a step."""
    b = Biped(BipedConfig(), DT)
    walk(b, cmd, 3.0)
    for k in range(b.n_step + 3):  # every phase of a step, and into the next
        b.step(cmd)
        fast, far_fast = b.capture_rollout()
        s, far = _copy(b), 0.0
        while s.mode != "standing":
            s.step((0.0, 0.0, 0.0), capture=True)
            far = max(far, math.hypot(s.cx - b.cx, s.cy - b.cy))
        assert far_fast == far, k
        assert s.footsteps and fast.footsteps == s.footsteps, k
        state = ("cx", "cy", "vx", "vy", "px", "py", "yaw", "wz", "ticks", "k", "stance", "feet")
        assert {n: getattr(fast, n) for n in state} == {n: getattr(s, n) for n in state}, k


def test_gait_sway_is_the_pendulums_own() -> None:
    """Walking straight, the CoM rocks sideways by (W/2)(1 - 1/cosh(wT/2)) either side at
    half the step frequency: nothing is added, it is the frontal pendulum's orbit."""
    cfg = BipedConfig()
    b = Biped(cfg, DT)
    walk(b, (0.5, 0.0, 0.0), 3.0)
    ys = []
    for _ in range(round(8.0 / DT)):
        b.step((0.5, 0.0, 0.0))
        ys.append(b.cy)
    y = np.array(ys) - np.mean(ys)
    amp = ST.step_width_m / 2 * (1 - 1 / math.cosh(b.w * b.T / 2))
    assert np.ptp(y) / 2 == pytest.approx(amp, rel=0.02)
    spectrum = np.abs(np.fft.rfft(y))
    freqs = np.fft.rfftfreq(len(y), d=DT)
    assert freqs[np.argmax(spectrum)] == pytest.approx(1 / (2 * ST.step_period_s), abs=0.05)


def test_a_step_period_that_is_not_whole_ticks_is_refused() -> None:
    with pytest.raises(ValueError, match="whole number"):
        Biped(BipedConfig(), DT, robot=RobotSpec(stepping=Stepping(step_period_s=0.375)))
