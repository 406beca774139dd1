"""`footpath map FILE`: a map's stats, safety layers and circle sets, with timings.

    footpath map ../shared/data/rosmaps/levine/map.yaml
    footpath map maze.map --resolution 0.1 --json
    footpath map map.yaml --png out.png --circles both
    footpath map ../shared/data/lidar/intel-corrected.log.gz --png intel.png   # built from scans

`--json` prints one object with `width`, `height`, `resolution`, `origin`, `occupied`, `free`,
`unknown`, `load_ms`, `costs_ms`, `strict_cells` and, under `methods.<thesis|cover>`,
`circles`, `coverage`, `free_space_lost`, `time_ms`. `--png` writes the grid (white free,
grey unknown, black occupied), the safety layers (red = strict, orange fading = graded) and
the circles (blue = cover, green = Algorithm 1) north up (small maps blown up).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from proto.messages import INSCRIBED_INFLATED_OBSTACLE, LETHAL_OBSTACLE
from services.mapper.carmen import build_map
from services.mapper.circles import circle_metrics, warm_up
from services.mapper.maps import GridMap, load_map
from services.mapper.products import SafetySettings, build_circles, build_costs
from services.runtime.config import stack_robot

METHODS = ("thesis", "cover")
_COLOURS = {"cover": (220, 90, 20), "thesis": (40, 160, 40)}  # BGR


def map_report(
    grid: GridMap, settings: SafetySettings, load_ms: float = 0.0
) -> tuple[dict[str, Any], npt.NDArray[np.uint8], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Stats of `grid`, its cost grid and both circle sets (pure; no printing)."""
    occ = grid.occupied(settings.occupied_threshold)
    free = grid.free(settings.occupied_threshold)
    t0 = time.perf_counter()
    costs = build_costs(grid, settings)
    costs_ms = (time.perf_counter() - t0) * 1e3
    report: dict[str, Any] = {
        "source": grid.source,
        "width": grid.width,
        "height": grid.height,
        "resolution": grid.resolution_m,
        "origin": [grid.origin_x, grid.origin_y, grid.origin_yaw],
        "occupied": int(occ.sum()),
        "free": int(free.sum()),
        "unknown": int(grid.unknown().sum()),
        "load_ms": round(load_ms, 3),
        "costs_ms": round(costs_ms, 3),
        "cost_method": settings.cost_method,
        "margin_m": settings.margin_m,
        "strict_cells": int(
            ((costs >= INSCRIBED_INFLATED_OBSTACLE) & (costs <= LETHAL_OBSTACLE)).sum()
        ),
        "methods": {},
    }
    circles: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    origin = (grid.origin_x, grid.origin_y)
    warm_up()  # load the compiled kernels before timing them
    for m in METHODS:
        t0 = time.perf_counter()
        c, r = build_circles(grid, settings, m)  # type: ignore[arg-type]
        ms = (time.perf_counter() - t0) * 1e3
        met = circle_metrics(occ, free, grid.resolution_m, origin, c, r, grid.origin_yaw)
        circles[m] = (c, r)
        report["methods"][m] = {
            "circles": met.circles,
            "coverage": met.coverage,
            "free_space_lost": met.free_space_lost,
            "time_ms": round(ms, 3),
        }
    return report, costs, circles


def render_png(
    grid: GridMap,
    costs: npt.NDArray[np.uint8],
    circles: dict[str, tuple[np.ndarray, np.ndarray]],
    path: str | Path,
    threshold: int = 50,
    min_side_px: int = 800,
) -> None:
    """Write the picture described in the module docstring (north up).

    One pixel per cell, or an integer blow-up so the longer side has `min_side_px` pixels.
    """
    h, w = grid.occupancy.shape
    img = np.full((h, w, 3), 255, np.uint8)
    img[grid.unknown()] = (160, 160, 160)
    graded = (costs > 0) & (costs < INSCRIBED_INFLATED_OBSTACLE)
    # Orange fading with cost: full orange at 252, near white at 1.
    a = (costs[graded].astype(np.float32) / 252.0)[:, None]
    img[graded] = ((1 - a) * 255 + a * np.array([60, 170, 255])).astype(np.uint8)
    img[(costs >= INSCRIBED_INFLATED_OBSTACLE) & (costs <= 254)] = (90, 90, 255)
    img[grid.occupied(threshold)] = (0, 0, 0)
    img = np.ascontiguousarray(img[::-1])  # row 0 (bottom) last: north up
    scale = max(1, math.ceil(min_side_px / max(h, w)))  # small maps are blown up to be readable
    if scale > 1:
        img = np.asarray(
            cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST), np.uint8
        )
    shift = 4  # sub-pixel circle drawing (1/16 px)
    for method, (centers, radii) in circles.items():
        if len(radii) == 0:
            continue
        dx, dy = centers[:, 0] - grid.origin_x, centers[:, 1] - grid.origin_y
        if grid.origin_yaw != 0.0:
            c, s = math.cos(grid.origin_yaw), math.sin(grid.origin_yaw)
            dx, dy = c * dx + s * dy, -s * dx + c * dy
        u = dx / grid.resolution_m * scale
        v = (h - dy / grid.resolution_m) * scale  # image rows run downwards
        rr = radii / grid.resolution_m * scale
        colour = _COLOURS.get(method, (200, 0, 200))
        for x, y, r in zip(u, v, rr, strict=True):
            cv2.circle(
                img,
                (round(x * (1 << shift)), round(y * (1 << shift))),
                max(round(r * (1 << shift)), 1),
                colour,
                1,
                cv2.LINE_AA,
                shift,
            )
    if not cv2.imwrite(str(path), img):
        raise OSError(f"{path}: could not write the picture")


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    if args.file.endswith((".log", ".log.gz")):
        grid = build_map(args.file, args.resolution or 0.05)
    else:
        grid = load_map(args.file, args.resolution)
    load_ms = (time.perf_counter() - t0) * 1e3
    robot = stack_robot()
    settings = SafetySettings(
        margin_m=robot.safety_margin_m if args.margin is None else args.margin,
        inscribed_radius_m=robot.footprint_radius_m,
        cost_method=args.costs,
        occupied_threshold=args.threshold,
    )
    report, costs, circles = map_report(grid, settings, load_ms)
    if args.png:
        shown = circles if args.circles == "both" else {args.circles: circles[args.circles]}
        if args.circles == "none":
            shown = {}
        render_png(grid, costs, shown, args.png, args.threshold)
        report["png"] = str(args.png)
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{report['source']}: {grid.width} x {grid.height} cells of {grid.resolution_m:g} m")
    print(
        f"  origin ({grid.origin_x:g}, {grid.origin_y:g}, yaw {grid.origin_yaw:g}); "
        f"occupied {report['occupied']}, free {report['free']}, unknown {report['unknown']}"
    )
    print(
        f"  load {load_ms:.1f} ms; {settings.cost_method} costs {report['costs_ms']:.1f} ms, "
        f"{report['strict_cells']} cells >= 253 (margin {settings.margin_m:g} m)"
    )
    for m, r in report["methods"].items():
        print(
            f"  {m:6s}: {r['circles']:6d} circles, coverage {100 * r['coverage']:.2f}%, "
            f"free space lost {100 * r['free_space_lost']:.3f}%, {r['time_ms']:.1f} ms"
        )
    if args.png:
        print(f"  picture: {args.png}")
    return 0


def register(sub: Any) -> None:
    """Add `footpath map` to the CLI's subparsers."""
    p = sub.add_parser(
        "map",
        help="map stats, safety layers and circles",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "file", help="map file: .yaml (ROS), .map (Moving AI), image, .npy, or a CARMEN .log(.gz)"
    )
    p.add_argument("--resolution", type=float, default=None, help="cell size, m")
    p.add_argument(
        "--margin", type=float, help="strict safety margin, m (default: the [robot] table's)"
    )
    p.add_argument("--costs", choices=("inflation", "layers"), default="inflation")
    p.add_argument("--threshold", type=int, default=50, help="occupancy >= this is occupied")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--png", help="write a picture of grid, safety layers and circles")
    p.add_argument("--circles", choices=("cover", "thesis", "both", "none"), default="cover")
    p.set_defaults(run=run)
