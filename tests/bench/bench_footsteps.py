"""Footstep planning benchmarks: plans of about 10, 30 and 100 steps on fixed scenarios.

Scenarios (5 cm height grids, Digit's stepping limits from the robot table):

- straight: a 1.6 m corridor, the goal straight ahead;
- turns: an open hall, a CoM path zig-zagging 1.2 m either side every 2.4 m, the goal at its
  end (heading the path's last direction);
- strip: the corridor crossed every 2.5 m by a steppable strip (5 cm high, 15 cm deep, wall to
  wall), stepped over;
- clutter: a 2.4 m corridor strewn with low (3-6 cm) boxes 10-20 cm across, about one per
  0.4 m^2, that the soles pick their way between.

For each, two planners on the same prepared map (`FootMap`, built once per map as a node
would; its build time is listed apart): the lattice search's first plan (weighted A*, weight
1.5, the first run of the anytime series), the full anytime series (weights 1.5, 1.2, 1 within
a 50 ms budget: its time is the budget's use, its cost compared with the first plan's),
and path following along the scenario's CoM path (`follow`, which falls back to the lattice
where a step cannot be repaired). Times are wall times of the whole call, median and max over
repeats; the bar is 30 footsteps planned in <= 50 ms.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable
from functools import partial

import numpy as np
import numpy.typing as npt

from services.planner.footsteps import (
    FootMap,
    FootstepOptions,
    FootstepPlan,
    follow_path,
    search_lattice,
    stance_at,
)
from tests.bench.harness import Report, Stats, measure

RES = 0.05
STEPS = (10, 30, 100)
STRIDE_M = 0.44  # the CoM's advance per step at the longest lattice step
BAR_STEPS, BAR_MS = 30, 50.0

Scenario = tuple[
    npt.NDArray[np.float32],
    tuple[float, float, float],
    tuple[float, float, float],
    npt.NDArray[np.float64],
]


def _box(length_m: float, width_m: float) -> npt.NDArray[np.float32]:
    h = np.zeros((round(width_m / RES), round(length_m / RES)), np.float32)
    h[0, :] = h[-1, :] = h[:, 0] = h[:, -1] = 1.0
    return h


def straight(n: int) -> Scenario:
    d = (n - 1) * STRIDE_M
    h = _box(d + 1.5, 1.6)
    return h, (0.6, 0.8, 0.0), (0.6 + d, 0.8, 0.0), np.array([[0.6, 0.8], [0.6 + d, 0.8]])


def strip(n: int) -> Scenario:
    h, start, goal, path = straight(n)
    for x in np.arange(2.0, goal[0] - 1.0, 2.5):
        j = round(x / RES)
        h[1:-1, j : j + 3] = 0.05
    return h, start, goal, path


def turns(n: int) -> Scenario:
    # The zig-zag is longer than its run: choose the run so the path is about n strides.
    seg, amp = 2.4, 1.2
    legs = max(1, round((n - 1) * STRIDE_M / math.hypot(seg, 2 * amp)))
    pts = [(1.0, 2.0)]
    for k in range(legs):
        pts.append((1.0 + (k + 1) * seg, 2.0 + (2 * amp if k % 2 == 0 else 0.0)))
    path = np.array(pts)
    h = _box(path[-1, 0] + 1.5, 4.0 + 2 * amp)
    end = path[-1] - path[-2]
    yaw = math.atan2(end[1], end[0])
    first = path[1] - path[0]
    return (
        h,
        (1.0, 2.0, math.atan2(first[1], first[0])),
        (float(path[-1, 0]), float(path[-1, 1]), yaw),
        path,
    )


def clutter(n: int) -> Scenario:
    d = (n - 1) * STRIDE_M
    h = _box(d + 1.5, 2.4)
    rng = np.random.default_rng(11)
    count = round(d * 2.4 / 0.4)
    for _ in range(count):
        x, y = rng.uniform(1.0, d + 0.2), rng.uniform(0.2, 2.2)
        if abs(x - (0.6 + d)) < 0.6:
            continue  # keep the goal's stance clear
        size = round(rng.uniform(0.1, 0.2) / RES)
        i, j = round(y / RES), round(x / RES)
        h[i : i + size, j : j + size] = rng.uniform(0.03, 0.06)
    return h, (0.6, 1.2, 0.0), (0.6 + d, 1.2, 0.0), np.array([[0.6, 1.2], [0.6 + d, 1.2]])


SCENARIOS: dict[str, Callable[[int], Scenario]] = {
    "straight": straight,
    "turns": turns,
    "strip": strip,
    "clutter": clutter,
}


def _ms(s: Stats) -> tuple[str, str]:
    return f"{s.median * 1e3:.2f}", f"{s.max * 1e3:.2f}"


def _time_planners(
    scenario: Scenario, first_opt: FootstepOptions, any_opt: FootstepOptions
) -> list[tuple[str, Stats, FootstepPlan]]:
    """Each planner on one scenario: (planner, wall times, its plan)."""
    h, start, goal, path = scenario
    left, right = stance_at(*start)
    fm_first = FootMap(h, RES, options=first_opt)
    fm_any = FootMap(h, RES, options=any_opt)
    calls: dict[str, Callable[[], FootstepPlan]] = {
        "lattice": lambda: search_lattice(fm_first, left, right, goal),
        "anytime": lambda: search_lattice(fm_any, left, right, goal),
        "follow": lambda: follow_path(fm_first, path, left, right, goal[2]),
    }
    out = []
    for method, call in calls.items():
        stats = measure(call, repeat=9, warmup=1, max_seconds=20.0)
        out.append((method, stats, call()))
    return out


def run(report: Report) -> None:
    report.note(__doc__ or "")
    first_opt = FootstepOptions(weights=(1.5,))
    any_opt = FootstepOptions()
    rows: list[list[object]] = []
    per_n: dict[tuple[int, str], list[Stats]] = {}
    counts: dict[tuple[int, str], list[int]] = {}
    prep_rows: list[list[object]] = []
    for n in STEPS:
        for name, make in SCENARIOS.items():
            scenario = make(n)
            h = scenario[0]
            prep = measure(partial(FootMap, h, RES, options=first_opt), repeat=5)
            prep_rows.append([name, n, f"{h.shape[1]} x {h.shape[0]}", *_ms(prep)])
            timed = _time_planners(scenario, first_opt, any_opt)
            first_cost = timed[0][2].cost
            for method, stats, plan in timed:
                per_n.setdefault((n, method), []).append(stats)
                counts.setdefault((n, method), []).append(len(plan))
                if method != "follow":
                    extra = f"w {plan.weight:g}, {plan.expansions} states"
                elif plan.method == "follow":
                    extra = "no search"
                else:
                    extra = f"repairs: {plan.expansions} states"
                if method == "anytime":
                    extra += f", cost {plan.cost / first_cost:.3f} of the first plan's"
                rows.append([name, n, method, plan.method, len(plan), *_ms(stats), extra])
    report.heading("Planning time per scenario")
    report.table(
        [
            "scenario",
            "target steps",
            "planner",
            "plan by",
            "steps",
            "median ms",
            "max ms",
            "search",
        ],
        rows,
    )
    report.heading("Summary: median and max over the four scenarios")
    summary: list[list[object]] = []
    for n in STEPS:
        for method in ("lattice", "anytime", "follow"):
            runs = per_n[(n, method)]
            med = statistics.median(s.median for s in runs) * 1e3
            worst = max(s.max for s in runs) * 1e3
            steps = counts[(n, method)]
            summary.append([n, method, f"{min(steps)}-{max(steps)}", f"{med:.2f}", f"{worst:.2f}"])
    report.table(["target steps", "planner", "steps", "median ms", "max ms"], summary)
    bar = [r for r in summary if r[0] == BAR_STEPS and r[1] in ("lattice", "follow")]
    ok = all(float(str(r[4])) <= BAR_MS for r in bar)
    report.note(
        f"Bar: {BAR_STEPS} footsteps in <= {BAR_MS:.0f} ms (worst case over the scenarios, "
        f"lattice first plan and path following): {'met' if ok else 'NOT met'}."
    )
    report.heading("Map preparation (once per map: masks, distance transforms)")
    report.table(["scenario", "target steps", "grid (cells)", "median ms", "max ms"], prep_rows)
