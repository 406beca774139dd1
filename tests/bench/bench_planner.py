"""Planner benchmarks: A* against pyastar2d and tcod; Table 4.1 among 1055 circles vs OMPL.

A. Grid A*, per query (median of rounds over a batch of far-apart queries), on Moving AI
   512² maps, a 1024² map tiled from one, and inflated random grids 512² / 1024². Ours is the
   exact octile, no-corner-cutting search (prepared grid reused, as the node does per map):
   JPS+ on the uniform-cost Moving AI maps, A* on the graded ones, plain A* as an extra column.
   pyastar2d charges every move the destination weight (diagonal = 1) and cuts corners, an
   easier problem; tcod's Pathfinder + CustomGraph with condition-gated diagonals (costs
   70/99) is the exact no-cut peer.
B. Table 4.1 in the thesis's form: 11 runs (seeds) on a world of 1055 circles (walls of
   overlapping circles, r 0.10–0.60 m, 30 m × 30 m, margin 0.35 m, (1, 1) → (29, 29)), for
   every sampling planner, ours (exact edge checks behind a spatial index) beside OMPL with a
   plain per-state numpy checker (5 cm motion resolution). Cost ÷ optimum uses a
   visibility-graph optimum over circumscribed 32-gons, computed once (a feasible path whose
   exact clearance is checked, so an upper bound within ~0.5 % of the true optimum).
"""

from __future__ import annotations

import math
import statistics
import subprocess
import time
from collections.abc import Callable, Sequence
from typing import Any

import cv2
import numba as nb
import numpy as np
import numpy.typing as npt
import pyastar2d
import tcod.path
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from services.mapper.maps import load_map
from services.planner.astar import AStarGrid, AStarOptions, step_multipliers
from services.planner.errors import PlanningError
from services.planner.sampling import (
    SAMPLING_PLANNERS,
    CircleIndex,
    SamplingOptions,
    _segment_free,
    ompl_planner_class,
    path_clearance,
    plan_among_circles,
)
from tests.bench.harness import Report, Stats, native_ompl_peer, ratio
from tests.support import SHARED_DATA

WEIGHT = 3.0
MARGIN = 0.35
RUNS = 11
LANDMARKS = 16  # ALT landmarks for the repeated-query column
BUDGET_S = 0.25  # the bar: best planner within 5 % of optimal in <= 250 ms
SNAPSHOTS_MS = (50, 100, 250)  # anytime costs compared with native OMPL at these times
NATIVE_PLANNERS = ("rrtconnect", "rrtstar", "informed_rrtstar", "bitstar")


# ------------------------------------------------------------------------------ A. grids
def _inflated_random(n: int, seed: int) -> npt.NDArray[np.uint8]:
    """Random rectangles (~15 % blocked) with Nav2-style inflation: 254, 253 band, graded."""
    rng = np.random.default_rng(seed)
    occ = np.zeros((n, n), np.uint8)
    while occ.mean() < 0.15:
        x, y = rng.integers(0, n, 2)
        w, h = rng.integers(2, n // 24, 2)
        occ[y : y + h, x : x + w] = 1
    d = cv2.distanceTransform((1 - occ).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    costs = np.where(d <= 3.0, 253, np.round(252 * np.exp(-0.5 * (d - 3.0)))).astype(np.uint8)
    costs[occ == 1] = 254
    return costs


def _queries(costs: npt.NDArray[np.uint8], k: int, seed: int) -> list[tuple[Any, Any]]:
    """k far-apart start/goal pairs in the largest passable region."""
    ok = (costs <= 252).astype(np.uint8)
    _, lab, stats, _ = cv2.connectedComponentsWithStats(ok, connectivity=4)
    big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    cells = np.argwhere(lab == big)  # (iy, ix)
    rng = np.random.default_rng(seed)
    n = costs.shape[0]
    out: list[tuple[Any, Any]] = []
    while len(out) < k:
        a, b = cells[rng.integers(len(cells), size=2)]
        if np.abs(a - b).max() > 0.6 * n:
            out.append(((int(a[1]), int(a[0])), (int(b[1]), int(b[0]))))
    return out


def _tcod_graph(mult: npt.NDArray[np.float32]) -> tcod.path.CustomGraph:
    cost = np.where(mult > 0, np.round(100 * mult), 0).astype(np.int32)
    ok = cost > 0
    graph = tcod.path.CustomGraph(cost.shape)
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        graph.add_edge((dy, dx), 70, cost=cost)
    h, w = cost.shape
    for dy in (-1, 1):
        for dx in (-1, 1):
            ys = slice(max(0, -dy), h - max(0, dy))
            xs = slice(max(0, -dx), w - max(0, dx))
            side_y = np.zeros_like(ok)
            side_x = np.zeros_like(ok)
            side_y[ys, :] = ok[slice(max(0, dy), h + min(0, dy)), :]  # (y + dy, x)
            side_x[:, xs] = ok[:, slice(max(0, dx), w + min(0, dx))]  # (y, x + dx)
            cond = side_y & side_x
            graph.add_edge((dy, dx), 99, cost=cost, condition=cond.astype(np.int8))
    graph.set_heuristic(cardinal=70, diagonal=99)
    return graph


def _interleaved(fns: dict[str, Callable[[], Any]], rounds: int = 5) -> dict[str, Stats]:
    """Wall times of each callable, one call of each per round (after one warm-up call each),
    so that a load change on this shared machine hits every contender alike."""
    for fn in fns.values():
        fn()
    samples: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            samples[name].append(time.perf_counter() - t0)
    return {name: Stats(tuple(v)) for name, v in samples.items()}


def _prep_ms(costs: npt.NDArray[np.uint8], opts: AStarOptions) -> float:
    """Median wall time of preparing `costs` for queries (JIT code already loaded)."""
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        AStarGrid(costs, opts)
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def _grid_section(report: Report) -> None:
    maps: list[tuple[str, npt.NDArray[np.uint8]]] = []
    movingai = SHARED_DATA / "movingai"
    for name in ("random512-40-0", "8room_000"):
        occ = load_map(movingai / f"{name}.map", 1.0).occupied()
        maps.append((f"{name} (512²)", np.where(occ, 254, 0).astype(np.uint8)))
        if name == "8room_000":
            maps.append(("8room_000 tiled (1024²)", np.tile(maps[-1][1], (2, 2))))
    maps.append(("inflated random 512²", _inflated_random(512, 1)))
    maps.append(("inflated random 1024²", _inflated_random(1024, 2)))
    # load the JIT code (numba cache) once, so that `prep` is the per-map work only
    for warm in (np.zeros((4, 4), np.uint8), np.array([[0, 100], [50, 0]], np.uint8)):
        AStarGrid(warm, AStarOptions(weight=WEIGHT)).plan((0, 0), (1, 1))
    rows = []
    ours_ms: dict[str, tuple[str, float, float]] = {}  # label -> (search, ms/query, path cells)
    for label, costs in maps:
        opts = AStarOptions(weight=WEIGHT)
        prep_ms = _prep_ms(costs, opts)
        ours = AStarGrid(costs, opts)
        plain = AStarGrid(costs, opts, jump_points=False)
        t0 = time.perf_counter()
        ours_alt = AStarGrid(costs, opts)
        ours_alt.add_landmarks(LANDMARKS)
        alt_prep_ms = (time.perf_counter() - t0) * 1e3
        qs = _queries(costs, 8, 0)
        mult = step_multipliers(costs, opts)
        weights = np.where(mult > 0, mult, np.inf).astype(np.float32)
        graph = _tcod_graph(mult)

        def run_ours(grid: AStarGrid = ours, qs: list[Any] = qs) -> None:
            for s, g in qs:
                grid.plan(s, g)

        def run_plain(grid: AStarGrid = plain, qs: list[Any] = qs) -> None:
            for s, g in qs:
                grid.plan(s, g)

        def run_alt(grid: AStarGrid = ours_alt, qs: list[Any] = qs) -> None:
            for s, g in qs:
                grid.plan(s, g)

        def run_pyastar(w: npt.NDArray[np.float32] = weights, qs: list[Any] = qs) -> None:
            for s, g in qs:
                pyastar2d.astar_path(w, (s[1], s[0]), (g[1], g[0]), allow_diagonal=True)

        def run_tcod(graph: Any = graph, qs: list[Any] = qs) -> None:
            for s, g in qs:
                pf = tcod.path.Pathfinder(graph)
                pf.add_root((s[1], s[0]))
                pf.path_to((g[1], g[0]))

        st = _interleaved(
            {
                "ours": run_ours,
                "plain": run_plain,
                "alt": run_alt,
                "pyastar2d": run_pyastar,
                "tcod": run_tcod,
            }
        )
        per_q = {k: Stats(tuple(x / len(qs) for x in v.samples)) for k, v in st.items()}
        # exactness: JPS+, plain A* and ALT agree on every query (same graph, same optimum)
        found = [(ours.plan(s, g), plain.plan(s, g), ours_alt.plan(s, g)) for s, g in qs]
        for a, b, c in found:
            if not (
                abs(a.cost - b.cost) <= 1e-9 * b.cost and abs(c.cost - b.cost) <= 1e-9 * b.cost
            ):
                raise AssertionError(f"{label}: costs differ: {a.cost} {b.cost} {c.cost}")
        expanded = statistics.fmean(a.expansions for a, _, _ in found)
        search = "JPS+" if ours._jump is not None else "A*"
        ours_ms[label] = (
            search,
            per_q["ours"].median * 1e3,
            statistics.fmean(b.cost for _, b, _ in found),
        )
        # agreement: our cost vs tcod's (same rules, integer-rounded costs)
        s, g = qs[0]
        ours_cost = found[0][0].cost
        pf = tcod.path.Pathfinder(graph)
        pf.add_root((s[1], s[0]))
        tp = pf.path_to((g[1], g[0]))
        steps = np.abs(np.diff(tp, axis=0)).sum(axis=1)
        tcod_cost = float(
            np.sum(np.where(steps == 2, math.sqrt(2), 1.0) * mult[tp[1:, 0], tp[1:, 1]])
        )
        rows.append(
            [
                label,
                per_q["ours"].ms(),
                per_q["pyastar2d"].ms(),
                per_q["tcod"].ms(),
                ratio(per_q["ours"], per_q["pyastar2d"]),
                ratio(per_q["ours"], per_q["tcod"]),
                f"{prep_ms:.1f}",
                f"{search} ({expanded:.0f})",
                per_q["plain"].ms(),
                ratio(per_q["plain"], per_q["pyastar2d"]),
                per_q["alt"].ms(),
                ratio(per_q["alt"], per_q["pyastar2d"]),
                f"{alt_prep_ms:.0f}",
                f"{tcod_cost / ours_cost:.5f}",
            ]
        )
    report.heading("A. Grid A*: ms per query (median, min–max over 5 rounds of 8 queries)")
    report.note(
        f"Step cost = length × (1 + {WEIGHT}·c/252) on inflated grids, length on Moving AI maps; "
        "ratios = peer median ÷ ours (> 1: ours faster); every contender is timed once per "
        "round, in turn. `ours` = `AStarGrid(costs).plan`: JPS+ over precomputed jump tables "
        "where every passable cell costs the same (the Moving AI maps), A* elsewhere; both "
        "exact (same optimal cost as `ours, A* only`, checked on every query). `prep` = our "
        "one-off grid preparation per map, O(cells) (multipliers, successor masks or jump "
        "tables; median of 3, not in the query time; the node caches it per map). `search "
        "(expanded)` = nodes taken off the open list per query (jump points for JPS+). "
        "`tcod ÷ ours cost` = tcod's path under our exact costs ÷ our optimal cost (≥ 1; tcod "
        "rounds costs to integers). `ours + ALT`: A* with landmark bounds added to the octile "
        "heuristic, prepared once per map (a Dijkstra per landmark; worth it for many queries "
        "on one map)."
    )
    report.table(
        [
            "map",
            "ours",
            "pyastar2d",
            "tcod no-cut",
            "vs pyastar2d",
            "vs tcod",
            "prep ms",
            "search (expanded)",
            "ours, A* only",
            "A* only vs pyastar2d",
            f"ours + ALT ({LANDMARKS} landmarks)",
            "ALT vs pyastar2d",
            "ALT prep ms",
            "tcod ÷ ours cost",
        ],
        rows,
    )
    _record_note(report, ours_ms)


# Published per-query figures of the Grid-Based Path Planning Competition's optimal entries:
# the 2023 classic track's evaluation statistics (256 000 queries over the competition's map
# set, mean optimal path 1062.6 cells), as the archive of entries (gppc-dev/algorithm-archive)
# reports them: (entry, sum of query times s). The competition is described in Sturtevant et
# al., "The Grid-Based Path Planning Competition: 2014 Entries and Results", SoCS 2015.
GPPC_2023: tuple[tuple[str, float], ...] = (
    ("Subgoal graphs (Uras, Koenig & Hernández 2013)", 59.733),
    ("Warthog JPS+ (Harabor & Grastien 2014)", 134.343),
    ("Warthog JPS2, no preprocessing", 202.301),
    ("Warthog A* (baseline)", 23034.600),
)
GPPC_QUERIES = 256_000
GPPC_MEAN_PATH = 1062.6  # cells


def _record_note(report: Report, ours: dict[str, tuple[str, float, float]]) -> None:
    report.note(
        "**Against the record.** The Grid-Based Path Planning Competition (GPPC; Sturtevant "
        "et al., SoCS 2015, for the 2014 round) measures optimal 8-connected, no-corner-cutting "
        "search on Moving AI benchmark maps. Its fastest optimal entries, per query (2023 classic "
        "track, 256 000 queries, mean path 1062.6 cells, the competition's own machine): "
        + "; ".join(f"{name} {t / GPPC_QUERIES * 1e3:.3f} ms" for name, t in GPPC_2023)
        + ". Ours on this machine, Python process, per query (the query sets differ: these "
        "are 8 far-apart queries per map, not the GPPC scenarios, so only the order of "
        "magnitude compares): "
        + "; ".join(
            f"{label} {search} {ms:.3f} ms (mean optimal cost {cells:.0f})"
            for label, (search, ms, cells) in ours.items()
        )
        + " (cost = path length in cells on the uniform maps). The inflated grids are what "
        "missions plan on (graded costs, so A*, not JPS+: jump "
        "points need uniform costs); the GPPC has no graded-cost track."
    )


# ------------------------------------------------------------------------------ B. circles
def circle_world(
    n: int = 1055, size: float = 30.0, seed: int = 0
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Walls made of overlapping circles (r 0.10–0.60 m), start/goal corners kept clear."""
    rng = np.random.default_rng(seed)
    s, g = np.array([1.0, 1.0]), np.array([size - 1.0, size - 1.0])
    cs: list[npt.NDArray[np.float64]] = []
    rs: list[float] = []
    while len(cs) < n:
        p = rng.uniform(0, size, 2)
        a = rng.uniform(0, math.pi)
        length = rng.uniform(1.5, 7.0)
        for t in np.linspace(0, length, max(2, int(length / 0.2))):
            q = p + t * np.array([math.cos(a), math.sin(a)])
            r = float(rng.uniform(0.10, 0.60))
            if not (0 <= q[0] <= size and 0 <= q[1] <= size):
                continue
            if min(np.hypot(*(q - s)), np.hypot(*(q - g))) < r + MARGIN + 0.3:
                continue
            cs.append(q)
            rs.append(r)
    return np.array(cs[:n]), np.array(rs[:n])


@nb.njit(cache=True)
def _visibility_dijkstra(
    pts: npt.NDArray[np.float64],
    prev_pt: npt.NDArray[np.float64],
    next_pt: npt.NDArray[np.float64],
    is_poly: npt.NDArray[np.bool_],
    data: npt.NDArray[np.float64],
    first: npt.NDArray[np.int64],
    items: npt.NDArray[np.int32],
    meta: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """O(V²) Dijkstra on the implicit visibility graph from node 0 (edges: bitangent + free)."""
    n = pts.shape[0]
    dist = np.full(n, np.inf)
    parent = np.full(n, -1, np.int64)
    done = np.zeros(n, np.bool_)
    dist[0] = 0.0
    for _ in range(n):
        u = -1
        best = np.inf
        for i in range(n):
            if not done[i] and dist[i] < best:
                best = dist[i]
                u = i
        if u < 0:
            break
        done[u] = True
        if u == 1:
            break
        ux, uy = pts[u, 0], pts[u, 1]
        for v in range(n):
            if done[v]:
                continue
            vx, vy = pts[v, 0], pts[v, 1]
            dx, dy = vx - ux, vy - uy
            d = math.sqrt(dx * dx + dy * dy)
            if dist[u] + d >= dist[v]:
                continue
            # shortest paths leave/enter polygons tangentially: both polygon neighbours of an
            # endpoint lie on the same side of the edge's line
            ok = True
            for w, px, py, qx, qy in (
                (u, prev_pt[u, 0], prev_pt[u, 1], next_pt[u, 0], next_pt[u, 1]),
                (v, prev_pt[v, 0], prev_pt[v, 1], next_pt[v, 0], next_pt[v, 1]),
            ):
                if is_poly[w]:
                    c1 = dx * (py - uy) - dy * (px - ux)
                    c2 = dx * (qy - uy) - dy * (qx - ux)
                    if c1 * c2 < -1e-12:
                        ok = False
            if not ok:
                continue
            if _segment_free(ux, uy, vx, vy, data, first, items, meta):
                dist[v] = dist[u] + d
                parent[v] = u
    return dist, parent


def optimum(
    centers: npt.NDArray[np.float64], radii: npt.NDArray[np.float64], size: float, k: int = 32
) -> tuple[float, npt.NDArray[np.float64]]:
    """Shortest strictly safe path (1,1)→(size-1,size-1) around circumscribed k-gons."""
    index = CircleIndex(centers, radii, MARGIN, (0.0, 0.0, size, size))
    ang = 2 * math.pi * np.arange(k) / k
    rad = (radii + MARGIN) / math.cos(math.pi / k) + 1e-9
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    verts = centers[:, None, :] + rad[:, None, None] * ring[None]
    prev_v = np.roll(verts, 1, axis=1)
    next_v = np.roll(verts, -1, axis=1)
    flat, fp, fn = verts.reshape(-1, 2), prev_v.reshape(-1, 2), next_v.reshape(-1, 2)
    keep = np.array(
        [index.inside_bounds(x, y) and index.point_free(x, y) for x, y in flat], dtype=bool
    )
    ends = np.array([[1.0, 1.0], [size - 1.0, size - 1.0]])
    pts = np.vstack([ends, flat[keep]])
    prev_pt = np.vstack([ends, fp[keep]])
    next_pt = np.vstack([ends, fn[keep]])
    is_poly = np.r_[False, False, np.ones(int(keep.sum()), bool)]
    dist, parent = _visibility_dijkstra(
        pts, prev_pt, next_pt, is_poly, index.data, index.first, index.items, index.meta
    )
    path = [1]
    while path[-1] != 0:
        path.append(int(parent[path[-1]]))
    wp = pts[path[::-1]]
    return float(dist[1]), wp


def _peer_solve(
    centers: npt.NDArray[np.float64],
    radii: npt.NDArray[np.float64],
    planner: str,
    seed: int,
    size: float,
    cap_s: float,
) -> tuple[float | None, float, int, int]:
    """OMPL with a plain per-state numpy checker: (first-solution s, cost, waypoints, iters)."""
    cx, cy, rr = centers[:, 0].copy(), centers[:, 1].copy(), (radii + MARGIN) ** 2

    def valid(s: Any) -> bool:
        x, y = s[0], s[1]
        return bool(np.all((cx - x) ** 2 + (cy - y) ** 2 > rr))

    ou.RNG.setSeed(seed + 1)
    space = ob.RealVectorStateSpace(2)
    space.setBounds(0.0, size)
    ss = og.SimpleSetup(space)
    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(0.05 / space.getMaximumExtent())
    a, b = space.allocState(), space.allocState()
    a[0], a[1], b[0], b[1] = 1.0, 1.0, size - 1.0, size - 1.0
    ss.setStartAndGoalStates(a, b)
    ss.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    p = ompl_planner_class(planner)(si)  # the same OMPL classes; only the checker differs
    if hasattr(p, "setRange"):
        p.setRange(SamplingOptions().range_m)
    ss.setPlanner(p)
    ss.setup()
    t0 = time.perf_counter()
    polls = 0
    has_cost = planner in ("rrtstar", "informed_rrtstar", "bitstar")

    def done() -> bool:
        nonlocal polls
        polls += 1
        if has_cost and math.isfinite(p.bestCost().value()):
            return True
        return time.perf_counter() - t0 > cap_s

    if planner == "prmstar":
        ss.solve(BUDGET_S)
    else:
        ss.solve(ob.PlannerTerminationCondition(done))
    t = time.perf_counter() - t0
    if not ss.haveExactSolutionPath():
        return None, math.nan, 0, polls
    path = ss.getSolutionPath()
    iters = int(p.numIterations()) if has_cost else polls
    return (None if planner == "prmstar" else t), path.length(), path.getStateCount(), iters


def _mean(values: Sequence[float | None]) -> str:
    xs = [x for x in values if x is not None and math.isfinite(x)]
    return f"{statistics.fmean(xs):.3f}" if xs else "-"


def _median_ms(xs: Sequence[float | None]) -> str:
    ys = [x for x in xs if x is not None]
    return f"{1e3 * statistics.median(ys):.1f}" if ys else "-"


def _circle_section(
    report: Report,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float]:
    size = 30.0
    centers, radii = circle_world()
    t0 = time.perf_counter()
    l_opt, wp_opt = optimum(centers, radii, size)
    opt_s = time.perf_counter() - t0
    opt_clear = path_clearance(wp_opt, centers, radii)
    index = CircleIndex(centers, radii, MARGIN, (0.0, 0.0, size, size))
    labels, _ = index.raster_regions()
    free_frac = float(np.mean(labels > 0))
    rows_first, rows_budget, rows_peer = [], [], []
    for planner in SAMPLING_PLANNERS:
        first: list[float | None] = []
        first_cost, first_wp, first_it = [], [], []
        b_cost, b_wp, b_it, b_ms = [], [], [], []
        b_fail = 0
        for seed in range(RUNS):
            if planner != "prmstar":
                try:
                    r = plan_among_circles(
                        index,
                        (1.0, 1.0),
                        (size - 1, size - 1),
                        SamplingOptions(
                            planner=planner, seed=seed, time_limit_s=5.0, stop_at_first=True
                        ),
                    )
                except PlanningError:
                    first.append(None)
                else:
                    first.append((r.first_solution_ms or r.planning_time_ms) / 1e3)
                    first_cost.append(r.raw_length_m)
                    first_wp.append(len(r.raw_waypoints))
                    first_it.append(r.iterations)
            try:
                rb = plan_among_circles(
                    index,
                    (1.0, 1.0),
                    (size - 1, size - 1),
                    SamplingOptions(planner=planner, seed=seed, time_limit_s=BUDGET_S),
                )
            except PlanningError:
                b_fail += 1
                continue
            b_cost.append(rb.length_m)
            b_wp.append(len(rb.waypoints))
            b_it.append(rb.iterations)
            b_ms.append(rb.total_time_ms)
        rows_first.append(
            [
                planner,
                f"{sum(x is not None for x in first)}/{RUNS}" if planner != "prmstar" else "-",
                _median_ms(first),
                _mean([x * 1e3 for x in first if x is not None]),
                len(centers),
                _mean(first_wp),
                _mean(first_cost),
                _mean(first_it),
                MARGIN,
            ]
        )
        rows_budget.append(
            [
                planner,
                f"{RUNS - b_fail}/{RUNS}",
                f"{statistics.median(b_ms):.1f}",
                _mean(b_wp),
                _mean(b_cost),
                f"{statistics.median(b_cost) / l_opt:.4f}",
                f"{max(b_cost) / l_opt:.4f}",
                _mean(b_it),
            ]
        )
        peer_first: list[float | None] = []
        peer_cost, peer_wp = [], []
        for seed in range(RUNS):
            t, c, nwp, _ = _peer_solve(centers, radii, planner, seed, size, cap_s=3.0)
            peer_first.append(t)
            peer_cost.append(c)
            peer_wp.append(nwp)
        ours_med = [x for x in first if x is not None]
        peer_med = [x for x in peer_first if x is not None]
        speed = (
            f"{statistics.median(peer_med) / statistics.median(ours_med):.1f}×"
            if ours_med and peer_med
            else "-"
        )
        rows_peer.append(
            [
                planner,
                f"{sum(math.isfinite(c) for c in peer_cost)}/{RUNS}",
                _median_ms(peer_first),
                _median_ms(first),
                speed,
                _mean(peer_cost),
                _mean([w for w, c in zip(peer_wp, peer_cost, strict=True) if math.isfinite(c)]),
            ]
        )
    report.heading("B. Table 4.1 among circles (11 runs, seeds 0–10)")
    report.note(
        f"World: {len(centers)} circles (walls of overlapping circles, r 0.10–0.60 m), "
        f"{size:.0f} m × {size:.0f} m, margin {MARGIN} m, (1, 1) → (29, 29); raster free "
        f"fraction {free_frac:.3f}. Optimum L* ≤ {l_opt:.3f} m (visibility graph over "
        f"circumscribed 32-gons, {len(wp_opt)} waypoints, exact clearance {opt_clear:.4f} m, "
        f"computed once in {opt_s:.1f} s). Thesis (RRT*, reported): 197.6 s, 1055 obstacles, "
        "4.36 waypoints, 25.41 m, 348.2 iterations, 0.35 m."
    )
    report.note(
        "**First solution** (ours, stop at the first exact solution; cost/waypoints are the "
        "raw planner path; PRM* cannot report its first solution):"
    )
    report.table(
        [
            "planner",
            "solved",
            "median time (ms)",
            "mean time (ms)",
            "# of obs.",
            "# of waypoints",
            "cost (m)",
            "# of iterations",
            "safety margin (m)",
        ],
        rows_first,
    )
    report.note(
        f"**{BUDGET_S * 1e3:.0f} ms budget** (ours, anytime planners use all of it; RRT and "
        "RRT-Connect stop at their first solution; simplified, exact clearance kept):"
    )
    report.table(
        [
            "planner",
            "solved",
            "median total ms",
            "# of waypoints",
            "mean cost (m)",
            "median cost ÷ opt",
            "worst cost ÷ opt",
            "# of iterations",
        ],
        rows_budget,
    )
    report.note(
        "**Beside OMPL with a plain per-state numpy checker** (5 cm motion checks, same seeds, "
        "same range 3 m, first solution capped at 3 s; PRM*: 250 ms budget):"
    )
    report.table(
        [
            "planner",
            "peer solved",
            "peer median first (ms)",
            "ours median first (ms)",
            "speed-up",
            "peer mean cost (m)",
            "peer mean waypoints",
        ],
        rows_peer,
    )
    return centers, radii, l_opt


# ------------------------------------------------------------------------------ C. native OMPL
class _NativePeer:
    """`native/ompl_peer` on the bench's world: one query per line over a pipe."""

    def __init__(self, centers: npt.NDArray[np.float64], radii: npt.NDArray[np.float64]) -> None:
        self.exe, self.version = native_ompl_peer()
        world = self.exe.parent / "table41_world.txt"
        lines = [f"30.0 {MARGIN!r} {len(centers)}"]
        lines += [
            f"{float(x)!r} {float(y)!r} {float(r)!r}"
            for (x, y), r in zip(centers, radii, strict=True)
        ]
        world.write_text("\n".join(lines) + "\n")
        self.proc = subprocess.Popen(
            [str(self.exe), str(world)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )

    def query(self, planner: str, seed: int, budget_s: float) -> dict[str, float]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(f"{planner} {seed} {budget_s}\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"native OMPL peer exited ({self.proc.poll()})")
        return {k: float(v) for k, v in (kv.split("=") for kv in line.split()) if k != "status"}

    def close(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        self.proc.wait(timeout=10)


def _cost_at(trace: Sequence[tuple[float, float]], ms: float) -> float:
    """The best raw cost held `ms` after the solve began (inf before the first solution)."""
    held = math.inf
    for t, c in trace:
        if t <= ms:
            held = min(held, c)
    return held


def _median_ratio(costs: Sequence[float], l_opt: float) -> str:
    """Median cost ÷ optimum over runs, unsolved runs counted as infinite (`-` if most are)."""
    m = statistics.median(costs)
    return f"{m / l_opt:.4f}" if math.isfinite(m) else "-"


def _native_section(
    report: Report, centers: npt.NDArray[np.float64], radii: npt.NDArray[np.float64], l_opt: float
) -> None:
    size = 30.0
    index = CircleIndex(centers, radii, MARGIN, (0.0, 0.0, size, size))
    index.connected((1.0, 1.0), (size - 1, size - 1))  # the raster check, once per map
    for planner in NATIVE_PLANNERS:  # load (or compile) the JIT code before timing
        plan_among_circles(
            index, (1.0, 1.0), (size - 1, size - 1), SamplingOptions(planner, time_limit_s=60.0)
        )
    peer = _NativePeer(centers, radii)
    rows_first, rows_cost = [], []
    bars: dict[str, tuple[float, float]] = {}
    try:
        for planner in NATIVE_PLANNERS:
            ours: list[dict[str, Any]] = []
            native: list[dict[str, float]] = []
            for seed in range(RUNS):

                def run_ours(seed: int = seed, planner: str = planner) -> dict[str, Any]:
                    r = plan_among_circles(
                        index,
                        (1.0, 1.0),
                        (size - 1, size - 1),
                        SamplingOptions(planner=planner, seed=seed, time_limit_s=BUDGET_S),
                    )
                    trace = r.cost_trace
                    return {
                        "first_ms": r.first_solution_ms,
                        "first_cost": trace[0][1],
                        "costs": [_cost_at(trace, t) for t in SNAPSHOTS_MS],
                    }

                # interleaved, and the order alternates, so load hits both sides alike
                if seed % 2 == 0:
                    ours.append(run_ours())
                    native.append(peer.query(planner, seed, BUDGET_S))
                else:
                    native.append(peer.query(planner, seed, BUDGET_S))
                    ours.append(run_ours())
            n_first = [n["first_ms"] for n in native if n["solved"] and n["first_ms"] >= 0]
            o_first = [o["first_ms"] for o in ours if o["first_ms"] is not None]
            o_med = statistics.median(o_first) if o_first else math.nan
            n_med = statistics.median(n_first) if n_first else math.nan
            rows_first.append(
                [
                    planner,
                    f"{len(o_first)}/{RUNS}",
                    f"{len(n_first)}/{RUNS}",
                    f"{o_med:.2f}",
                    f"{n_med:.2f}",
                    f"{n_med / o_med:.2f}×",
                    _mean([o["first_cost"] for o in ours]),
                    _mean([n["first_cost"] for n in native if n["solved"]]),
                    f"{statistics.fmean(n['iterations'] for n in native):.0f}",
                ]
            )
            row = [planner]
            for k, t in enumerate(SNAPSHOTS_MS):
                oc = [o["costs"][k] for o in ours]
                nc = [n[f"cost_{t}"] if math.isfinite(n[f"cost_{t}"]) else math.inf for n in native]
                row += [
                    f"{sum(map(math.isfinite, oc))}/{sum(map(math.isfinite, nc))}",
                    _median_ratio(oc, l_opt),
                    _median_ratio(nc, l_opt),
                ]
                if t == 100:
                    bars[planner] = (statistics.median(oc), statistics.median(nc))
            rows_cost.append(row)
    finally:
        peer.close()
    report.heading("C. Beside native OMPL: a C++ program with an exact circle checker")
    report.note(
        f"`tests/bench/native/ompl_peer.cpp`, built by the bench with g++ -O2 against Debian's "
        f"`libompl-dev` {peer.version} (the `ompl` 2.0.1 wheel ships `libompl.so` but no headers, "
        "and no source distribution of it is reachable here, so the identical library cannot "
        "be linked). Its checker is the same spatial hash over the inflated circles and the "
        "same exact segment-to-circle distance as ours (`ob::StateValidityChecker` + "
        "`ob::MotionValidator` in C++, no Python anywhere); OMPL's default settings otherwise, "
        "range 3 m for the RRT family, the same 11 seeds (different random streams: the two "
        "sides do not draw the same samples). Per seed, ours and native run one after the "
        "other in alternating order, each one 250 ms anytime run (RRT-Connect stops at its "
        "first solution); first-solution time is taken in that run (time from the start of "
        "solve to the first exact solution), costs are the raw planner path held at 50, 100 "
        "and 250 ms. Ratio = native median ÷ ours (> 1: ours faster)."
    )
    report.table(
        [
            "planner",
            "ours solved",
            "native solved",
            "ours median first (ms)",
            "native median first (ms)",
            "native ÷ ours",
            "ours mean first cost (m)",
            "native mean first cost (m)",
            "native mean iterations",
        ],
        rows_first,
    )
    report.note(
        f"Anytime cost (raw path, median over 11 runs ÷ optimum {l_opt:.3f} m; `solved` = "
        "runs with a solution by then, ours/native; `-` = most runs unsolved by then):"
    )
    headers = ["planner"]
    for t in SNAPSHOTS_MS:
        headers += [f"solved @{t} ms", f"ours ÷ opt @{t} ms", f"native ÷ opt @{t} ms"]
    report.table(headers, rows_cost)
    ours_b, native_b = bars["bitstar"]
    best_name = min(bars, key=lambda p: bars[p][0])
    report.note(
        "Bars: first solution ≤ native for RRT-Connect, RRT*, BIT*: "
        + ", ".join(
            f"{r[0]} {'met' if float(r[3]) <= float(r[4]) else 'NOT met'}"
            for r in rows_first
            if r[0] in ("rrtconnect", "rrtstar", "bitstar")
        )
        + f". Cost at 100 ms ≤ native BIT*'s ({native_b:.3f} m median): ours BIT* "
        f"{ours_b:.3f} m ({'met' if ours_b <= native_b else 'NOT met'}); our best at 100 ms "
        f"is {best_name}, {bars[best_name][0]:.3f} m."
    )


def run(report: Report) -> None:
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    _grid_section(report)
    centers, radii, l_opt = _circle_section(report)
    _native_section(report, centers, radii, l_opt)
