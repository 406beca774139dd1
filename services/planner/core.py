"""Bus-free planning glue: map messages and metric points in, metric waypoints and statistics out.

The A* core (`astar.py`) works in cells and the sampling core (`sampling.py`) among circles;
this module puts both behind one call each in the map frame, turns cell chains into
waypoints (cell centres, collinear runs merged, the exact goal point last), measures the
clearance of a result, and checks a remaining path against a newer map (the replanning test).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from proto.messages import LETHAL_OBSTACLE, MAX_GRADED_COST, CircleSet, CostGrid
from services.planner import sampling
from services.planner.astar import AStarGrid, AStarOptions
from services.planner.errors import InvalidRequest

__all__ = ["CirclePlanner", "GridPlanner", "InvalidRequest", "PlanResult"]

GRID_PLANNERS = frozenset({"astar", "astar_thesis"})
XY = tuple[float, float]
Points = npt.NDArray[np.float64]  # (N, 2), m, map frame


def is_grid_planner(name: str) -> bool:
    return name in GRID_PLANNERS


@dataclass(frozen=True)
class PlanResult:
    waypoints: Points  # start first, goal last
    cost: float
    iterations: int  # A*: expansions; sampling: planner iterations
    min_clearance_m: float  # least distance from the path to an obstacle edge


MAX_GRID_CELLS = 100_000_000  # 10 km x 10 km at 1 m, or 500 m x 500 m at 5 cm


def usable_grid(msg: CostGrid) -> bool:
    """A cost grid the planner can use: 2-D uint8 with at least one cell, not absurdly large."""
    shape = msg.data.shape
    return (
        msg.data.dtype == "|u1"
        and len(shape) == 2
        and min(shape) > 0
        and shape[0] * shape[1] <= MAX_GRID_CELLS
    )


def usable_circles(msg: CircleSet) -> bool:
    """Centres (N, 2) and radii (N,) of one N, all finite, radii non-negative."""
    c, r = msg.centers.shape, msg.radii.shape
    if len(c) != 2 or c[1] != 2 or r != (c[0],):
        return False
    centers, radii = circle_arrays(msg)
    return bool(np.isfinite(centers).all() and np.isfinite(radii).all() and (radii >= 0).all())


class GridFrame:
    """World <-> cell conversion for a grid message (origin = corner of cell (0, 0))."""

    def __init__(self, msg: CostGrid) -> None:
        self.res = msg.resolution_m
        self.ox, self.oy, yaw = msg.origin.x, msg.origin.y, msg.origin.yaw
        self.c, self.s = math.cos(yaw), math.sin(yaw)
        self.costs: npt.NDArray[np.uint8] = msg.data.to_numpy((None, None))
        self.height, self.width = self.costs.shape

    def to_cells(self, xy: Points) -> npt.NDArray[np.int64]:
        dx, dy = xy[:, 0] - self.ox, xy[:, 1] - self.oy
        lx, ly = self.c * dx + self.s * dy, -self.s * dx + self.c * dy
        return np.stack([np.floor(lx / self.res), np.floor(ly / self.res)], axis=1).astype(np.int64)

    def to_world(self, cells: npt.NDArray[np.int64]) -> Points:
        lx, ly = (cells[:, 0] + 0.5) * self.res, (cells[:, 1] + 0.5) * self.res
        return np.stack(
            [self.ox + self.c * lx - self.s * ly, self.oy + self.s * lx + self.c * ly], axis=1
        )

    def inside(self, cells: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_]:
        return (
            (cells[:, 0] >= 0)
            & (cells[:, 0] < self.width)
            & (cells[:, 1] >= 0)
            & (cells[:, 1] < self.height)
        )


def merge_collinear(cells: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Keep only the cells where an 8-connected chain changes direction (and both ends)."""
    if len(cells) <= 2:
        return cells
    d = np.diff(cells, axis=0)
    turn = np.any(d[1:] != d[:-1], axis=1)
    keep = np.concatenate([[True], turn, [True]])
    return cells[keep]


def sample_polyline(points: Points, step_m: float) -> Points:
    """Points along a polyline no farther apart than `step_m` (vertices included)."""
    if len(points) < 2:
        return points
    out = [points[:1]]
    for a, b in itertools.pairwise(points):
        n = max(1, math.ceil(float(np.hypot(*(b - a))) / step_m))
        t = np.linspace(0.0, 1.0, n + 1)[1:, None]
        out.append(a + t * (b - a))
    return np.vstack(out)


class GridPlanner:
    """A* on one cost grid, queried in metres; prepared graphs are reused between queries."""

    def __init__(self, msg: CostGrid, weight: float = 3.0, unknown_cost: int | None = None) -> None:
        self.frame = GridFrame(msg)
        self.weight = weight
        self.unknown_cost = unknown_cost
        self._graphs: dict[str, AStarGrid] = {}
        blocked = (self.frame.costs == LETHAL_OBSTACLE).astype(np.uint8)
        # Distance (m) from each cell centre to the nearest lethal cell centre.
        self._dist_m = (
            cv2.distanceTransform(1 - blocked, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * self.frame.res
        )

    def graph(self, variant: str) -> AStarGrid:
        if variant not in self._graphs:
            opts = AStarOptions(weight=self.weight, unknown_cost=self.unknown_cost, variant=variant)  # type: ignore[arg-type]
            self._graphs[variant] = AStarGrid(self.frame.costs, opts)
        return self._graphs[variant]

    def plan(self, start: XY, goal: XY, variant: str = "strict") -> PlanResult:
        ends = np.array([start, goal], dtype=np.float64)
        cells = self.frame.to_cells(ends)
        inside = self.frame.inside(cells)
        for what, ok, (x, y) in zip(("start", "goal"), inside, ends, strict=True):
            if not ok:
                raise InvalidRequest(f"{what} ({x:.2f}, {y:.2f}) m is outside the map")
        result = self.graph(variant).plan(tuple(cells[0]), tuple(cells[1]))
        corners = self.frame.to_world(merge_collinear(result.cells))
        waypoints = np.vstack([ends[:1], corners[1:-1], ends[1:]]) if len(corners) > 2 else ends
        return PlanResult(
            waypoints=waypoints,
            cost=result.cost * self.frame.res,
            iterations=result.expansions,
            min_clearance_m=self.clearance(self.frame.to_world(result.cells)),
        )

    def clearance(self, points: Points) -> float:
        """Least distance from `points` to a lethal cell's edge (cell centre distance − ½ cell)."""
        cells = self.frame.to_cells(points)
        cells = cells[self.frame.inside(cells)]
        if len(cells) == 0:
            return math.inf
        return float(np.min(self._dist_m[cells[:, 1], cells[:, 0]])) - self.frame.res / 2


def grid_path_safe(msg: CostGrid, remaining: Points, step_m: float) -> bool:
    """Whether a remaining path (robot position first) avoids impassable cells of a new grid.

    The part of the path before its first passable sample is the robot walking out of the
    inscribed band it may stand in; only what follows must stay passable.
    """
    frame = GridFrame(msg)
    cells = frame.to_cells(sample_polyline(remaining, step_m))
    cells = cells[frame.inside(cells)]
    if len(cells) == 0:
        return True
    passable = frame.costs[cells[:, 1], cells[:, 0]] <= MAX_GRADED_COST
    if not passable.any():
        return False
    first = int(np.argmax(passable))
    return bool(passable[first:].all())


def circle_arrays(msg: CircleSet) -> tuple[Points, npt.NDArray[np.float64]]:
    return msg.centers.to_numpy((None, 2)).astype(np.float64), msg.radii.to_numpy((None,)).astype(
        np.float64
    )


def circles_path_safe(msg: CircleSet, remaining: Points, margin_m: float) -> bool:
    """Whether every segment after the robot's own keeps `margin_m` from every circle."""
    if len(remaining) < 3:
        return True
    centers, radii = circle_arrays(msg)
    clear = sampling.segment_clearances(remaining[1:], centers, radii)
    return bool(np.all(clear >= margin_m - 1e-9))


def progress_index(waypoints: Points, xy: XY, index: int) -> int:
    """The segment the robot is on: the nearest one at or after `index` (monotone)."""
    if len(waypoints) < 2:
        return 0
    a, b = waypoints[index:-1], waypoints[index + 1 :]
    p = np.array(xy, dtype=np.float64)
    d = b - a
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-18)
    t = np.clip(np.einsum("ij,ij->i", p - a, d) / dd, 0.0, 1.0)
    dist = np.linalg.norm(a + t[:, None] * d - p, axis=1)
    return index + int(np.argmin(dist))


class CirclePlanner:
    """Sampling planners among one circle set; the spatial index is built once per margin."""

    def __init__(self, msg: CircleSet) -> None:
        self.centers, self.radii = circle_arrays(msg)
        b = msg.bounds
        self.bounds = b if b[2] > b[0] and b[3] > b[1] else None
        self._index: dict[float, sampling.CircleIndex] = {}

    def index(self, margin_m: float, start: XY, goal: XY) -> sampling.CircleIndex:
        bounds = self.bounds or _enclosing(self.centers, self.radii, start, goal)
        if self.bounds is None or margin_m not in self._index:
            self._index[margin_m] = sampling.CircleIndex(self.centers, self.radii, margin_m, bounds)
        return self._index[margin_m]

    def plan(self, start: XY, goal: XY, options: sampling.SamplingOptions) -> PlanResult:
        """Plan among the circles; a start inside the margin (but outside every circle) first
        walks straight out to the nearest strictly safe point, as A* escapes the inscribed band.
        """
        index = self.index(options.margin_m, start, goal)
        prefix: list[XY] = []
        if not index.point_free(*start) and index.nearest_edge_m(*start) > 0.0:
            exit_xy = escape_point(index, start)
            if exit_xy is not None:
                prefix, start = [start], exit_xy
        result = sampling.plan_among_circles(index, start, goal, options)
        wp = np.asarray(result.waypoints, dtype=np.float64)
        clearance = result.min_clearance_m
        if prefix:
            wp = np.vstack([np.array(prefix), wp])
            clearance = sampling.path_clearance(wp, self.centers, self.radii)
        return PlanResult(
            waypoints=wp,
            cost=sampling.polyline_length(wp),
            iterations=result.iterations,
            min_clearance_m=clearance,
        )


def escape_point(
    index: sampling.CircleIndex, start: XY, max_m: float = 1.0, step_m: float = 0.02
) -> XY | None:
    """The nearest strictly safe point within `max_m` of `start` (rings of 64 directions)."""
    angles = np.linspace(0.0, 2 * math.pi, 64, endpoint=False)
    for radius in np.arange(step_m, max_m + 1e-9, step_m):
        for a in angles:
            p = (start[0] + radius * math.cos(a), start[1] + radius * math.sin(a))
            if index.inside_bounds(*p) and index.point_free(*p):
                return p
    return None


def _enclosing(
    centers: Points, radii: npt.NDArray[np.float64], *points: XY
) -> tuple[float, float, float, float]:
    """A box around every circle and the given points, 1 m of slack on each side."""
    xy = np.vstack([centers - radii[:, None], centers + radii[:, None], np.array(points)])
    lo, hi = xy.min(axis=0) - 1.0, xy.max(axis=0) + 1.0
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
