"""Controller benchmark: both trackers walking the simulator (in-process) along planned routes.

For each world (the `office` world's default route is the one the issue's targets are about)
the route is planned with the planner core's A* on a cost grid built from the world's exact
obstacle distances, inscribed at the 0.35 m safety margin, its collinear cells merged into
waypoints. The simulator core is then driven in lockstep by `Follower` -- the same decision
code the controller node runs -- once with the thesis's PD heading controller and once with
the pursuit tracker, on each walker: `stepping` (the biped on feet: its pelvis sways with the
pendulum, and a new command lands with the next footstep) and `cylinder` (the planar body
with acceleration ramps, servo lag and an added 3 cm sway);
its gate (default settings: the 0.25 m body footprint kept off lethal cells) checks the same
cost grid the route was planned on. Reported: cross-track error against the planned path
(mean, 95th percentile, max), time to goal, contact events, least clearance from the body's
centre to an obstacle, and the controller's compute time per tick.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from proto.messages import INSCRIBED_INFLATED_OBSTACLE, LETHAL_OBSTACLE, MAX_GRADED_COST
from services.controller.follower import ControllerName, Follower, FollowerConfig
from services.controller.gate import CostLookup
from services.controller.geometry import Polyline, Pose
from sim.core import SimConfig, Simulator, WalkerKind
from sim.world import World, load_world
from tests.bench.harness import Report

RESOLUTION_M = 0.05
MARGIN_M = 0.35  # planning safety margin (docs/design.md, safety semantics)
BODY_RADIUS_M = 0.25  # the simulated body (the gate's default footprint)
TIME_LIMIT_S = 240.0
TARGET_MEAN_M, TARGET_MAX_M = 0.05, 0.15  # for the pursuit tracker on the office route
ROUTES = (("office", True), ("office", False), ("corridor", True), ("maze", True))
WALKERS: tuple[WalkerKind, ...] = ("stepping", "cylinder")


@dataclass(frozen=True)
class Route:
    world: World
    waypoints: npt.NDArray[np.float64]  # (N, 2), m
    length_m: float
    gate_costs: CostLookup


@dataclass(frozen=True)
class Result:
    controller: str
    state: str
    time_to_goal_s: float
    mean_ct_m: float
    p95_ct_m: float
    max_ct_m: float
    contact_steps: int
    min_clearance_m: float
    min_feet_clearance_m: float  # soles' outlines to obstacles (stepping walker)
    final_error_m: float
    tick_us: float  # median controller compute per tick


def costs_from_distance(
    distance_m: npt.NDArray[np.float64], inscribed_m: float, inflation_m: float = 1.0
) -> npt.NDArray[np.uint8]:
    """Nav2-style costs from exact centre-to-surface distances: 254 inside an obstacle, 253
    within `inscribed_m`, then 252·exp(-4 (d - inscribed)) out to `inflation_m`."""
    graded = MAX_GRADED_COST * np.exp(-4.0 * (distance_m - inscribed_m))
    costs = np.where(distance_m <= inflation_m, np.clip(graded, 0, MAX_GRADED_COST), 0)
    costs = np.where(distance_m <= inscribed_m, INSCRIBED_INFLATED_OBSTACLE, costs)
    return np.where(distance_m <= 0.0, LETHAL_OBSTACLE, costs).astype(np.uint8)


def plan_route(name: str, merge: bool = True) -> Route:
    """The world's default route, planned with the planner core's A* on exact-distance costs;
    `merge` keeps only the cells where the direction changes (else every cell centre)."""
    from services.planner.astar import AStarGrid  # the planner core (another room's module)

    world = load_world(name)
    if world.goal is None:
        raise ValueError(f"world {name} has no default goal")
    distance, (ox, oy) = world.distance_field(RESOLUTION_M, max_distance_m=1.5)
    plan_costs = costs_from_distance(distance, MARGIN_M)

    def cell(x: float, y: float) -> tuple[int, int]:
        return int((x - ox) / RESOLUTION_M), int((y - oy) / RESOLUTION_M)

    found = AStarGrid(plan_costs).plan(cell(*world.start[:2]), cell(*world.goal))
    centres = (found.cells + 0.5) * RESOLUTION_M + np.array([ox, oy])
    step = np.diff(found.cells, axis=0)
    turns = [i for i in range(1, len(step)) if (step[i] != step[i - 1]).any()]
    waypoints = centres[[0, *turns, len(centres) - 1]] if merge else centres
    return Route(
        world,
        waypoints,
        float(found.length * RESOLUTION_M),
        CostLookup(plan_costs, RESOLUTION_M, ox, oy),
    )


def drive(route: Route, controller: ControllerName, walker: WalkerKind = "stepping") -> Result:
    sim = Simulator(route.world, SimConfig(walker=walker))
    follower = Follower(FollowerConfig(controller=controller))
    follower.set_costs(route.gate_costs)
    follower.set_path(route.waypoints, sim.time_ns, route.world.name)
    path = Polyline(route.waypoints)
    errors: list[float] = []
    ticks: list[float] = []
    contact_steps = 0
    min_clear = math.inf
    min_feet = math.inf
    state = "following"
    for _ in range(int(TIME_LIMIT_S / sim.config.control_period_s)):
        p = sim.pose()
        t0 = time.perf_counter()
        d = follower.step(Pose(p.x, p.y, p.yaw), sim.time_ns, sim.time_ns)
        ticks.append(time.perf_counter() - t0)
        state = d.state
        if state in ("reached", "blocked"):
            break
        sim.step(*d.twist)
        q = sim.pose()
        errors.append(abs(path.project(q.x, q.y).cross_track_m))
        contact_steps += bool(sim.contacts())
        min_clear = min(min_clear, sim.clearance())
        min_feet = min(min_feet, sim.feet_clearance())
    e = np.asarray(errors)
    q = sim.pose()
    gx, gy = path.end
    return Result(
        controller,
        state,
        sim.time_ns / 1e9,
        float(e.mean()),
        float(np.percentile(e, 95)),
        float(e.max()),
        contact_steps,
        min_clear,
        min_feet,
        math.hypot(q.x - gx, q.y - gy),
        float(np.median(ticks) * 1e6),
    )


def run(report: Report) -> None:
    report.heading("Path tracking in the simulator: thesis PD heading controller vs pursuit")
    report.note(
        f"Simulator core in-process (`sim.core.Simulator`, default `SimConfig` but the walker: "
        f"50 ms lockstep period; stepping: 0.4 s steps, pelvis at 0.95 m, 1 m/s² gait "
        f"setpoint ramp; cylinder: 1 m/s² setpoint ramps, 0.05 s servo lag, 3 cm sway at "
        f"1.5 Hz). Routes: "
        f"each world's default start → goal, planned with `services.planner.astar` on a "
        f"{RESOLUTION_M} m grid of exact obstacle distances (`World.distance_field`) with "
        f"the {MARGIN_M} m margin as its inscribed band; waypoints are the turn points "
        f"(collinear cells merged) or, in one office row, every cell centre. "
        f"The controller runs `services.controller.follower.Follower` with default settings "
        f"(the node's code path); its gate checks the planning cost grid, keeping the "
        f"{BODY_RADIUS_M} m body footprint off lethal cells. Cross-track = distance from "
        f"the body centre to the planned polyline after every period. Targets (issue 7, "
        f"office route, pursuit): mean ≤ {TARGET_MEAN_M * 100:.0f} cm, "
        f"max ≤ {TARGET_MAX_M * 100:.0f} cm, no contacts."
    )
    rows = []
    for name, merge in ROUTES:
        route = plan_route(name, merge)
        for walker in WALKERS:
            for controller in ("heading_pd", "pursuit"):
                rows.append(_row(route, name, merge, walker, controller))
    report.table(
        [
            "world",
            "route",
            "walker",
            "controller",
            "end state",
            "time to goal (s)",
            "mean ct (cm)",
            "p95 ct (cm)",
            "max ct (cm)",
            "contact periods",
            "min clearance (m)",
            "min feet clearance (m)",
            "final error (cm)",
            "tick (µs)",
            "target",
        ],
        rows,
    )
    report.note(
        "Min clearance is from the body centre to the nearest obstacle surface (the body "
        f"itself is {BODY_RADIUS_M} m in radius); min feet clearance from the soles' "
        "outlines (stepping walker). Time to goal is simulated time until the goal checker "
        "reports reached (0.25 m tolerance, tracker settled)."
    )


def _row(
    route: Route, name: str, merge: bool, walker: WalkerKind, controller: ControllerName
) -> list[object]:
    r = drive(route, controller, walker)
    target = ""
    if name == "office" and merge and controller == "pursuit":
        ok = (
            r.mean_ct_m <= TARGET_MEAN_M
            and r.max_ct_m <= TARGET_MAX_M
            and r.contact_steps == 0
            and r.state == "reached"
        )
        target = "met" if ok else "NOT met"
    feet = f"{r.min_feet_clearance_m:.3f}" if math.isfinite(r.min_feet_clearance_m) else "-"
    return [
        name,
        f"{route.length_m:.1f} m / {len(route.waypoints)} "
        + ("turn points" if merge else "cell centres"),
        walker,
        controller,
        r.state,
        f"{r.time_to_goal_s:.1f}",
        f"{r.mean_ct_m * 100:.1f}",
        f"{r.p95_ct_m * 100:.1f}",
        f"{r.max_ct_m * 100:.1f}",
        r.contact_steps,
        f"{r.min_clearance_m:.3f}",
        feet,
        f"{r.final_error_m * 100:.1f}",
        f"{r.tick_us:.0f}",
        target,
    ]
