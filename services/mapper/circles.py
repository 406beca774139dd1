"""Occupancy grid -> circle C-space: the thesis's Algorithm 1 and a tighter cover of our own.

Coordinates: cell (ix, iy) (column, row from the bottom) is the square
`[ix, ix+1] x [iy, iy+1]` in cell units; the map-frame point of cell units `(u, v)` is
`origin + R(yaw)·(u, v)·resolution`. Circles come out in metres in the map frame.

**Algorithm 1 (`thesis_circles`)**, faithful to section 3.1: 8-connected components
(OpenCV `connectedComponentsWithStats`); every component becomes a circle at its centroid
(the mean of its cell centres) with radius `r_max + max(δx, δy)/(δx + δy)` in cells, where
`r_max` is the largest centre-to-centroid distance and `δx, δy` the bounding-box extents plus
one; radii below `r_th` become `r0`. The largest component (the walls) is not one circle: the
points on its traced boundaries (OpenCV `findContours`, outer and hole borders, no chain
approximation — the Moore-neighbour trace the thesis used) become circles of their own.
Two fixes make the result safe (`safe=True`, the default), since the faithful radii can leave
the corners of a component's outer cells outside its circle:
  1. every radius is at least the distance from the centre to the farthest *corner* of the
     circle's cells, so each cell square lies entirely inside its own circle;
  2. the cells of the largest component that are not on a traced boundary (thick walls) form
     8-connected interior components, each with its own circle like any other component.

**Cover (`cover_circles`)**: greedy, anchored on uncovered occupied cells taken shallowest
first (distance to the nearest non-occupied cell). For an anchor u the centre starts at u and
climbs to its deepest 8-neighbour as long as the circle allowed there — radius = distance to
the obstacle edge plus `slack_m` (default 0.2 cell) — still holds u's whole square; deep
centres make big circles that cover long stretches of a thick obstacle's border while
bulging past it by at most the slack. A lone cell's circle is replaced by one on the edge
shared with an uncovered 4-neighbour (radius √1.25 cells, holding both squares) when that
bulges no more than the slack: two-cell-thick walls then take one circle per two cells and
lose less. Every occupied cell whose whole square lies inside the circle is marked covered,
so every square is inside at least one circle by construction, and there are never more
circles than occupied cells. `max_circles` bounds the count: if the
cover has more circles, the slack doubles (bigger circles, more free space swallowed) until
it fits.

`circle_metrics` reports, for any circle set: the count, the fraction of occupied cells whose
whole square lies inside one circle (a sufficient test for coverage), and the fraction of the
known-free area swallowed (each free cell sampled at 8 x 8 points).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import cv2
import numba
import numpy as np
import numpy.typing as npt

BoolGrid = npt.NDArray[np.bool_]
FloatArray = npt.NDArray[np.float64]

# Radii grow by this many cells so that a square exactly inscribed in a circle still tests
# as inside after the metre conversion's rounding.
_RADIUS_EPS_CELLS = 1e-6
_HALF_DIAGONAL = math.sqrt(0.5)
_DEFAULT_SLACK_CELLS = 0.2  # cover circles reach this far past an obstacle edge, cells
_MAX_CLIMB = 8  # steps a cover circle's centre may move inward from its anchor cell


class CircleParameterError(ValueError):
    """A circle-method parameter is out of range (the message names it)."""


@dataclass(frozen=True)
class CircleMetrics:
    """How well a circle set represents an occupancy grid."""

    circles: int
    coverage: float  # fraction of occupied cells whose whole square is inside one circle
    free_space_lost: float  # fraction of known-free area inside some circle
    occupied_cells: int
    free_cells: int
    uncovered_cells: int


# --------------------------------------------------------------------------------------------
# numba kernels (cell units)


@numba.njit(cache=True, nogil=True)
def _component_extents(
    labels: np.ndarray, n: int, cx: np.ndarray, cy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per label: max squared centre distance and max squared farthest-corner distance."""
    r2 = np.zeros(n, np.float64)
    c2 = np.zeros(n, np.float64)
    h, w = labels.shape
    for iy in range(h):
        for ix in range(w):
            lab = labels[iy, ix]
            if lab <= 0:
                continue
            dx = abs(ix - cx[lab])
            dy = abs(iy - cy[lab])
            d = dx * dx + dy * dy
            r2[lab] = max(r2[lab], d)
            e = (dx + 0.5) * (dx + 0.5) + (dy + 0.5) * (dy + 0.5)
            c2[lab] = max(c2[lab], e)
    return r2, c2


@numba.njit(cache=True, nogil=True)
def _edge_distance(keep: np.ndarray, mu: float, mv: float, win: int) -> float:
    """Distance (cells) from point (mu, mv) to the nearest square with keep == 0.

    `keep` is padded by one cell on every side (the border counts as avoided); only squares
    within `win` cells are searched, farther ones count as `win`.
    """
    hp, wp = keep.shape
    best2 = float(win * win)
    cx = math.floor(mu) + 1
    cy = math.floor(mv) + 1
    for qy in range(max(cy - win, 0), min(cy + win, hp - 1) + 1):
        ey = max(abs(qy - 1 + 0.5 - mv) - 0.5, 0.0)
        if ey * ey >= best2:
            continue
        for qx in range(max(cx - win, 0), min(cx + win, wp - 1) + 1):
            if keep[qy, qx] == 0:
                ex = max(abs(qx - 1 + 0.5 - mu) - 0.5, 0.0)
                d2 = ex * ex + ey * ey
                best2 = min(best2, d2)
    return math.sqrt(best2)


@numba.njit(cache=True, nogil=True)
def _occupied_cells(occ: np.ndarray, n_occ: int) -> np.ndarray:
    """Flat indices (row-major) of the `n_occ` occupied cells, in raster order."""
    flat = occ.reshape(occ.size)
    cells = np.empty(n_occ, np.int64)
    n = 0
    for i in range(flat.size):
        if flat[i]:
            cells[n] = i
            n += 1
    return cells


@numba.njit(cache=True, nogil=True, inline="always")
def _set_bits(bits: np.ndarray, first: int, last: int) -> None:
    """Set bits first..last (inclusive) of an int64 bit set (bit i: word i >> 6, bit i & 63)."""
    w0, w1 = first >> 6, last >> 6
    lo = -1 << (first & 63)  # bits (first & 63)..63
    b1 = last & 63
    hi = -1 if b1 == 63 else (1 << (b1 + 1)) - 1  # bits 0..(last & 63)
    if w0 == w1:
        bits[w0] |= lo & hi
        return
    bits[w0] |= lo
    for k in range(w0 + 1, w1):
        bits[k] = -1
    bits[w1] |= hi


@numba.njit(cache=True, nogil=True)
def _climb_cover(
    occ: np.ndarray,
    depth: np.ndarray,
    keep: np.ndarray,
    depth_scale: float,
    bulge: float,
    max_out: int,
    max_climb: int,
    cells: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Greedy cover anchored on uncovered cells, shallowest first; centres climb inward.

    For an uncovered cell u the centre starts at u and moves to its deepest 8-neighbour while
    the circle allowed there (radius = distance to the nearest avoided square + `bulge`)
    still holds u's whole square; the circle gets that allowed radius. When that leaves a
    lone cell's circle, a circle on the edge shared with an uncovered 4-neighbour (holding
    both squares) is taken instead if it bulges no more than `bulge` (two-cell-thick walls).
    `cells` are the occupied cells' flat indices in raster order (`_occupied_cells`).
    Returns circle centres (u, v) and radii in cell units.
    """
    h, w = occ.shape
    n_occ = cells.size
    # Occupied cells shallowest first: their depth buckets, then a counting sort (stable:
    # raster order within a bucket).
    dmax = 0
    keys = np.empty(n_occ, np.int32)
    row, row_end = 0, w  # `depth` may be a strided view: walk the rows (cells are raster order)
    for t in range(n_occ):
        c = cells[t]
        while c >= row_end:
            row += 1
            row_end += w
        k = int(depth[row, c - row_end + w])
        keys[t] = k
        dmax = max(dmax, k)
    starts = np.zeros(dmax + 2, np.int64)
    for t in range(n_occ):
        starts[keys[t] + 1] += 1
    for k in range(1, dmax + 2):
        starts[k] += starts[k - 1]
    order = np.empty(n_occ, np.int64)
    for t in range(n_occ):
        k = keys[t]
        order[starts[k]] = cells[t]
        starts[k] += 1
    # Covered cells as a bit set (a 2048² map: 512 KB, against 4 MB as bytes): the anchors are
    # visited depth bucket by depth bucket, each bucket sweeping the whole grid, and most are
    # found covered; as bytes those look-ups missed the cache and cost most of the loop.
    covered = np.zeros((h * w + 63) >> 6, np.int64)
    out_x = np.empty(max_out, np.float64)
    out_y = np.empty(max_out, np.float64)
    out_r = np.empty(max_out, np.float64)
    n = 0
    rmin = math.sqrt(0.5) + 1e-6
    r_pair = math.sqrt(1.25) + 1e-6  # circle around a 2 x 1 pair of squares
    for t in range(n_occ):
        idx = order[t]
        if (covered[idx >> 6] >> (idx & 63)) & 1:
            continue
        uy = idx // w
        ux = idx - uy * w
        cx, cy = ux, uy
        for _ in range(max_climb):
            best = depth[cy, cx]
            bx, by = cx, cy
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    qx, qy = cx + dx, cy + dy
                    if 0 <= qx < w and 0 <= qy < h and occ[qy, qx] and depth[qy, qx] > best:
                        # u's far corner must stay inside the circle allowed at q.
                        fx = abs(ux - qx) + 0.5
                        fy = abs(uy - qy) + 0.5
                        allowed = depth[qy, qx] * depth_scale - 0.5 + bulge
                        if fx * fx + fy * fy <= allowed * allowed:
                            best = depth[qy, qx]
                            bx, by = qx, qy
            if bx == cx and by == cy:
                break
            cx, cy = bx, by
        r = max(depth[cy, cx] * depth_scale - 0.5 + bulge, rmin) + 1e-6
        fx = abs(ux - cx) + 0.5
        fy = abs(uy - cy) + 0.5
        r = max(r, math.sqrt(fx * fx + fy * fy) + 1e-6)
        mu = cx + 0.5
        mv = cy + 0.5
        if cx == ux and cy == uy and r < 1.5:
            # A lone cell's circle: try a 2 x 1 circle with an uncovered 4-neighbour.
            for dx, dy in ((1, 0), (0, 1), (-1, 0), (0, -1)):
                vx, vy = ux + dx, uy + dy
                vi = vy * w + vx
                if (
                    0 <= vx < w
                    and 0 <= vy < h
                    and occ[vy, vx]
                    and not (covered[vi >> 6] >> (vi & 63)) & 1
                ):
                    pu = ux + 0.5 + 0.5 * dx
                    pv = uy + 0.5 + 0.5 * dy
                    if r_pair <= _edge_distance(keep, pu, pv, 3) + bulge:
                        mu, mv, r = pu, pv, r_pair
                        break
        r2 = r * r
        # Mark every occupied square whose far corner is inside the circle.
        for jy in range(max(math.floor(mv - r), 0), min(math.floor(mv + r), h - 1) + 1):
            ey = max(abs(jy - mv), abs(jy + 1.0 - mv))
            rest = r2 - ey * ey
            if rest < 0.0:
                continue
            ex = math.sqrt(rest)
            # Far corner |x - mu| <= ex for both x = jx and x = jx + 1.
            x0 = max(math.ceil(mu - ex), 0)
            x1 = min(math.floor(mu + ex) - 1, w - 1)
            # Free squares are marked too: only occupied ones are ever looked up, and a plain
            # run of stores is faster than testing each cell first.
            if x1 >= x0:
                _set_bits(covered, jy * w + x0, jy * w + x1)
        if n == max_out:
            return out_x[:0], out_y[:0], out_r[:0]
        out_x[n] = mu
        out_y[n] = mv
        out_r[n] = r
        n += 1
    return out_x[:n], out_y[:n], out_r[:n]


@numba.njit(cache=True, nogil=True)
def _metrics_kernel(
    occ: np.ndarray, free: np.ndarray, u: np.ndarray, v: np.ndarray, r: np.ndarray
) -> tuple[int, int]:
    """(occupied cells fully inside one circle, free sample points inside any circle)."""
    h, w = occ.shape
    covered = np.zeros((h, w), np.bool_)
    lost = np.zeros((h, w), np.uint64)  # 8 x 8 sample points per free cell
    full = np.uint64(0xFFFFFFFFFFFFFFFF)
    one = np.uint64(1)
    for k in range(u.shape[0]):
        cu = u[k]
        cv = v[k]
        rr = r[k]
        r2 = rr * rr
        x0 = max(math.floor(cu - rr), 0)
        x1 = min(math.floor(cu + rr), w - 1)
        y0 = max(math.floor(cv - rr), 0)
        y1 = min(math.floor(cv + rr), h - 1)
        for jy in range(y0, y1 + 1):
            for jx in range(x0, x1 + 1):
                ex = max(abs(jx - cu), abs(jx + 1.0 - cu))
                ey = max(abs(jy - cv), abs(jy + 1.0 - cv))
                inside = ex * ex + ey * ey <= r2
                if occ[jy, jx]:
                    if inside:
                        covered[jy, jx] = True
                elif free[jy, jx] and lost[jy, jx] != full:
                    if inside:
                        lost[jy, jx] = full
                        continue
                    bits = lost[jy, jx]
                    for sy in range(8):
                        py = jy + 0.0625 + 0.125 * sy - cv
                        for sx in range(8):
                            px = jx + 0.0625 + 0.125 * sx - cu
                            if px * px + py * py <= r2:
                                bits |= one << np.uint64(sy * 8 + sx)
                    lost[jy, jx] = bits
    n_cov = 0
    n_lost = 0
    for jy in range(h):
        for jx in range(w):
            if covered[jy, jx]:
                n_cov += 1
            b = lost[jy, jx]
            while b:
                n_lost += int(b & one)
                b >>= one
    return n_cov, n_lost


# --------------------------------------------------------------------------------------------
# helpers


def _mask(occupied: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    a = np.asarray(occupied)
    if a.ndim != 2:
        raise CircleParameterError(f"occupied must be a 2-D grid, got shape {a.shape}")
    if a.dtype != np.bool_:
        a = a.astype(np.bool_)
    return np.ascontiguousarray(a).view(np.uint8)


def _to_map(
    u: FloatArray,
    v: FloatArray,
    r_cells: FloatArray,
    resolution_m: float,
    origin_xy: tuple[float, float],
    origin_yaw: float,
) -> tuple[FloatArray, FloatArray]:
    """Cell-unit circle centres/radii -> map-frame metres."""
    x, y = u * resolution_m, v * resolution_m
    if origin_yaw != 0.0:
        c, s = math.cos(origin_yaw), math.sin(origin_yaw)
        x, y = c * x - s * y, s * x + c * y
    centers = np.column_stack([x + origin_xy[0], y + origin_xy[1]]).astype(np.float64)
    return centers.reshape(-1, 2), np.asarray(r_cells * resolution_m, dtype=np.float64)


def _check_common(resolution_m: float) -> None:
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise CircleParameterError(f"resolution_m must be positive, got {resolution_m}")


# --------------------------------------------------------------------------------------------
# Algorithm 1


def thesis_circles(
    occupied: npt.ArrayLike,
    resolution_m: float,
    origin_xy: tuple[float, float] = (0.0, 0.0),
    r_th_m: float | None = None,
    r0_m: float | None = None,
    safe: bool = True,
    origin_yaw: float = 0.0,
) -> tuple[FloatArray, FloatArray]:
    """Algorithm 1 on `occupied` (bool (H, W), row 0 at the bottom).

    `r_th_m` (threshold radius) and `r0_m` (default radius) default to one cell, the thesis's
    "resolution of the grid used to define the radius". Returns (centers (N, 2) m, radii (N,) m).
    """
    _check_common(resolution_m)
    r_th = resolution_m if r_th_m is None else float(r_th_m)
    r0 = resolution_m if r0_m is None else float(r0_m)
    if r_th < 0 or r0 <= 0:
        raise CircleParameterError(f"need r_th_m >= 0 and r0_m > 0, got {r_th}, {r0}")
    mask = _mask(occupied)
    empty = np.zeros((0, 2)), np.zeros(0)
    if not mask.any():
        return empty
    n, labels, stats, cents = cv2.connectedComponentsWithStats(
        mask, connectivity=8, ltype=cv2.CV_32S
    )
    areas = stats[1:, cv2.CC_STAT_AREA]
    largest = int(np.argmax(areas)) + 1

    # Boundary points of the largest component: outer and hole borders, every traced pixel.
    # Work inside its bounding box only (1 px of padding keeps borders traceable).
    bx, by, bw, bh = (int(v) for v in stats[largest, :4])
    big = np.zeros((bh + 2, bw + 2), np.uint8)
    big[1:-1, 1:-1] = labels[by : by + bh, bx : bx + bw] == largest
    contours, _ = cv2.findContours(big, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    local = np.concatenate([c.reshape(-1, 2) for c in contours]) if contours else np.zeros((0, 2))
    local = np.unique(local.astype(np.int64), axis=0)
    pts = local + np.array([bx - 1, by - 1])

    comp_u, comp_v, comp_r = _component_circles(labels, n, stats, cents, skip=largest, safe=safe)
    if safe:
        big[local[:, 1], local[:, 0]] = 0  # what is left is the interior of thick walls
        if big.any():
            n2, lab2, st2, ce2 = cv2.connectedComponentsWithStats(
                big, connectivity=8, ltype=cv2.CV_32S
            )
            iu, iv, ir = _component_circles(lab2, n2, st2, ce2, skip=-1, safe=True)
            comp_u = np.concatenate([comp_u, iu + (bx - 1)])
            comp_v = np.concatenate([comp_v, iv + (by - 1)])
            comp_r = np.concatenate([comp_r, ir])
    # A single boundary point: r_max = 0, δx = δy = 1, so its radius is 1/2 cell (then r0).
    pt_r = np.full(len(pts), 0.5)
    if safe:
        pt_r = np.maximum(pt_r, _HALF_DIAGONAL)
    u = np.concatenate([comp_u, pts[:, 0] + 0.5])
    v = np.concatenate([comp_v, pts[:, 1] + 0.5])
    r = np.concatenate([comp_r, pt_r])
    small = r * resolution_m < r_th
    r_final = np.where(small, r0 / resolution_m, r)
    if safe:
        # r0 may be smaller than the corner bound already in `r` (fix 1): never shrink below it.
        r_final = np.maximum(r_final, r)
    r_final = r_final + _RADIUS_EPS_CELLS
    return _to_map(u, v, r_final, resolution_m, origin_xy, origin_yaw)


def _component_circles(
    labels: np.ndarray, n: int, stats: np.ndarray, cents: np.ndarray, skip: int, safe: bool
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Centroid circles (cell units) of labels 1..n-1 except `skip`."""
    cx = np.ascontiguousarray(cents[:, 0], dtype=np.float64)
    cy = np.ascontiguousarray(cents[:, 1], dtype=np.float64)
    r2, c2 = _component_extents(labels, n, cx, cy)
    dx = stats[:, cv2.CC_STAT_WIDTH].astype(np.float64)  # max - min + 1
    dy = stats[:, cv2.CC_STAT_HEIGHT].astype(np.float64)
    r = np.sqrt(r2) + np.maximum(dx, dy) / (dx + dy)
    if safe:
        r = np.maximum(r, np.sqrt(c2))
    keep = np.ones(n, bool)
    keep[0] = False
    if skip > 0:
        keep[skip] = False
    return cx[keep] + 0.5, cy[keep] + 0.5, r[keep]


# --------------------------------------------------------------------------------------------
# Our cover


class _Gather:
    """`_occupied_cells` on its own thread (small grids: on the caller's, a thread costs more)."""

    _MIN_CELLS = 1 << 18

    def __init__(self, occ: BoolGrid, n_occ: int) -> None:
        self._cells: npt.NDArray[np.int64] | None = None
        self._thread: threading.Thread | None = None
        if occ.size < self._MIN_CELLS:
            self._cells = _occupied_cells(occ, n_occ)
        else:
            self._thread = threading.Thread(target=self._run, args=(occ, n_occ), daemon=True)
            self._thread.start()

    def _run(self, occ: BoolGrid, n_occ: int) -> None:
        self._cells = _occupied_cells(occ, n_occ)

    def result(self) -> npt.NDArray[np.int64]:
        if self._thread is not None:
            self._thread.join()
        assert self._cells is not None, "the gather thread failed"
        return self._cells


def cover_circles(
    occupied: npt.ArrayLike,
    resolution_m: float,
    origin_xy: tuple[float, float] = (0.0, 0.0),
    slack_m: float | None = None,
    max_circles: int | None = None,
    origin_yaw: float = 0.0,
    avoid: npt.ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Cover every occupied cell square with circles that swallow little free space.

    Returns (centers (N, 2) m, radii (N,) m). `slack_m` is how far a circle may reach past
    the obstacle edge (default 0.2 cell); `max_circles` (if given) doubles the slack until
    the count fits. `avoid` (bool (H, W)) are the cells circles keep out of; default every
    non-occupied cell. Passing the known-free cells lets circles grow into unknown space
    (fewer circles on SLAM maps whose unknown outside is not plannable anyway).
    """
    _check_common(resolution_m)
    if slack_m is not None and not slack_m >= 0:
        raise CircleParameterError(f"slack_m must be >= 0, got {slack_m}")
    if max_circles is not None and max_circles < 1:
        raise CircleParameterError(f"max_circles must be >= 1, got {max_circles}")
    mask = _mask(occupied)
    n_occ = int(np.count_nonzero(mask))
    if n_occ == 0:
        return np.zeros((0, 2)), np.zeros(0)
    # Distance from each occupied cell centre to the nearest avoided cell centre, cells.
    if avoid is None:
        keep_out = mask
    else:
        av = _mask(avoid)
        if av.shape != mask.shape:
            raise CircleParameterError(f"avoid has shape {av.shape}, expected {mask.shape}")
        keep_out = np.where(av > 0, 0, 1).astype(np.uint8) | mask
    padded = cv2.copyMakeBorder(keep_out, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    occ = mask.view(np.bool_)
    # The occupied cells are gathered on a second thread while OpenCV computes the distance
    # transform (both release the GIL), so the gather costs no wall time of its own.
    gather = _Gather(occ, n_occ)
    # Depth only sizes the circles (coverage is tested exactly), so the 5x5 chamfer distance,
    # cheaper than the exact one, is used, scaled down to stay below the true distance (its
    # over-estimate is bounded, under 2%).
    depth = np.asarray(cv2.distanceTransform(padded, cv2.DIST_L2, 5), np.float32)[1:-1, 1:-1]
    cells = gather.result()
    slack = _DEFAULT_SLACK_CELLS if slack_m is None else slack_m / resolution_m
    budget = n_occ if max_circles is None else min(max_circles, n_occ)
    for _ in range(24):
        u, v, r = _climb_cover(occ, depth, padded, 1 / 1.03, slack, budget, _MAX_CLIMB, cells)
        if len(r):
            return _to_map(u, v, r, resolution_m, origin_xy, origin_yaw)
        slack = max(2.0 * slack, 0.25)
    raise CircleParameterError(f"no cover with at most {max_circles} circles")


# --------------------------------------------------------------------------------------------
# Metrics


def circle_metrics(
    occupied: npt.ArrayLike,
    free: npt.ArrayLike,
    resolution_m: float,
    origin_xy: tuple[float, float],
    centers: npt.ArrayLike,
    radii: npt.ArrayLike,
    origin_yaw: float = 0.0,
) -> CircleMetrics:
    """Count, coverage of occupied squares and free area swallowed (see the module docstring)."""
    _check_common(resolution_m)
    occ = _mask(occupied).astype(np.bool_)
    fr = _mask(free).astype(np.bool_) & ~occ
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    if len(c) != len(r):
        raise CircleParameterError(f"{len(c)} centres but {len(r)} radii")
    dx, dy = c[:, 0] - origin_xy[0], c[:, 1] - origin_xy[1]
    if origin_yaw != 0.0:
        cs, sn = math.cos(origin_yaw), math.sin(origin_yaw)
        dx, dy = cs * dx + sn * dy, -sn * dx + cs * dy
    u = np.ascontiguousarray(dx / resolution_m)
    v = np.ascontiguousarray(dy / resolution_m)
    rc = np.ascontiguousarray(r / resolution_m)
    n_cov, n_lost = _metrics_kernel(occ, fr, u, v, rc)
    n_occ, n_free = int(occ.sum()), int(fr.sum())
    return CircleMetrics(
        circles=len(r),
        coverage=n_cov / n_occ if n_occ else 1.0,
        free_space_lost=n_lost / (64.0 * n_free) if n_free else 0.0,
        occupied_cells=n_occ,
        free_cells=n_free,
        uncovered_cells=n_occ - n_cov,
    )


def warm_up() -> None:
    """Load (or compile) the numba kernels so that later calls time only the work."""
    from services.mapper.costs import near_obstacle_edge  # noqa: PLC0415 (only to warm it)

    occ = np.zeros((4, 4), bool)
    occ[1:3, 1:3] = True
    near_obstacle_edge(occ, 1.0, 0.5)
    for fn in (thesis_circles, cover_circles):
        c, r = fn(occ, 1.0)
        circle_metrics(occ, ~occ, 1.0, (0.0, 0.0), c, r)
