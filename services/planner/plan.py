"""One front for both planners: metric start/goal in, a metric path and its statistics out.

- `GridFrame` places a cost grid in the map frame (cell size, origin pose of cell (0, 0)'s
  corner, row 0 at the bottom). A* waypoints are cell centres, except that the first is the
  exact start and the last the exact goal; collinear interior cells are dropped (lossless).
- `plan_astar` runs A* (strict or thesis variant) and measures the clearance of the result
  from the lethal cells; `plan_circles` runs a sampling planner among circles (the compiled
  planners of `compiled.py`; OMPL is their reference, `engine="ompl"`).
- `grid_path_safe` / `circle_path_safe` re-check a path against a newer map, which is how the
  node decides whether a map update forces a replan.

Pure numpy + the two cores; no I/O, no messages.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from proto.messages import (
    LETHAL_OBSTACLE,
    MAX_GRADED_COST,
    NO_INFORMATION,
    CircleSet,
    CostGrid,
    HeightGrid,
)
from services.planner.astar import AStarGrid, AStarOptions
from services.planner.errors import InvalidRequest
from services.planner.sampling import (
    CircleIndex,
    SamplingOptions,
    path_clearance,
    plan_among_circles,
    polyline_length,
)

GRID_PLANNERS = ("astar", "astar_thesis")


@dataclass(frozen=True)
class PlanOutcome:
    """A successful plan: waypoints (N, 2) in metres, map frame, start first, goal last."""

    planner: str
    waypoints: npt.NDArray[np.float64]
    cost: float  # the planner's objective (A*: cost-weighted metres; sampling: metres)
    length_m: float
    planning_time_ms: float
    iterations: int  # A*: nodes expanded; sampling: planner iterations
    min_clearance_m: float  # least distance from the path to an obstacle edge


@dataclass(frozen=True)
class GridFrame:
    """Where a grid lies in the map frame."""

    resolution_m: float
    origin_x: float
    origin_y: float
    origin_yaw: float
    width: int
    height: int

    def world_to_cell(self, x: float, y: float) -> tuple[int, int]:
        c, s = math.cos(self.origin_yaw), math.sin(self.origin_yaw)
        dx, dy = x - self.origin_x, y - self.origin_y
        gx, gy = c * dx + s * dy, -s * dx + c * dy
        return math.floor(gx / self.resolution_m), math.floor(gy / self.resolution_m)

    def cell_centers(self, cells: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
        """Map-frame centres of cells (N, 2) given as (ix, iy)."""
        c, s = math.cos(self.origin_yaw), math.sin(self.origin_yaw)
        g = (np.asarray(cells, np.float64) + 0.5) * self.resolution_m
        x = self.origin_x + c * g[:, 0] - s * g[:, 1]
        y = self.origin_y + s * g[:, 0] + c * g[:, 1]
        return np.column_stack([x, y])

    def contains(self, ix: int, iy: int) -> bool:
        return 0 <= ix < self.width and 0 <= iy < self.height


def _drop_collinear(cells: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    if len(cells) <= 2:
        return cells
    d = np.diff(cells, axis=0)
    turn = np.any(d[1:] != d[:-1], axis=1)
    keep = np.concatenate([[True], turn, [True]])
    return cells[keep]


def lethal_distance_cells(costs: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
    """Euclidean distance (cells) from each cell centre to the nearest lethal cell centre."""
    free = (costs != LETHAL_OBSTACLE).astype(np.uint8)
    if free.all():
        return np.full(costs.shape, np.inf, np.float32)
    return cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def _densify_cells(frame: GridFrame, waypoints: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
    """The cells under a polyline, sampled every half cell (in order, duplicates kept)."""
    pts = [waypoints[:1]]
    for a, b in itertools.pairwise(waypoints):
        n = max(1, math.ceil(float(np.linalg.norm(b - a)) / (0.5 * frame.resolution_m)))
        t = np.linspace(0.0, 1.0, n + 1)[1:, None]
        pts.append(a + t * (b - a))
    p = np.vstack(pts)
    cells = np.array([frame.world_to_cell(float(x), float(y)) for x, y in p], np.int64)
    return cells.reshape(-1, 2)


def grid_clearance_m(
    costs: npt.NDArray[np.uint8],
    frame: GridFrame,
    waypoints: npt.NDArray[np.float64],
    distance: npt.NDArray[np.float32] | None = None,
) -> float:
    """Least distance from the path to a lethal cell's edge, m (cell-centre EDT − ½ cell)."""
    dist = lethal_distance_cells(costs) if distance is None else distance
    cells = _densify_cells(frame, waypoints)
    inside = (
        (cells[:, 0] >= 0)
        & (cells[:, 0] < frame.width)
        & (cells[:, 1] >= 0)
        & (cells[:, 1] < frame.height)
    )
    cells = cells[inside]
    if len(cells) == 0:
        return 0.0
    d = float(np.min(dist[cells[:, 1], cells[:, 0]]))
    if not math.isfinite(d):
        return math.inf
    return max(0.0, (d - 0.5) * frame.resolution_m)


def plan_astar(
    costs: npt.NDArray[np.uint8],
    frame: GridFrame,
    start: tuple[float, float],
    goal: tuple[float, float],
    options: AStarOptions | None = None,
    grid: AStarGrid | None = None,
    planner: str = "astar",
) -> PlanOutcome:
    """A* between two map-frame points on a cost grid; raises a PlanningError."""
    t0 = time.perf_counter()
    opt = options or AStarOptions(variant="thesis" if planner == "astar_thesis" else "strict")
    prepared = grid if grid is not None else AStarGrid(costs, opt)
    s = frame.world_to_cell(*start)
    g = frame.world_to_cell(*goal)
    for name, (ix, iy), p in (("start", s, start), ("goal", g, goal)):
        if not frame.contains(ix, iy):
            raise InvalidRequest(
                f"{name} ({p[0]:.3f}, {p[1]:.3f}) m is outside the "
                f"{frame.width}x{frame.height} grid"
            )
    path = prepared.plan(s, g)
    cells = _drop_collinear(path.cells)
    wp = frame.cell_centers(cells)
    wp[0] = start
    if len(wp) == 1:
        wp = np.vstack([wp, wp])
    wp[-1] = goal
    elapsed = (time.perf_counter() - t0) * 1e3
    return PlanOutcome(
        planner=planner,
        waypoints=wp,
        cost=path.cost * frame.resolution_m,
        length_m=polyline_length(wp),
        planning_time_ms=elapsed,
        iterations=path.expansions,
        min_clearance_m=grid_clearance_m(costs, frame, wp),
    )


def plan_circles(
    index: CircleIndex,
    start: tuple[float, float],
    goal: tuple[float, float],
    options: SamplingOptions,
) -> PlanOutcome:
    """A sampling planner among circles; raises a PlanningError.

    A start inside the margin but outside every circle (a robot that drifted close to an
    obstacle) first walks straight out to the nearest strictly safe point, as A* escapes the
    inscribed band; the reported clearance then covers that first segment too.
    """
    prefix = None
    if not index.point_free(*start) and index.nearest_edge_m(*start) > 0.0:
        exit_xy = escape_point(index, start)
        if exit_xy is not None:
            prefix, start = start, exit_xy
    r = plan_among_circles(index, start, goal, options)
    waypoints, clearance = r.waypoints, r.min_clearance_m
    if prefix is not None:
        waypoints = np.vstack([np.array([prefix]), waypoints])
        clearance = path_clearance(waypoints, index.centers, index.radii)
    length = polyline_length(waypoints)
    return PlanOutcome(
        planner=options.planner,
        waypoints=waypoints,
        cost=length,
        length_m=length,
        planning_time_ms=r.total_time_ms,
        iterations=r.iterations,
        min_clearance_m=clearance,
    )


def escape_point(
    index: CircleIndex, start: tuple[float, float], max_m: float = 1.0, step_m: float = 0.02
) -> tuple[float, float] | None:
    """The nearest strictly safe point within `max_m` of `start` (rings of 64 directions)."""
    angles = np.linspace(0.0, 2 * math.pi, 64, endpoint=False)
    for radius in np.arange(step_m, max_m + 1e-9, step_m):
        for a in angles:
            p = (start[0] + radius * math.cos(a), start[1] + radius * math.sin(a))
            if index.inside_bounds(*p) and index.point_free(*p):
                return p
    return None


MAX_GRID_CELLS = 100_000_000  # 10 km x 10 km at 1 m, or 500 m x 500 m at 5 cm


def usable_grid(msg: CostGrid | HeightGrid) -> bool:
    """A cost (or height) grid the planner can use: 2-D uint8 with at least one cell, not
    absurdly large."""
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
    centers = msg.centers.to_numpy((None, 2))
    radii = msg.radii.to_numpy((None,))
    return bool(np.isfinite(centers).all() and np.isfinite(radii).all() and (radii >= 0).all())


def path_prefix(waypoints: npt.ArrayLike, length_m: float) -> npt.NDArray[np.float64]:
    """The first `length_m` of a polyline (N, 2) m, cut inside the segment where it ends
    (the whole path if shorter)."""
    p = np.asarray(waypoints, np.float64).reshape(-1, 2)
    if len(p) < 2:
        return p
    seg = np.hypot(*np.diff(p, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] <= length_m:
        return p
    k = int(np.searchsorted(cum, length_m, side="right"))  # the cut lies in segment k - 1
    t = (length_m - cum[k - 1]) / seg[k - 1] if seg[k - 1] > 0 else 0.0
    if t <= 1e-12:
        return p[:k]  # it ends on a vertex
    return np.vstack([p[:k], p[k - 1] + t * (p[k] - p[k - 1])])


def remaining_path(
    waypoints: npt.NDArray[np.float64], position: tuple[float, float]
) -> npt.NDArray[np.float64]:
    """The part of a path still ahead of `position`: position, then the rest after the
    closest segment."""
    p = np.asarray(waypoints, np.float64)
    if len(p) < 2:
        return np.vstack([np.asarray(position, np.float64), p])
    a, b = p[:-1], p[1:]
    d = b - a
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-18)
    t = np.clip(np.einsum("ij,ij->i", np.asarray(position) - a, d) / dd, 0.0, 1.0)
    dist = np.linalg.norm(a + t[:, None] * d - np.asarray(position), axis=1)
    k = int(np.argmin(dist))
    return np.vstack([np.asarray(position, np.float64), p[k + 1 :]])


def grid_path_safe(
    costs: npt.NDArray[np.uint8],
    frame: GridFrame,
    waypoints: npt.NDArray[np.float64],
    unknown_passable: bool = False,
) -> bool:
    """Whether a path still avoids lethal, inscribed (and unknown) cells on `costs`.

    Leading cells in the inscribed band are allowed (the robot may be walking out of it, as
    the planner allows at the start); a lethal cell anywhere makes the path unsafe.
    """
    cells = _densify_cells(frame, waypoints)
    inside = (
        (cells[:, 0] >= 0)
        & (cells[:, 0] < frame.width)
        & (cells[:, 1] >= 0)
        & (cells[:, 1] < frame.height)
    )
    if not inside.all():
        return False
    c = costs[cells[:, 1], cells[:, 0]]
    if np.any(c == LETHAL_OBSTACLE):
        return False
    bad = c > MAX_GRADED_COST
    if unknown_passable:
        bad &= c != NO_INFORMATION
    if not bad.any():
        return True
    first_ok = int(np.argmin(bad))  # skip the leading escape from the inscribed band
    if bad[first_ok]:
        return False  # never leaves the band
    return not bad[first_ok:].any()


def circle_path_safe(index: CircleIndex, waypoints: npt.NDArray[np.float64]) -> bool:
    """Whether every segment still keeps the margin (the first may start inside it)."""
    p = np.asarray(waypoints, np.float64)
    for i in range(len(p) - 1):
        if i == 0 and not index.point_free(p[0, 0], p[0, 1]):
            continue  # the robot drifted into the margin; the plan leads it out
        if not index.segment_free(p[i, 0], p[i, 1], p[i + 1, 0], p[i + 1, 1]):
            return False
    return True
