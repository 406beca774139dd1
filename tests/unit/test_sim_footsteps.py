"""The stepping walker executing footstep plans: exact touchdowns, the DCM ankle strategy, the
step-over swing, aborts and capture stops, and velocity mode left as it was."""

from __future__ import annotations

import math
from typing import Any

import pytest

from proto.robot import DIGIT
from sim.biped import Biped, BipedConfig, FootPose, Footstep, FootstepPlanError, Side
from sim.core import SimConfig, SimConfigError, Simulator
from sim.world import parse_world
from tests.support import open_field

DT = 0.01
ST = DIGIT.stepping
ENV = DIGIT.envelope
Plan = list[tuple[str, float, float, float]]


def _other(side: str) -> str:
    return "left" if side == "right" else "right"


def along(poses: list[tuple[float, float, float]], first: str = "left") -> Plan:
    """A sole per pose (x, y, heading), sides alternating from `first`, each half the
    nominal width to its own side of the pose, then a closing step beside the last one."""
    out: Plan = []
    side = first
    for x, y, h in [*poses, poses[-1]]:
        sgn = 1.0 if side == "left" else -1.0
        half = sgn * ST.step_width_m / 2
        out.append((side, x - math.sin(h) * half, y + math.cos(h) * half, h))
        side = _other(side)
    return out


def straight(n: int, stride: float, first: str = "left") -> Plan:
    """`n` steps from standing at the origin facing +x, each landing `stride` ahead of the
    stance sole, the last beside the one before."""
    return along([(stride * j, 0.0, 0.0) for j in range(1, n)], first)


def turning_walk() -> Plan:
    """A 90° left turn over steps of 0.35 rad (the limit is 0.4) walking 0.2 m per step,
    then straight on."""
    poses, x, y, h = [], 0.0, 0.0, 0.0
    for _ in range(12):
        h = min(h + 0.35, math.pi / 2)
        x, y = x + 0.2 * math.cos(h), y + 0.2 * math.sin(h)
        poses.append((x, y, h))
    return along(poses)


def turn_in_place() -> Plan:
    """A 90° right turn on the spot in four steps of pi/8 (just under the limit)."""
    return along([(0.0, 0.0, -math.pi / 8 * j) for j in range(1, 5)], first="right")


def sideways(side: str, pairs: int) -> Plan:
    """Side-stepping towards `side`: its foot steps out to the widest step, the other closes
    to the nominal width."""
    sgn = 1.0 if side == "left" else -1.0
    out: Plan = []
    y_other = -sgn * ST.step_width_m / 2
    for _ in range(pairs):
        y_lead = y_other + sgn * ST.step_width_max_m
        y_other = y_lead - sgn * ST.step_width_m
        out += [(side, 0.0, y_lead, 0.0), (_other(side), 0.0, y_other, 0.0)]
    return out


LIMIT_PLANS = {
    "longest_strides": straight(16, ST.step_length_max_m),
    "backward_strides": straight(10, -ST.step_length_back_m, first="right"),
    "turning_walk": turning_walk(),
    "turn_in_place": turn_in_place(),
    "sideways_left": sideways("left", 5),
    "sideways_right": sideways("right", 5),
}


def as_plan(fs: Footstep) -> tuple[str, float, float, float]:
    return (fs.side, fs.x, fs.y, fs.yaw)


def run(b: Biped, ticks: int = 4000) -> list[Footstep]:
    """Step a plan (the command is ignored while it executes) until the walker stands."""
    out = []
    for _ in range(ticks):
        fs = b.step((0.7, -0.2, 0.5))
        if fs is not None:
            out.append(fs)
        if b.footstep_status != "executing" and b.mode == "standing":
            break
    return out


def until_touchdowns(b: Biped, n: int) -> list[Footstep]:
    out: list[Footstep] = []
    for _ in range((n + 2) * b.n_step):
        fs = b.step((0.0, 0.0, 0.0))
        if fs is not None:
            out.append(fs)
            if len(out) == n:
                return out
    raise AssertionError(f"{len(out)} touchdowns, not {n}")


def snapshot(b: Biped) -> dict[str, Any]:
    d = dict(b.__dict__)
    d["feet"], d["footsteps"] = dict(b.feet), list(b.footsteps)
    return d


def copy(b: Biped) -> Biped:
    s = Biped.__new__(Biped)
    s.__dict__.update(b.__dict__)
    s.feet, s.footsteps = dict(b.feet), list(b.footsteps)
    return s


def distance_to_line(px: float, py: float, a: tuple[float, float], b: tuple[float, float]) -> float:
    dx, dy = b[0] - a[0], b[1] - a[1]
    return abs(dx * (py - a[1]) - dy * (px - a[0])) / math.hypot(dx, dy)


def corners(f: FootPose) -> list[tuple[float, float]]:
    c, s = math.cos(f.yaw), math.sin(f.yaw)
    hl, hw = ENV.sole_length_m / 2, ENV.sole_width_m / 2
    return [
        (f.x + c * u - s * v, f.y + s * u + c * v)
        for u, v in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))
    ]


def overlap(a: FootPose, b: FootPose) -> bool:
    """Separating-axis test of two sole rectangles (planar)."""
    ca, cb = corners(a), corners(b)
    for yaw in (a.yaw, b.yaw):
        for ax, ay in ((math.cos(yaw), math.sin(yaw)), (-math.sin(yaw), math.cos(yaw))):
            pa = [ax * x + ay * y for x, y in ca]
            pb = [ax * x + ay * y for x, y in cb]
            if max(pa) < min(pb) or max(pb) < min(pa):
                return False
    return True


# ---------------------------------------------------------------------------------------------
# Bars 1-3: exact touchdowns, balance, the swing


def test_a_straight_plan_lands_exactly_on_every_sole_once_a_step_and_ends_standing() -> None:
    plan = straight(24, 0.3)
    b = Biped(BipedConfig(), DT)
    b.follow(plan)
    status: str = b.footstep_status
    assert status == "executing" and b.steps_left == len(plan)
    steps: list[Footstep] = []
    ticks: list[int] = []
    off_line = 0.0
    line = ((0.0, 0.0), (1.0, 0.0))  # the soles' centre line: the x axis
    for _ in range(round(20.0 / DT)):
        fs = b.step((0.0, 0.0, 0.0))
        off_line = max(off_line, distance_to_line(b.cx, b.cy, *line))
        if fs is not None:
            steps.append(fs)
            ticks.append(b.ticks)
            assert b.steps_left == len(plan) - len(steps)
    assert [as_plan(f) for f in steps] == plan  # ==: the planned floats, in order
    assert {ticks[i + 1] - ticks[i] for i in range(len(ticks) - 1)} == {b.n_step}
    assert b.footstep_status == "done" and b.footstep_message == ""
    assert b.mode == "standing" and (b.vx, b.vy) == (0.0, 0.0)
    mid = ((plan[-1][1] + plan[-2][1]) / 2, (plan[-1][2] + plan[-2][2]) / 2)
    assert math.hypot(b.cx - mid[0], b.cy - mid[1]) < 0.02
    assert off_line < 0.3


@pytest.mark.parametrize("name", list(LIMIT_PLANS))
def test_plans_at_the_limits_land_exactly_within_the_dcm_bound_and_never_abort(name: str) -> None:
    plan = LIMIT_PLANS[name]
    b = Biped(BipedConfig(), DT)
    b.follow(plan)  # it would refuse a step beyond a limit
    bf, bl = b.dcm_bound_m
    # The bound is what a centre of pressure held at the sole's edge takes back in a step.
    recover = 1 - math.exp(-b.w * b.T)
    m = BipedConfig().cop_margin_m
    assert (bf, bl) == pytest.approx(
        ((ENV.sole_length_m / 2 - m) * recover, (ENV.sole_width_m / 2 - m) * recover)
    )
    steps = []
    for _ in range(round(30.0 / DT)):
        fs = b.step((0.0, 0.0, 0.0))
        assert b.footstep_status in ("executing", "done"), b.footstep_message
        if fs is None:
            continue
        steps.append(fs)
        ef, el = b.dcm_error_m
        assert abs(ef) < bf and abs(el) < bl
        # The body faces the mean heading of the two soles at every touchdown.
        other = b.feet["left" if fs.side == "right" else "right"]
        assert b.yaw == math.atan2(
            math.sin(fs.yaw) + math.sin(other.yaw), math.cos(fs.yaw) + math.cos(other.yaw)
        )
    assert [as_plan(f) for f in steps] == plan
    assert b.footstep_status == "done" and b.mode == "standing"


@pytest.mark.parametrize("name", ["straight", *LIMIT_PLANS])
def test_the_swing_sole_is_at_the_apex_away_from_its_footprints_and_soles_never_overlap(
    name: str,
) -> None:
    plan = straight(12, 0.3) if name == "straight" else LIMIT_PLANS[name]
    b = Biped(BipedConfig(), DT)
    b.follow(plan)
    apex = ST.step_over_apex_m
    lift: FootPose | None = None
    crossing = 0
    for _ in range(round(30.0 / DT)):
        b.step((0.0, 0.0, 0.0))
        poses = b.foot_poses()
        assert not overlap(poses["left"], poses["right"])
        if b.mode != "walking":
            lift = None
            continue
        if b.k == 0:
            lift = b.feet[b.swing]  # the swing sole's lift-off footprint
        sw, land = b.swing_foot(), b.target
        assert poses[b.swing] == sw and poses[b.stance] == b.feet[b.stance]
        assert sw.z >= 0.0
        assert lift is not None
        away_lift = math.hypot(sw.x - lift.x, sw.y - lift.y) > 1e-9
        away_land = math.hypot(sw.x - land.x, sw.y - land.y) > 1e-9
        if away_lift and away_land:
            assert sw.z == apex
            crossing += 1
        if b.footstep_status == "done":
            break
    assert crossing > 5 * len(plan)  # the check ran across every swing


# ---------------------------------------------------------------------------------------------
# Bar 4: replacing, capturing, refusing, aborting


def test_follow_mid_walk_replaces_the_plan_from_the_current_swing_side() -> None:
    b = Biped(BipedConfig(), DT)
    first = straight(20, 0.3)
    b.follow(first)
    done = until_touchdowns(b, 6)
    for _ in range(12):
        b.step((0.0, 0.0, 0.0))
    swing, stance = b.swing, b.feet[b.stance]
    assert b.mode == "walking" and b.k == 12
    # The new plan: a step for the stance foot (skipped), then shorter strides turning left.
    poses = [(stance.x + 0.2 * j, 0.2 * j * math.sin(0.1 * j), 0.1 * j) for j in range(1, 8)]
    new = [(b.stance, stance.x, stance.y, stance.yaw), *along(poses, first=swing)]
    before = b.swing_foot()
    b.follow(new)
    assert b.swing_foot() == before  # the swing under way turns to the new landing smoothly
    rest = run(b)
    assert [as_plan(f) for f in done] == first[:6]
    assert rest[0].side == swing
    assert [as_plan(f) for f in rest] == new[1:]
    assert b.footstep_status == "done"


def test_follow_while_walking_by_velocity_takes_over_from_the_swing_under_way() -> None:
    b = Biped(BipedConfig(), DT)
    for _ in range(300):
        b.step((0.3, 0.0, 0.0))
    for _ in range(b.n_step):
        b.step((0.3, 0.0, 0.0))
        if b.mode == "walking" and b.k == 5:
            break
    assert b.mode == "walking" and b.k == 5
    # Strides of the gait it walks, at the nominal width from the stance sole, then a stop.
    st, swing = b.feet[b.stance], b.swing
    sgn = 1.0 if swing == "left" else -1.0
    ys: dict[str, float] = {swing: st.y + sgn * ST.step_width_m, b.stance: st.y}
    plan: Plan = []
    side: str = swing
    for j in range(1, 10):
        plan.append((side, st.x + 0.12 * j, ys[side], 0.0))
        side = _other(side)
    plan.append((side, plan[-1][1], ys[side], 0.0))
    before = b.swing_foot()
    b.follow(plan)
    assert b.swing_foot() == before
    steps = run(b)
    assert [as_plan(f) for f in steps] == plan
    assert b.footstep_status == "done"


def test_a_stop_ends_the_plan_two_planned_soles_on_and_squares_up_as_predicted() -> None:
    """A capture (a zero command, the watchdog) while a plan executes: the swing under way and
    the step after it land on their planned soles, the other foot squares up beside the last
    at the nominal width, and the walker stands where `stop_prediction` said, no farther."""
    plan = straight(20, 0.3)
    b = Biped(BipedConfig(), DT)
    b.follow(plan)
    until_touchdowns(b, 8)
    for _ in range(13):
        b.step((0.0, 0.0, 0.0))
    pred = b.stop_prediction()
    assert (b.footstep_status, b.footstep_message) == ("executing", "")  # its copy only
    x0, y0 = b.cx, b.cy
    b.step((0.0, 0.0, 0.0), capture=True)
    assert (b.footstep_status, b.footstep_message) == ("executing", "stopping on the plan")
    resumed = copy(b)  # commands resume: the stop holds until the walker stands
    steps, far = [], math.hypot(b.cx - x0, b.cy - y0)
    for _ in range(round(5.0 / DT)):
        if b.mode == "standing":
            break
        fs = b.step((0.0, 0.0, 0.0), capture=True)
        resumed.step((0.5, 0.0, 0.0))
        far = max(far, math.hypot(b.cx - x0, b.cy - y0))
        if fs is not None:
            steps.append(fs)
    assert resumed.mode == "standing"
    assert (resumed.footsteps, resumed.cx, resumed.cy) == (b.footsteps, b.cx, b.cy)
    assert b.footstep_status == "done", b.footstep_message
    for _ in range(round(5.0 / DT)):
        b.step((0.0, 0.0, 0.0), capture=True)
        far = max(far, math.hypot(b.cx - x0, b.cy - y0))
    assert b.mode == "standing" and (b.vx, b.vy) == (0.0, 0.0)
    assert [as_plan(f) for f in steps[:2]] == plan[8:10]  # planned soles
    assert len(steps) == 3
    last, sq = steps[1], steps[2]
    assert sq.side != last.side and sq.yaw == last.yaw
    co, si = math.cos(last.yaw), math.sin(last.yaw)
    fwd = co * (sq.x - last.x) + si * (sq.y - last.y)
    lat = -si * (sq.x - last.x) + co * (sq.y - last.y)
    assert fwd == pytest.approx(0.0, abs=1e-12)
    assert abs(lat) == pytest.approx(ST.step_width_m, abs=1e-12)
    assert len(steps) == pred.steps and far <= pred.distance_m + 1e-9
    assert (b.cx, b.cy) == pytest.approx((pred.rest_x, pred.rest_y), abs=1e-9)


def test_the_stop_prediction_with_a_plan_active_leaves_the_plan_untouched() -> None:
    plan = turning_walk()
    a, b = Biped(BipedConfig(), DT), Biped(BipedConfig(), DT)
    a.follow(plan)
    b.follow(plan)
    for i in range(round(8.0 / DT)):
        fa, fb = a.step((0.0, 0.0, 0.0)), b.step((0.0, 0.0, 0.0))
        assert fa == fb
        if i % 7 == 0:
            pred = a.stop_prediction()
            fast, _ = a.capture_rollout()
            assert a.footstep_status in ("executing", "done")
            if a.footstep_status == "executing":
                assert fast.footstep_status in ("done", "aborted") and pred.time_s > 0
        assert snapshot(a) == snapshot(b)
    assert a.footstep_status == "done"


BAD = {
    "nan": (lambda p: [*p[:3], (p[3][0], math.nan, p[3][2], p[3][3]), *p[4:]], "finite"),
    "inf_yaw": (lambda p: [*p[:1], (p[1][0], p[1][1], p[1][2], math.inf), *p[2:]], "finite"),
    "unknown_side": (lambda p: [("middle", 0.3, 0.0, 0.0), *p[1:]], "side"),
    "not_a_step": (lambda p: [*p[:2], (0.3, 0.0), *p[3:]], "side, x, y, yaw"),
    "empty": (lambda p: [], "empty"),
    "same_side_twice": (lambda p: [p[0], p[0], *p[1:]], "in a row"),
    "too_long": (lambda p: [*p[:4], (p[4][0], p[4][1] + 0.2, p[4][2], p[4][3]), *p[5:]], "forward"),
    # Step 2 lands past step 1 on step 1's own side, or twice the widest step away from it.
    "crossing": (
        lambda p: [*p[:2], (*p[2][:2], 1.2 * p[1][2] - 0.2 * p[2][2], 0.0), *p[3:]],
        "width",
    ),
    "too_wide": (
        lambda p: [*p[:2], (*p[2][:2], p[1][2] + 2.0 * (p[2][2] - p[1][2]), 0.0), *p[3:]],
        "width",
    ),
    "too_much_turn": (lambda p: [*p[:3], (*p[3][:3], 0.5), *p[4:]], "turn"),
    "first_from_the_feet": (lambda p: [(p[0][0], p[0][1] + 0.6, *p[0][2:]), *p[1:]], "sole now"),
}


@pytest.mark.parametrize("name", list(BAD))
@pytest.mark.parametrize("when", ["standing", "walking"])
def test_a_malformed_plan_or_one_beyond_a_limit_is_refused_and_changes_nothing(
    name: str, when: str
) -> None:
    make, match = BAD[name]
    b = Biped(BipedConfig(), DT)
    good = straight(12, 0.3)
    if when == "walking":
        b.follow(good)
        until_touchdowns(b, 3)
        for _ in range(7):
            b.step((0.0, 0.0, 0.0))
        # From the walker's stance now: the same plan shifted to start at its swing side.
        x0 = b.feet[b.stance].x
        good = [(s, x + x0, y, yaw) for s, x, y, yaw in straight(12, 0.3, first=b.swing)]
    bad = make(good)
    before = snapshot(b)
    with pytest.raises(FootstepPlanError, match=match):
        b.follow(bad)
    assert snapshot(b) == before
    assert issubclass(FootstepPlanError, ValueError)


def test_a_walking_plan_without_a_step_for_the_swinging_foot_is_refused() -> None:
    b = Biped(BipedConfig(), DT)
    b.follow(straight(12, 0.3))
    until_touchdowns(b, 2)
    b.step((0.0, 0.0, 0.0))
    before = snapshot(b)
    with pytest.raises(FootstepPlanError, match=f"no {b.swing} step"):
        b.follow([(b.stance, *b.feet[b.stance][:2], 0.0)])
    assert snapshot(b) == before


@pytest.mark.parametrize("shove", [(-0.3, 0.0), (0.0, -0.15)])
def test_a_dcm_error_beyond_the_bound_aborts_the_plan_into_a_capture_stop(
    shove: tuple[float, float],
) -> None:
    """A shove (m/s, backwards, or sideways towards the swinging foot) the sole cannot take
    back within a step: the touchdowns made while executing are the plan's, the abort names
    the error, and the capture stop brings the walker to rest on steps of its own."""
    plan = straight(20, 0.3)
    b = Biped(BipedConfig(), DT)
    b.follow(plan)
    until_touchdowns(b, 5)
    for _ in range(20):
        b.step((0.0, 0.0, 0.0))
    assert b.swing == "right"
    b.vx += shove[0]
    b.vy += shove[1]
    executing: list[Footstep] = []
    after: list[Footstep] = []
    for _ in range(round(10.0 / DT)):
        was = b.footstep_status
        fs = b.step((0.0, 0.0, 0.0))
        if fs is not None:
            (executing if was == "executing" else after).append(fs)
    assert b.footstep_status == "aborted" and "DCM error" in b.footstep_message
    ef, el = b.dcm_error_m
    assert abs(ef) > b.dcm_bound_m[0] or abs(el) > b.dcm_bound_m[1]
    assert [as_plan(f) for f in executing] == plan[5 : 5 + len(executing)]
    assert after and b.mode == "standing" and (b.vx, b.vy) == (0.0, 0.0)


def test_an_obstacle_pushing_the_walker_aborts_the_plan() -> None:
    b = Biped(BipedConfig(), DT)
    b.follow(straight(12, 0.3))
    until_touchdowns(b, 3)
    b.step((0.0, 0.0, 0.0))
    target = b.target
    b.shift(-0.02, 0.0)
    assert b.footstep_status == "aborted" and "pushed" in b.footstep_message
    fs = until_touchdowns(b, 1)[0]
    assert (fs.x, fs.y) == (target.x - 0.02, target.y)  # the swing lands with the robot moved
    run(b)
    assert b.mode == "standing"


# ---------------------------------------------------------------------------------------------
# Bars 5-6: determinism, velocity mode unchanged


def test_two_runs_of_the_same_plan_are_bit_identical() -> None:
    def once() -> tuple[list[Footstep], list[tuple[float, ...]]]:
        b = Biped(BipedConfig(), DT, 0.5, -1.0, 0.3)
        start = b.feet["right"]
        c, s = math.cos(0.3), math.sin(0.3)
        plan = [
            (side, start.x + c * x - s * (y + 0.14), start.y + s * x + c * (y + 0.14), yaw + 0.3)
            for side, x, y, yaw in turning_walk()
        ]
        b.follow(plan)
        trace: list[tuple[float, ...]] = []
        for _ in range(round(9.0 / DT)):
            b.step((0.0, 0.0, 0.0))
            trace.append((b.cx, b.cy, b.vx, b.vy, b.px, b.py, b.yaw, *b.swing_foot()))
        return b.footsteps, trace

    assert once() == once()


# Touchdowns (side, x, y, yaw, tick) of a velocity-mode walk from (1, -2, 0.3), recorded from
# the walker before footstep plans existed: turning, side-stepping, a capture stop, reversing.
VELOCITY_SEQUENCE = [
    ((0.5, 0.0, 0.3), False, 2.0),
    ((0.3, 0.15, -0.4), False, 1.5),
    ((0.8, 0.0, 0.0), True, 1.5),
    ((-0.25, -0.1, 0.0), False, 1.5),
]
VELOCITY_TOUCHDOWNS = [
    ("left", 1.0107224745983798, -1.8643558333282833, 0.4044000000000002, 47),
    ("right", 1.3525732116559848, -1.9942055512692511, 0.5244000000000004, 87),
    ("left", 1.3513781197612964, -1.6466715839850634, 0.6444000000000006, 127),
    ("right", 1.6901508539015195, -1.7088089251641305, 0.7644000000000006, 167),
    ("left", 1.618731318299176, -1.3665487017590288, 0.8788000000000007, 207),
    ("right", 1.8953177919374942, -1.3683629919338653, 0.7944000000000002, 247),
    ("left", 1.7678346919221366, -1.04292108802544, 0.6344000000000001, 287),
    ("right", 1.9755961812785, -1.181269138869355, 0.4744000000000001, 327),
    ("left", 2.033587420614643, -0.782499666342048, 0.3824000000000001, 367),
    ("right", 2.0845393980160583, -1.0931348063313733, 0.3824000000000001, 407),
    ("right", 1.9904024479929747, -1.124741879230256, 0.3824000000000001, 547),
    ("left", 1.8184291405279798, -0.9480631670951873, 0.3824000000000001, 587),
    ("right", 1.845059387380266, -1.282264947390543, 0.3824000000000001, 627),
]


def velocity_walk(b: Biped) -> list[tuple[Side, float, float, float, int]]:
    """The touchdowns of `VELOCITY_SEQUENCE`, ticks counted from now."""
    out = []
    start = b.ticks
    for cmd, capture, seconds in VELOCITY_SEQUENCE:
        for _ in range(round(seconds / DT)):
            fs = b.step(cmd, capture)
            if fs is not None:
                out.append((fs.side, fs.x, fs.y, fs.yaw, b.ticks - start))
    return out


def test_velocity_mode_walks_as_before_and_a_plan_leaves_nothing_behind() -> None:
    fresh = velocity_walk(Biped(BipedConfig(), DT, 1.0, -2.0, 0.3))
    assert [f[0] for f in fresh] == [f[0] for f in VELOCITY_TOUCHDOWNS]
    assert [f[4] for f in fresh] == [f[4] for f in VELOCITY_TOUCHDOWNS]
    flat = [v for f in fresh for v in f[1:4]]
    assert flat == pytest.approx([v for f in VELOCITY_TOUCHDOWNS for v in f[1:4]], abs=1e-9)
    # A walker that walked a plan, aborted it and stood, then placed, walks the same to the bit.
    used = Biped(BipedConfig(), DT)
    used.follow(straight(12, 0.3))
    until_touchdowns(used, 4)
    used.step((0.0, 0.0, 0.0), capture=True)
    for _ in range(round(5.0 / DT)):
        used.step((0.0, 0.0, 0.0))
    used.place(1.0, -2.0, 0.3)
    assert used.footstep_status == "none" and used.steps_left == 0
    assert velocity_walk(used) == fresh


# ---------------------------------------------------------------------------------------------
# Bar 7: the simulator

STRIP = """
[robot]
x = 0.0
y = 0.0
[[box]]
name = "strip"
center = [0.6, 0.14]
size = [0.3, 0.16]
height = 0.05
"""


def test_the_simulator_walks_a_plan_over_a_low_strip_without_contact_and_a_stop_ends_it() -> None:
    """The left foot steps over a strip lower than the apex between two of its soles (at the
    planner's sole margin from both): the touchdowns are the plan's and nothing touches."""
    plan = straight(10, 0.3)
    world = parse_world(STRIP, "strip.toml")
    sim = Simulator(world, SimConfig(walker="stepping"))
    b = sim.biped
    assert b is not None
    sim.set_command(0.3, 0.0, 0.0)  # walking orders: the plan is taken up at once
    sim.follow_footsteps(plan)
    over = 0
    for _ in range(round(10.0 / sim.config.timestep_s)):
        if b.footstep_status != "executing":
            break
        sim.set_command(0.3, 0.0, 0.0)  # any non-zero command: go on
        sim.advance(sim.step_ns)
        assert sim.contacts() == []
        sw = b.swing_foot() if b.mode == "walking" else None
        if sw is not None and abs(sw.x - 0.6) < 0.15 and abs(sw.y - 0.14) < 0.08:
            over += 1
            assert sw.z == ST.step_over_apex_m
    assert over > 0  # the swing sole did pass over the strip
    assert [(f.side, f.x, f.y, f.yaw) for f in sim.footsteps] == plan
    assert b.footstep_status == "done"
    # A zero command (the controller's or the monitor's stop) mid-plan stops it two planned
    # soles on, and the other foot squares up.
    sim2 = Simulator(world, SimConfig(walker="stepping"))
    b2 = sim2.biped
    assert b2 is not None
    sim2.set_command(0.3, 0.0, 0.0)
    sim2.follow_footsteps(plan)
    for _ in range(100):
        if len(sim2.footsteps) == 4:
            break
        sim2.step(0.3, 0.0, 0.0)
    sim2.step(0.0, 0.0, 0.0)
    assert b2.footstep_message == "stopping on the plan"
    for _ in range(100):
        sim2.step(0.0, 0.0, 0.0)
        assert sim2.contacts() == []
    assert b2.mode == "standing" and b2.footstep_status == "done"
    assert [(f.side, f.x, f.y, f.yaw) for f in sim2.footsteps[:6]] == plan[:6]
    assert len(sim2.footsteps) == 7


def test_a_plan_waits_for_the_go_a_tripped_watchdog_stops_it_and_the_cylinder_has_none() -> None:
    sim = Simulator(open_field(), SimConfig(walker="stepping"))
    b = sim.biped
    assert b is not None
    plan = straight(10, 0.3)
    sim.follow_footsteps(plan)
    for _ in range(50):  # no command yet: the plan waits, the walker stands
        sim.advance(sim.step_ns)
    assert (b.footstep_status, b.mode, sim.footsteps) == ("none", "standing", [])
    with pytest.raises(FootstepPlanError):  # refused at once, even while it would wait
        sim.follow_footsteps([("left", 5.0, 0.0, 0.0)])
    sim.set_command(0.3, 0.0, 0.0)  # the go: the waiting plan is taken up
    sim.advance(sim.step_ns)
    assert b.footstep_status == "executing"
    for _ in range(100):
        if len(sim.footsteps) == 2:
            break
        sim.set_command(0.3, 0.0, 0.0)
        sim.advance(sim.step_ns)
    for _ in range(400):  # no command for 4 s: the watchdog trips, the plan stops on its soles
        sim.advance(sim.step_ns)
    assert (b.footstep_status, b.mode) == ("done", "standing")
    assert [(f.side, f.x, f.y, f.yaw) for f in sim.footsteps[:4]] == plan[:4]
    assert len(sim.footsteps) < len(plan)
    cyl = Simulator(open_field(), SimConfig(walker="cylinder"))
    with pytest.raises(SimConfigError, match="no feet"):
        cyl.follow_footsteps(straight(10, 0.3))


def test_a_replan_the_walker_cannot_take_up_from_its_motion_is_refused_and_the_plan_goes_on() -> (
    None
):
    """Walking 0.45 m strides, a new plan that squares the feet up at once (a stop within a
    step) is beyond what the DCM feedback holds: refused, typed, and the walker walks on
    along the plan it had, touchdown for touchdown."""
    plan = straight(24, 0.45)
    b, ref = Biped(BipedConfig(), DT), Biped(BipedConfig(), DT)
    b.follow(plan)
    ref.follow(plan)
    until_touchdowns(b, 6)
    until_touchdowns(ref, 6)
    for _ in range(12):  # well into the next swing
        b.step((0.0, 0.0, 0.0))
        ref.step((0.0, 0.0, 0.0))
    stance = b.feet[b.stance]
    sgn = 1.0 if b.swing == "left" else -1.0
    square = (b.swing, stance.x, stance.y + sgn * ST.step_width_m, stance.yaw)
    with pytest.raises(FootstepPlanError, match="cannot take this plan up"):
        b.follow([square])
    assert b.footstep_status == "executing"
    assert run(b) == run(ref)


def test_no_plan_is_taken_during_the_capture_stop_after_an_abort() -> None:
    plan = straight(20, 0.3)
    b = Biped(BipedConfig(), DT)
    b.follow(plan)
    until_touchdowns(b, 5)
    b.shift(0.05, 0.0)  # an obstacle pushes the robot off its plan: aborted
    assert b.footstep_status == "aborted"
    with pytest.raises(FootstepPlanError, match="capture stop"):
        b.follow(plan[6:])
    for _ in range(round(6.0 / DT)):
        b.step((0.0, 0.0, 0.0))
    assert b.mode == "standing"
