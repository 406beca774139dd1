"""Sampling planners among circles, with exact (not sampled) strict safety.

The world is the mapper's circle set (`geometry.CircleIndex`): a point is strictly safe when
|p - c| ≥ r + margin for every circle, an edge when every point of it is.

- Two engines run the same planners (`SAMPLING_PLANNERS`): `compiled` (the default,
  `compiled.py`: the whole planning loop in numba, no Python crossing per state or edge) and
  `ompl` (OMPL itself, the reference every compiled planner is tested against; its edges go
  through an `ob.MotionValidator` that runs the same exact check, one Python crossing per
  edge). OMPL is imported only when the `ompl` engine runs.
- Before any planner runs, a raster connectivity check proves disconnection: start and goal
  in different 8-connected regions of the cells not wholly inside an inflated circle is
  `NoPath` at once (the raster's free set contains the true free space).
- Determinism: with an iteration budget (`max_iterations`) the result depends only on the
  seed; the time budget stops a run early on a slow machine (and then varies). OMPL's PRM*
  grows its roadmap on a second thread and runs on OMPL's own timer only.
- Simplification: greedy string pulling over exactly-checked segments (after OMPL's own path
  simplifier, which validates through the same exact check, on the `ompl` engine).
- The returned path's minimum clearance is computed exactly (segment-to-circle distance over
  every circle) and a path below the margin is never returned.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from proto.robot import DIGIT
from services.planner import compiled
from services.planner.errors import (
    GoalInCollision,
    InvalidRequest,
    NoPath,
    StartInCollision,
    Timeout,
)
from services.planner.geometry import (
    CircleIndex,
    _segment_free,
    path_clearance,
    polyline_length,
    segment_clearances,
)

SAMPLING_PLANNERS: Final = (
    "rrt",
    "rrtstar",
    "rrtconnect",
    "informed_rrtstar",
    "bitstar",
    "prmstar",
)
ENGINES: Final = ("compiled", "ompl")
_OMPL_CLASS_NAMES: Final = {
    "rrt": "RRT",
    "rrtstar": "RRTstar",
    "rrtconnect": "RRTConnect",
    "informed_rrtstar": "InformedRRTstar",
    "bitstar": "BITstar",
    "prmstar": "PRMstar",
}
_HAS_RANGE: Final = frozenset({"rrt", "rrtstar", "rrtconnect", "informed_rrtstar"})
_HAS_COST: Final = frozenset({"rrtstar", "informed_rrtstar", "bitstar"})
_ANYTIME: Final = frozenset({"rrtstar", "informed_rrtstar", "bitstar", "prmstar"})

__all__ = [
    "ENGINES",
    "SAMPLING_PLANNERS",
    "CircleIndex",
    "SamplingOptions",
    "SamplingResult",
    "_segment_free",
    "ompl_planner_class",
    "path_clearance",
    "plan_among_circles",
    "polyline_length",
    "segment_clearances",
]


def ompl_planner_class(planner: str) -> Callable[[Any], Any]:
    """OMPL's class for one of `SAMPLING_PLANNERS` (imports OMPL)."""
    from ompl import geometric as og  # noqa: PLC0415 (only the reference engine needs OMPL)

    return getattr(og, _OMPL_CLASS_NAMES[planner])


@dataclass(frozen=True)
class SamplingResult:
    """A strictly safe path among circles and how it was found."""

    waypoints: npt.NDArray[np.float64]  # (N, 2) m, start first, goal last (simplified)
    raw_waypoints: npt.NDArray[np.float64]  # the planner's own path before simplification
    length_m: float  # of `waypoints`
    raw_length_m: float
    planning_time_ms: float  # planner only (solve), excluding simplification
    total_time_ms: float  # set-up + solve + simplification + clearance check
    # when known: always on the compiled engine; on OMPL's when stop_at_first was honoured
    first_solution_ms: float | None
    iterations: int
    motion_checks: int
    min_clearance_m: float  # exact least distance of `waypoints` to a circle edge
    planner: str
    # (ms since the solve began, raw cost m) at each improvement (compiled engine)
    cost_trace: tuple[tuple[float, float], ...] = field(default=())


@dataclass(frozen=True)
class SamplingOptions:
    """Budgets and tuning of one sampling query."""

    planner: str = "rrtstar"
    margin_m: float = DIGIT.safety_margin_m  # the robot's, unless a query asks for another
    seed: int = 0
    time_limit_s: float = 1.0
    max_iterations: int = 0  # 0 = time budget only; >0 makes the result seed-determined
    range_m: float = 3.0  # steering step of the RRT family (OMPL default 0.2 × extent)
    simplify: bool = True
    stop_at_first: bool = False  # stop at the first exact solution (the anytime planners)
    connectivity_check: bool = True
    engine: str = "compiled"  # "compiled" (numba) or "ompl" (the reference)

    def __post_init__(self) -> None:
        if self.planner not in SAMPLING_PLANNERS:
            raise InvalidRequest(
                f"unknown sampling planner {self.planner!r}; choose one of {SAMPLING_PLANNERS}"
            )
        if self.engine not in ENGINES:
            raise InvalidRequest(f"unknown engine {self.engine!r}; choose one of {ENGINES}")
        if not (math.isfinite(self.time_limit_s) and self.time_limit_s > 0):
            raise InvalidRequest(f"time limit must be > 0 s, got {self.time_limit_s}")
        if self.max_iterations < 0 or self.seed < 0:
            raise InvalidRequest("seed and max_iterations must be >= 0")
        if not (math.isfinite(self.range_m) and self.range_m > 0):
            raise InvalidRequest(f"range must be > 0 m, got {self.range_m}")


def plan_among_circles(
    index: CircleIndex,
    start: tuple[float, float],
    goal: tuple[float, float],
    options: SamplingOptions | None = None,
) -> SamplingResult:
    """Plan a strictly safe path from `start` to `goal` (m); raises a PlanningError."""
    opt = options or SamplingOptions()
    t_total = time.perf_counter()
    if abs(opt.margin_m - index.margin_m) > 1e-12:
        raise InvalidRequest(
            f"the circle index was built for margin {index.margin_m} m, not {opt.margin_m} m"
        )
    sx, sy = float(start[0]), float(start[1])
    gx, gy = float(goal[0]), float(goal[1])
    for name, (x, y) in (("start", (sx, sy)), ("goal", (gx, gy))):
        if not (math.isfinite(x) and math.isfinite(y)) or not index.inside_bounds(x, y):
            raise InvalidRequest(f"{name} ({x}, {y}) is outside the world bounds {index.bounds}")
    if not index.point_free(sx, sy):
        raise StartInCollision(
            f"start ({sx:.3f}, {sy:.3f}) is {index.nearest_edge_m(sx, sy):.3f} m from an "
            f"obstacle edge, closer than the {index.margin_m} m margin"
        )
    if not index.point_free(gx, gy):
        raise GoalInCollision(
            f"goal ({gx:.3f}, {gy:.3f}) is {index.nearest_edge_m(gx, gy):.3f} m from an "
            f"obstacle edge, closer than the {index.margin_m} m margin"
        )
    if index.segment_free(sx, sy, gx, gy):  # the straight line is optimal and exact
        wp = np.array([[sx, sy], [gx, gy]])
        return _result(index, wp, wp, 0.0, t_total, None, 0, 1, opt.planner, ())
    if opt.connectivity_check and not index.connected((sx, sy), (gx, gy)):
        raise NoPath(
            f"start ({sx:.2f}, {sy:.2f}) and goal ({gx:.2f}, {gy:.2f}) lie in different free "
            f"regions: no path keeps the {index.margin_m} m margin"
        )
    if opt.engine == "ompl":
        return _plan_ompl(index, (sx, sy), (gx, gy), opt, t_total)

    run = compiled.solve(
        opt.planner,
        index,
        (sx, sy),
        (gx, gy),
        seed=opt.seed,
        range_m=opt.range_m,
        time_limit_s=opt.time_limit_s,
        max_iterations=opt.max_iterations,
        stop_at_first=opt.stop_at_first,
    )
    if run.waypoints is None:
        raise Timeout(
            f"{opt.planner} found no exact solution within {opt.time_limit_s} s"
            + (f" / {opt.max_iterations} iterations" if opt.max_iterations else "")
            + f" ({run.iterations} iterations, {run.edge_checks} edge checks)"
        )
    raw = run.waypoints
    raw[0], raw[-1] = (sx, sy), (gx, gy)  # exactly the requested points (they are nodes)
    wp = index.shortcut(raw) if opt.simplify else raw
    first_ms = run.first_solution_ms
    return _result(
        index,
        wp,
        raw,
        run.solve_ms,
        t_total,
        first_ms,
        run.iterations,
        run.edge_checks,
        opt.planner,
        tuple(run.cost_trace),
    )


# ------------------------------------------------------------------------ the OMPL reference
def _set_seed(seed: int) -> None:
    # OMPL ignores seed 0, so seed s is passed as s + 1. It also logs an error when the seed
    # is changed after random numbers were drawn, yet the new seed does take effect for
    # everything constructed afterwards (checked: equal seeds give equal paths in-process).
    from ompl import util as ou  # noqa: PLC0415

    level = ou.getLogLevel()
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    try:
        ou.RNG.setSeed(int(seed) + 1)
    finally:
        ou.setLogLevel(level)


def _plan_ompl(
    index: CircleIndex,
    start: tuple[float, float],
    goal: tuple[float, float],
    opt: SamplingOptions,
    t_total: float,
) -> SamplingResult:
    from ompl import base as ob  # noqa: PLC0415 (the reference engine only)
    from ompl import geometric as og  # noqa: PLC0415
    from ompl import util as ou  # noqa: PLC0415

    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    args = (index.data, index.first, index.items, index.meta)

    class ExactMotionValidator(ob.MotionValidator):
        """Checks a whole edge exactly against the circle index."""

        def __init__(self, si: Any) -> None:
            super().__init__(si)
            self.calls = 0

        def checkMotion(self, a: Any, b: Any) -> bool:  # noqa: N802 (OMPL's name)
            self.calls += 1
            return bool(_segment_free(a[0], a[1], b[0], b[1], *args))

    _set_seed(opt.seed)
    space = ob.RealVectorStateSpace(2)
    xmin, ymin, xmax, ymax = index.bounds
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, xmin)
    bounds.setLow(1, ymin)
    bounds.setHigh(0, xmax)
    bounds.setHigh(1, ymax)
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    ss.setStateValidityChecker(lambda s: bool(_segment_free(s[0], s[1], s[0], s[1], *args)))
    si = ss.getSpaceInformation()
    validator = ExactMotionValidator(si)
    si.setMotionValidator(validator)
    a, b = space.allocState(), space.allocState()
    a[0], a[1], b[0], b[1] = start[0], start[1], goal[0], goal[1]
    ss.setStartAndGoalStates(a, b)
    ss.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    planner = ompl_planner_class(opt.planner)(si)
    if opt.planner in _HAS_RANGE:
        planner.setRange(opt.range_m)
    ss.setPlanner(planner)
    ss.setup()

    polls = 0
    has_cost = opt.planner in _HAS_COST
    budget = opt.max_iterations
    first_ms: float | None = None
    t0 = time.perf_counter()
    deadline = t0 + opt.time_limit_s

    def iterations() -> int:
        if has_cost:
            return int(planner.numIterations())
        if opt.planner == "prmstar":
            return int(planner.milestoneCount())
        return polls

    def done() -> bool:
        nonlocal polls, first_ms
        polls += 1  # RRT, RRT-Connect and RRT* poll once per iteration
        if budget and iterations() >= budget:
            return True
        if opt.stop_at_first and has_cost and math.isfinite(planner.bestCost().value()):
            first_ms = (time.perf_counter() - t0) * 1e3
            return True
        return time.perf_counter() >= deadline

    if opt.planner == "prmstar":
        # PRM* grows its roadmap on a second thread that would call a Python condition
        # without the GIL held by this thread: it gets OMPL's own timed condition instead
        # (so PRM* runs are time-budgeted only, not seed-determined).
        ss.solve(opt.time_limit_s)
    else:
        ss.solve(ob.PlannerTerminationCondition(done))
    solve_ms = (time.perf_counter() - t0) * 1e3
    n_iter = iterations()
    if not ss.haveExactSolutionPath():
        raise Timeout(
            f"{opt.planner} found no exact solution within {opt.time_limit_s} s"
            + (f" / {budget} iterations" if budget else "")
            + f" ({n_iter} iterations, {validator.calls} edge checks)"
        )
    raw = _states(ss.getSolutionPath())
    wp = raw
    if opt.simplify:
        ss.simplifySolution(min(0.1, opt.time_limit_s))
        wp = index.shortcut(_states(ss.getSolutionPath()))
        if polyline_length(wp) > polyline_length(raw):  # never return a longer path
            wp = index.shortcut(raw)
    if opt.stop_at_first and first_ms is None and opt.planner not in ("prmstar",):
        first_ms = solve_ms  # RRT / RRT-Connect return at their first solution
    return _result(
        index, wp, raw, solve_ms, t_total, first_ms, n_iter, validator.calls, opt.planner, ()
    )


def _states(path: Any) -> npt.NDArray[np.float64]:
    n = path.getStateCount()
    return np.array([[path.getState(i)[0], path.getState(i)[1]] for i in range(n)], np.float64)


def _result(
    index: CircleIndex,
    wp: npt.NDArray[np.float64],
    raw: npt.NDArray[np.float64],
    solve_ms: float,
    t_total: float,
    first_ms: float | None,
    iterations: int,
    checks: int,
    planner: str,
    trace: tuple[tuple[float, float], ...],
) -> SamplingResult:
    clearance = path_clearance(wp, index.centers, index.radii)
    if clearance < index.margin_m - 1e-9:  # the exact checks make this unreachable
        raise RuntimeError(
            f"internal error: {planner} path clearance {clearance:.6f} m < margin "
            f"{index.margin_m} m"
        )
    return SamplingResult(
        waypoints=wp,
        raw_waypoints=raw,
        length_m=polyline_length(wp),
        raw_length_m=polyline_length(raw),
        planning_time_ms=solve_ms,
        total_time_ms=(time.perf_counter() - t_total) * 1e3,
        first_solution_ms=first_ms,
        iterations=iterations,
        motion_checks=checks,
        min_clearance_m=clearance,
        planner=planner,
        cost_trace=trace,
    )
