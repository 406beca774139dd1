"""`footpath plan`: plan offline on a map file, or check A* against Moving AI scenarios.

    footpath plan --map maze.map --start 1.5,1.5 --goal 30.5,20.5 --planner astar --json
    footpath plan --map map.yaml --start 2,3 --goal 9,4 --planner rrtstar --margin 0.4 \\
        --seed 7 --time-limit 1 --png path.png
    footpath plan --scen ../shared/data/movingai/arena.map.scen --json

Single query: the map's cost grid (A*) or circle set (sampling planners) is built with the
mapper's safety settings and the given margin; start and goal are map-frame metres. `--json`
prints one object with `status`, `message`, `planner`, `cost`, `length_m`, `waypoints`
(`[[x, y], ...]`, m, map frame), `planning_time_ms`, `iterations`, `min_clearance_m`. A failed
plan still prints its status and message and exits 1.

`--scen FILE.scen` (map: `--map`, or FILE without `.scen`): A* with no inflation and weight 0
on the Moving AI grid for every scenario, compared with the listed optimal length to the
file's printed precision (one unit in the last digit, as the files truncate, plus 1e-8
relative, as some were written with √2 rounded to 8 digits). `--json` prints
`scenarios`, `matched`, `max_abs_error`, `median_ms`, `mean_ms`, `total_s`, `mismatches`
(first 20), `landmarks`, `preprocess_s`; times are per query, in-process, after a JIT
warm-up and the one-off landmark preparation.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from proto.messages import PlannerName
from services.mapper.maps import GridMap, load_map
from services.mapper.products import SafetySettings, build_circles, build_costs
from services.planner.astar import AStarGrid, AStarOptions, occupancy_to_costs
from services.planner.errors import InvalidRequest, PlanningError
from services.planner.plan import GRID_PLANNERS, GridFrame, PlanOutcome, plan_astar, plan_circles
from services.planner.sampling import SAMPLING_PLANNERS, CircleIndex, SamplingOptions
from services.runtime.config import stack_robot

PLANNERS: tuple[str, ...] = PlannerName.__args__  # type: ignore[attr-defined]


def _point(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y in metres, got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"point {text!r} must be finite")
    return x, y


def register(sub: Any) -> None:
    p = sub.add_parser(
        "plan",
        help="plan a path offline on a map file, or run Moving AI scenarios",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--map", type=Path, help="map file (ROS YAML, Moving AI .map, image, .npy)")
    p.add_argument("--resolution", type=float, default=None, help="cell size, m (images, .npy)")
    p.add_argument("--start", type=_point, help="X,Y in metres, map frame")
    p.add_argument("--goal", type=_point, help="X,Y in metres, map frame")
    p.add_argument("--planner", choices=PLANNERS, default="astar")
    p.add_argument("--margin", type=float, help="safety margin, m (default: the [robot] table's)")
    p.add_argument("--weight", type=float, default=3.0, help="A* graded-cost weight (3)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--time-limit", type=float, default=1.0, help="sampling budget, s (1)")
    p.add_argument("--max-iterations", type=int, default=0, help="sampling budget (0 = time)")
    p.add_argument("--range", type=float, default=3.0, help="RRT-family step, m (3)")
    p.add_argument("--scen", type=Path, help="Moving AI .scen file: run every scenario")
    p.add_argument(
        "--landmarks", type=int, default=16, help="--scen: ALT landmarks per map (16; 0 = off)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--png", type=Path, help="write a picture of the map and path")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if args.scen is not None:
        return _run_scen(args)
    if args.map is None or args.start is None or args.goal is None:
        raise InvalidRequest("a single query needs --map, --start and --goal (or use --scen)")
    grid = load_map(args.map, args.resolution)
    report: dict[str, Any]
    try:
        outcome, picture = plan_on_map(grid, args)
        report = outcome_report(outcome)
        code = 0
    except PlanningError as exc:
        report = {"status": exc.status, "message": str(exc), "planner": args.planner}
        picture, code = None, 1
    if args.png is not None:
        _write_png(args.png, grid, picture, args)
    if args.json:
        print(json.dumps(report))
    elif code == 0:
        print(
            f"{report['status']}: {report['planner']} {report['length_m']:.3f} m "
            f"(cost {report['cost']:.3f}), {len(report['waypoints'])} waypoints, "
            f"{report['planning_time_ms']:.2f} ms, {report['iterations']} iterations, "
            f"min clearance {report['min_clearance_m']:.3f} m"
        )
    else:
        print(f"{report['status']}: {report['message']}", file=sys.stderr)
    return code


def outcome_report(o: PlanOutcome) -> dict[str, Any]:
    """The stable JSON names of a single query (scripts rely on them)."""
    clearance = o.min_clearance_m if math.isfinite(o.min_clearance_m) else None
    return {
        "status": "ok",
        "message": "",
        "planner": o.planner,
        "cost": o.cost,
        "length_m": o.length_m,
        "waypoints": [[float(x), float(y)] for x, y in o.waypoints],
        "planning_time_ms": o.planning_time_ms,
        "iterations": o.iterations,
        "min_clearance_m": clearance,
    }


def grid_frame(grid: GridMap) -> GridFrame:
    h, w = grid.occupancy.shape
    return GridFrame(grid.resolution_m, grid.origin_x, grid.origin_y, grid.origin_yaw, w, h)


def grid_bounds(frame: GridFrame) -> tuple[float, float, float, float]:
    corners = frame.cell_centers(
        np.array(
            [
                [-0.5, -0.5],
                [frame.width - 0.5, -0.5],
                [-0.5, frame.height - 0.5],
                [frame.width - 0.5, frame.height - 0.5],
            ]
        )
    )
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def plan_on_map(
    grid: GridMap, args: argparse.Namespace
) -> tuple[PlanOutcome, tuple[npt.NDArray[np.float64], Any]]:
    """Plan one query on a loaded map; returns the outcome and what to draw (path, circles)."""
    robot = stack_robot()
    if args.margin is None:
        args.margin = robot.safety_margin_m
    settings = SafetySettings(margin_m=args.margin, inscribed_radius_m=robot.footprint_radius_m)
    frame = grid_frame(grid)
    if args.planner in GRID_PLANNERS:
        costs = build_costs(grid, settings)
        opts = AStarOptions(
            weight=args.weight, variant="thesis" if args.planner == "astar_thesis" else "strict"
        )
        o = plan_astar(costs, frame, args.start, args.goal, opts, planner=args.planner)
        return o, (o.waypoints, None)
    centers, radii = build_circles(grid, settings)
    index = CircleIndex(centers, radii, args.margin, grid_bounds(frame))
    opts2 = SamplingOptions(
        planner=args.planner,
        margin_m=args.margin,
        seed=args.seed,
        time_limit_s=args.time_limit,
        max_iterations=args.max_iterations,
        range_m=args.range,
    )
    o = plan_circles(index, args.start, args.goal, opts2)
    return o, (o.waypoints, (centers, radii))


def _write_png(out: Path, grid: GridMap, picture: Any, args: argparse.Namespace) -> None:
    occ = grid.occupancy[::-1]  # image rows run top down; grid row 0 is the bottom
    img = np.full((*occ.shape, 3), 255, np.uint8)
    img[occ < 0] = (160, 160, 160)
    img[occ >= 50] = (0, 0, 0)
    scale = max(1, 800 // max(occ.shape))
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    frame = grid_frame(grid)
    h = occ.shape[0]

    def px(xy: npt.NDArray[np.float64]) -> npt.NDArray[np.int32]:
        c, s = math.cos(frame.origin_yaw), math.sin(frame.origin_yaw)
        dx, dy = xy[:, 0] - frame.origin_x, xy[:, 1] - frame.origin_y
        gx = (c * dx + s * dy) / frame.resolution_m
        gy = (-s * dx + c * dy) / frame.resolution_m
        return np.column_stack([gx * scale, (h - gy) * scale]).astype(np.int32)

    if picture is not None and picture[1] is not None:
        centers, radii = picture[1]
        for (cx, cy), r in zip(px(centers), radii, strict=True):
            radius_px = max(1, int(r / frame.resolution_m * scale))
            cv2.circle(img, (int(cx), int(cy)), radius_px, (220, 90, 20), 1)
    if picture is not None:
        pts = px(picture[0])
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, (0, 160, 0), 2)
    for p, colour in ((args.start, (0, 0, 255)), (args.goal, (255, 0, 255))):
        q = px(np.array([p], np.float64))[0]
        cv2.circle(img, (int(q[0]), int(q[1])), 4, colour, -1)
    if not cv2.imwrite(str(out), np.ascontiguousarray(img[:, :, :3])):
        raise OSError(f"cannot write {out}")


# ------------------------------------------------------------------------------ scenarios
@dataclass(frozen=True)
class Scenario:
    start: tuple[int, int]  # (x = column, y = row, row 0 = first file row)
    goal: tuple[int, int]
    optimal: float
    tolerance: float  # one unit in the last printed digit


def read_scen(path: Path) -> list[Scenario]:
    """Scenarios of a Moving AI `.scen` file (tab- or space-separated, `version 1`/`1.0`)."""
    out: list[Scenario] = []
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise InvalidRequest(f"cannot read scenario file {path}: {exc}") from None
    if not lines or not lines[0].startswith("version"):
        raise InvalidRequest(f"{path}: not a Moving AI scenario file (no 'version' line)")
    for n, line in enumerate(lines[1:], start=2):
        f = line.split()
        if not f:
            continue
        if len(f) != 9:
            raise InvalidRequest(f"{path}:{n}: expected 9 fields, got {len(f)}")
        try:
            sx, sy, gx, gy = (int(v) for v in f[4:8])
            opt = float(f[8])
        except ValueError:
            raise InvalidRequest(f"{path}:{n}: malformed scenario line {line!r}") from None
        decimals = len(f[8].split(".")[1]) if "." in f[8] else 0
        # one unit in the last printed digit (the files truncate), plus 1e-8 relative: some
        # files were written with √2 rounded to 8 digits
        out.append(Scenario((sx, sy), (gx, gy), opt, 10.0**-decimals + 1e-8 * opt + 1e-9))
    return out


def run_scenarios(grid: GridMap, scens: list[Scenario], landmarks: int = 16) -> dict[str, Any]:
    """A* (no inflation, weight 0) on every scenario; matches, errors and per-query times.

    With `landmarks` > 0 the grid is prepared once with ALT landmark bounds (exact; timed
    separately as `preprocess_s`), which is what makes thousands of queries per map cheap.
    """
    h = grid.occupancy.shape[0]
    planner = AStarGrid(occupancy_to_costs(grid.occupied()), AStarOptions(weight=0.0))
    t_pre = time.perf_counter()
    planner.add_landmarks(landmarks)
    preprocess_s = time.perf_counter() - t_pre
    if scens:  # JIT warm-up, not timed
        s0 = scens[0]
        with contextlib.suppress(PlanningError):
            planner.plan((s0.start[0], h - 1 - s0.start[1]), (s0.goal[0], h - 1 - s0.goal[1]))
    times: list[float] = []
    matched, max_err = 0, 0.0
    mismatches: list[dict[str, Any]] = []
    t_all = time.perf_counter()
    for sc in scens:
        t0 = time.perf_counter()
        try:
            length: float | None = planner.plan(
                (sc.start[0], h - 1 - sc.start[1]), (sc.goal[0], h - 1 - sc.goal[1])
            ).length
        except PlanningError:
            length = None
        times.append((time.perf_counter() - t0) * 1e3)
        err = math.inf if length is None else abs(length - sc.optimal)
        if err <= sc.tolerance:
            matched += 1
        elif len(mismatches) < 20:
            mismatches.append(
                {"start": sc.start, "goal": sc.goal, "optimal": sc.optimal, "found": length}
            )
        max_err = max(max_err, err)
    return {
        "scenarios": len(scens),
        "matched": matched,
        "max_abs_error": max_err if math.isfinite(max_err) else None,
        "median_ms": statistics.median(times) if times else 0.0,
        "mean_ms": statistics.fmean(times) if times else 0.0,
        "total_s": time.perf_counter() - t_all,
        "landmarks": landmarks,
        "preprocess_s": preprocess_s,
        "mismatches": mismatches,
    }


def _run_scen(args: argparse.Namespace) -> int:
    scen: Path = args.scen
    map_path = args.map or scen.with_suffix("")
    grid = load_map(map_path, args.resolution or 1.0)
    report = run_scenarios(grid, read_scen(scen), args.landmarks)
    report["map"] = str(map_path)
    if args.json:
        print(json.dumps(report))
    else:
        err = report["max_abs_error"]
        print(
            f"{report['matched']}/{report['scenarios']} scenarios match the optimal length "
            f"(max error {'unreachable' if err is None else f'{err:.3g}'}), "
            f"median {report['median_ms']:.3f} ms/query, mean {report['mean_ms']:.3f} ms"
        )
    return 0 if report["matched"] == report["scenarios"] else 1


__all__ = ["SAMPLING_PLANNERS", "read_scen", "register", "run", "run_scenarios"]
