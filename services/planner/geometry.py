"""Exact geometry among circles: the spatial index every planner checks against.

The world is the mapper's circle set: centres (N, 2) and radii (N,) in metres, plus
rectangular bounds. A point is strictly safe when its distance to every circle's edge is at
least the margin, i.e. |p - c| ≥ r + margin for every circle.

- `CircleIndex` keeps the inflated circles in a uniform grid (CSR layout: cell k holds
  `items[first[k]:first[k + 1]]`), each circle registered in every cell its inflated disk's
  bounding box touches. `_segment_free` visits exactly the cells a segment crosses and
  computes the exact segment-to-centre distance of each circle there, so an edge is checked
  whole, never sampled, and no edge can clip a circle between two checked points. It is a
  numba function, callable from Python and from the compiled planners (`compiled.py`) alike.
- `raster_regions` proves disconnection: a cell is marked blocked only if an inflated circle
  covers it entirely, so the raster's free set contains the true free space.
- `segment_clearances` / `path_clearance` are the independent exact clearance of a
  polyline over every circle (numpy, no index), used to certify every returned path.
"""

from __future__ import annotations

import math

import cv2
import numba as nb
import numpy as np
import numpy.typing as npt

from services.planner.errors import InvalidRequest


@nb.njit(cache=True, error_model="numpy")
def _segment_free(
    ax: float,
    ay: float,
    bx: float,
    by: float,
    data: npt.NDArray[np.float64],
    first: npt.NDArray[np.int64],
    items: npt.NDArray[np.int32],
    meta: npt.NDArray[np.float64],
) -> bool:
    """True when segment a-b keeps |p - c|² ≥ R² for every indexed circle (data: cx, cy, R²).

    `meta` = (x0, y0, cell, nx, ny). Visits exactly the cells the segment passes through,
    row by row; a circle is registered in every cell its inflated disk's bounding box touches,
    so any circle the segment comes too close to is seen in at least one visited cell.
    """
    x0 = meta[0]
    y0 = meta[1]
    cell = meta[2]
    nx = int(meta[3])
    ny = int(meta[4])
    dx = bx - ax
    dy = by - ay
    dd = dx * dx + dy * dy
    ylo = min(ay, by)
    yhi = max(ay, by)
    iy0 = max(math.floor((ylo - y0) / cell), 0)
    iy1 = min(math.floor((yhi - y0) / cell), ny - 1)
    for iy in range(iy0, iy1 + 1):
        # x-extent of the segment within this row's band [yb0, yb1]
        yb0 = max(y0 + iy * cell, ylo)
        yb1 = min(y0 + (iy + 1) * cell, yhi)
        if dy != 0.0:
            xa = ax + (yb0 - ay) / dy * dx
            xb = ax + (yb1 - ay) / dy * dx
        else:
            xa = ax
            xb = bx
        xlo = min(xa, xb)
        xhi = max(xa, xb)
        ix0 = max(math.floor((xlo - x0) / cell), 0)
        ix1 = min(math.floor((xhi - x0) / cell), nx - 1)
        for ix in range(ix0, ix1 + 1):
            k = iy * nx + ix
            for j in range(first[k], first[k + 1]):
                i = items[j]
                cx = data[i, 0]
                cy = data[i, 1]
                t = 0.0
                if dd > 0.0:
                    t = ((cx - ax) * dx + (cy - ay) * dy) / dd
                    t = min(1.0, max(0.0, t))
                px = ax + t * dx - cx
                py = ay + t * dy - cy
                if px * px + py * py < data[i, 2]:
                    return False
    return True


@nb.njit(cache=True)
def _raster_blocked(
    data: npt.NDArray[np.float64], x0: float, y0: float, res: float, nx: int, ny: int
) -> npt.NDArray[np.uint8]:
    """1 where a cell lies entirely inside an inflated circle (all four corners within R)."""
    out = np.zeros((ny, nx), np.uint8)
    for i in range(data.shape[0]):
        cx = data[i, 0]
        cy = data[i, 1]
        r = math.sqrt(data[i, 2])
        ix0 = max(math.floor((cx - r - x0) / res), 0)
        ix1 = min(math.floor((cx + r - x0) / res), nx - 1)
        iy0 = max(math.floor((cy - r - y0) / res), 0)
        iy1 = min(math.floor((cy + r - y0) / res), ny - 1)
        for iy in range(iy0, iy1 + 1):
            ya = y0 + iy * res - cy
            yb = ya + res
            fy = max(ya * ya, yb * yb)  # farthest corner, y part
            for ix in range(ix0, ix1 + 1):
                xa = x0 + ix * res - cx
                xb = xa + res
                if max(xa * xa, xb * xb) + fy <= data[i, 2]:
                    out[iy, ix] = 1
    return out


def segment_clearances(
    waypoints: npt.ArrayLike, centers: npt.ArrayLike, radii: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Exact least distance from each segment of a polyline to any circle's edge, m (M-1,)."""
    p = np.asarray(waypoints, np.float64).reshape(-1, 2)
    c = np.asarray(centers, np.float64).reshape(-1, 2)
    r = np.asarray(radii, np.float64).reshape(-1)
    if len(p) < 2:
        p = np.vstack([p, p])
    if len(c) == 0:
        return np.full(len(p) - 1, np.inf)
    starts, ends = p[:-1], p[1:]
    out = np.empty(len(starts))
    chunk = max(1, 2_000_000 // len(c))  # bound the (segments x circles) temporaries
    for s in range(0, len(starts), chunk):
        a, b = starts[s : s + chunk], ends[s : s + chunk]
        d = b - a  # (M, 2)
        dd = np.einsum("ij,ij->i", d, d)[:, None]
        rel = c[None, :, :] - a[:, None, :]  # (M, N, 2)
        t = np.einsum("mnk,mk->mn", rel, d) / np.where(dd > 0, dd, 1.0)
        t = np.clip(t, 0.0, 1.0)
        closest = a[:, None, :] + t[..., None] * d[:, None, :]
        dist = np.linalg.norm(closest - c[None, :, :], axis=2) - r[None, :]
        out[s : s + len(a)] = dist.min(axis=1)
    return out


def path_clearance(waypoints: npt.ArrayLike, centers: npt.ArrayLike, radii: npt.ArrayLike) -> float:
    """Exact least distance from any point of the polyline to any circle's edge, m (inf if none)."""
    return float(np.min(segment_clearances(waypoints, centers, radii)))


def polyline_length(waypoints: npt.ArrayLike) -> float:
    p = np.asarray(waypoints, np.float64).reshape(-1, 2)
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) if len(p) > 1 else 0.0


class CircleIndex:
    """Circles inflated by a margin, in a uniform grid for exact point and segment queries."""

    def __init__(
        self,
        centers: npt.ArrayLike,
        radii: npt.ArrayLike,
        margin_m: float,
        bounds: tuple[float, float, float, float],
        cell_m: float | None = None,
    ) -> None:
        c = np.asarray(centers, np.float64).reshape(-1, 2)
        r = np.asarray(radii, np.float64).reshape(-1)
        if len(c) != len(r):
            raise InvalidRequest(f"{len(c)} circle centres but {len(r)} radii")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(r)) and np.all(r >= 0)):
            raise InvalidRequest("circle centres and radii must be finite, radii >= 0")
        if not (math.isfinite(margin_m) and margin_m >= 0):
            raise InvalidRequest(f"margin must be finite and >= 0, got {margin_m}")
        xmin, ymin, xmax, ymax = (float(v) for v in bounds)
        if not (xmax > xmin and ymax > ymin):
            raise InvalidRequest(f"bounds {bounds} are empty (need xmin < xmax, ymin < ymax)")
        self.centers, self.radii, self.margin_m = c, r, float(margin_m)
        self.bounds = (xmin, ymin, xmax, ymax)
        inflated = r + margin_m
        self.data = np.column_stack([c, inflated * inflated]) if len(c) else np.zeros((0, 3))
        if cell_m is None:  # about two inflated radii, at most 256 cells a side
            typical = float(np.median(inflated)) if len(c) else 1.0
            cell_m = max(2.0 * typical, max(xmax - xmin, ymax - ymin) / 256.0, 1e-3)
        self.cell_m = float(cell_m)
        nx = max(1, math.ceil((xmax - xmin) / cell_m))
        ny = max(1, math.ceil((ymax - ymin) / cell_m))
        self.meta = np.array([xmin, ymin, cell_m, nx, ny], np.float64)
        # register every circle in each cell its inflated bounding box touches (CSR layout)
        ix0 = np.clip(np.floor((c[:, 0] - inflated - xmin) / cell_m), 0, nx - 1).astype(np.int64)
        ix1 = np.clip(np.floor((c[:, 0] + inflated - xmin) / cell_m), 0, nx - 1).astype(np.int64)
        iy0 = np.clip(np.floor((c[:, 1] - inflated - ymin) / cell_m), 0, ny - 1).astype(np.int64)
        iy1 = np.clip(np.floor((c[:, 1] + inflated - ymin) / cell_m), 0, ny - 1).astype(np.int64)
        cells: list[npt.NDArray[np.int64]] = []
        owners: list[npt.NDArray[np.int64]] = []
        for i in range(len(c)):
            gy, gx = np.mgrid[iy0[i] : iy1[i] + 1, ix0[i] : ix1[i] + 1]
            cells.append((gy * nx + gx).ravel())
            owners.append(np.full(gy.size, i, np.int64))
        cell_ids = np.concatenate(cells) if cells else np.zeros(0, np.int64)
        owner_ids = np.concatenate(owners) if owners else np.zeros(0, np.int64)
        order = np.argsort(cell_ids, kind="stable")
        self.items = owner_ids[order].astype(np.int32)
        counts = np.bincount(cell_ids, minlength=nx * ny)
        self.first = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self._regions: tuple[npt.NDArray[np.int32], float] | None = None

    def inside_bounds(self, x: float, y: float) -> bool:
        xmin, ymin, xmax, ymax = self.bounds
        return xmin <= x <= xmax and ymin <= y <= ymax

    def point_free(self, x: float, y: float) -> bool:
        return bool(_segment_free(x, y, x, y, self.data, self.first, self.items, self.meta))

    def segment_free(self, ax: float, ay: float, bx: float, by: float) -> bool:
        return bool(_segment_free(ax, ay, bx, by, self.data, self.first, self.items, self.meta))

    def nearest_edge_m(self, x: float, y: float) -> float:
        """Distance from (x, y) to the nearest circle's edge, m (inf without circles)."""
        if len(self.centers) == 0:
            return math.inf
        return float(np.min(np.hypot(*(self.centers - (x, y)).T) - self.radii))

    def raster_regions(
        self, resolution_m: float | None = None
    ) -> tuple[npt.NDArray[np.int32], float]:
        """8-connected labels of the cells not wholly inside an inflated circle, and the cell size.

        The free cells form a superset of the free space, so different labels prove that no
        path joins two points (label 0 = blocked).
        """
        xmin, ymin, xmax, ymax = self.bounds
        extent = max(xmax - xmin, ymax - ymin)
        res = resolution_m or max(extent / 600.0, 0.02)
        nx = max(1, math.ceil((xmax - xmin) / res))
        ny = max(1, math.ceil((ymax - ymin) / res))
        blocked = _raster_blocked(self.data, xmin, ymin, res, nx, ny)
        _, labels = cv2.connectedComponents(1 - blocked, connectivity=8)
        return labels.astype(np.int32), res

    def connected(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        """False only if a and b provably lie in different free regions (raster check)."""
        if self._regions is None:  # computed once per index: the world does not change
            self._regions = self.raster_regions()
        labels, res = self._regions
        xmin, ymin, _, _ = self.bounds
        ny, nx = labels.shape

        def label(p: tuple[float, float]) -> int:
            ix = min(max(int((p[0] - xmin) / res), 0), nx - 1)
            iy = min(max(int((p[1] - ymin) / res), 0), ny - 1)
            return int(labels[iy, ix])

        la, lb = label(a), label(b)
        return la != 0 and la == lb

    def shortcut(self, waypoints: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Greedy string pulling: from each kept point jump to the farthest exactly-free one."""
        p = np.asarray(waypoints, np.float64)
        if len(p) <= 2:
            return p.copy()
        out = [p[0]]
        i = 0
        while i < len(p) - 1:
            j = len(p) - 1
            while j > i + 1 and not self.segment_free(p[i, 0], p[i, 1], p[j, 0], p[j, 1]):
                j -= 1
            out.append(p[j])
            i = j
        return np.array(out)
