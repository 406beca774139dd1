"""Log-odds occupancy from 2-D scans and 3-D point clouds, each with its sensor pose.

The grid (H, W), row 0 at the bottom, origin = map pose of cell (0, 0)'s corner (no yaw), holds
log-odds `l = log(p / (1 - p))`. Every ray is traced with an exact grid traversal
(Amanatides-Woo: every cell the segment passes through, in order); the cells before the end
point are *misses*, the end cell of a real return is a *hit*. As in OctoMap, one insertion
(a scan or a cloud) updates each cell at most once, and a hit wins over misses of the same
insertion; updates add `logit(p_hit)` or `logit(p_miss)` and clamp to
`[logit(p_min), logit(p_max)]` (defaults: OctoMap's 0.7 / 0.4 / 0.12 / 0.97).

Scans (REP 117 semantics): a finite return in `[range_min, min(range_max, max_range)]` is a
hit; `+inf`, a reading at or beyond `range_max`, or one beyond `max_range_m` is *no return*
and clears the beam up to `no_return_clear_m` (0 = do not clear); NaN, `-inf` and readings
below `range_min` are invalid: ignored and counted.

Clouds: points are in the sensor frame, moved to the map with the sensor pose
(`Rz(yaw)·Ry(pitch)·Rx(roll)`). Only the part of each ray whose height lies in the obstacle
band `[z_min_m, z_max_m]` (above the floor, below the robot's top) is traced; a point is a hit
only when it lies inside the band, so floor and under-floor points (and points above the
robot) never mark cells, while the in-band part of their rays still clears. Points beyond
`max_range_m` clear up to that range; non-finite points and points nearer than `min_range_m`
(the robot's own body) are ignored and counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from services.mapper.maps import GridMap

FloatArray = npt.NDArray[np.float64]


class OccupancyParameterError(ValueError):
    """A log-odds or sensor parameter is out of range (the message names it)."""


def logit(p: float) -> float:
    return math.log(p / (1.0 - p))


@dataclass(frozen=True)
class LogOddsParams:
    """Sensor model (probabilities) of the log-odds update."""

    p_hit: float = 0.7
    p_miss: float = 0.4
    p_min: float = 0.12
    p_max: float = 0.97

    def __post_init__(self) -> None:
        for name in ("p_hit", "p_miss", "p_min", "p_max"):
            p = getattr(self, name)
            if not 0.0 < p < 1.0:
                raise OccupancyParameterError(f"{name} must lie in (0, 1), got {p}")
        if not (self.p_miss < 0.5 < self.p_hit and self.p_min < 0.5 < self.p_max):
            raise OccupancyParameterError(
                "need p_miss < 0.5 < p_hit and p_min < 0.5 < p_max "
                f"(got {self.p_miss}, {self.p_hit}, {self.p_min}, {self.p_max})"
            )


@dataclass
class InsertStats:
    """What one insertion did with its beams/points."""

    rays: int = 0  # rays traced (hits + cleared no-returns)
    hits: int = 0  # returns that marked a cell
    no_return: int = 0  # beams without a return (cleared up to the clear range)
    invalid: int = 0  # NaN / inf / too-near readings, ignored
    outside_band: int = 0  # cloud points below or above the obstacle band (never mark)
    outside_grid: int = 0  # hits whose cell lies outside the grid


@numba.njit(cache=True, nogil=True)
def _integrate(
    logodds: np.ndarray,
    stamp: np.ndarray,
    state: np.ndarray,
    prev: np.ndarray,
    tag: int,
    sx: np.ndarray,
    sy: np.ndarray,
    ex: np.ndarray,
    ey: np.ndarray,
    hit: np.ndarray,
    l_hit: float,
    l_miss: float,
    l_min: float,
    l_max: float,
    keep_cells: float,
    thin: bool,
) -> int:
    """Trace rays (cell units) and apply one insertion; returns hits outside the grid.

    `thin`: 8-connected Bresenham lines (one cell per step along the major axis) instead of
    the exact traversal, so a ray only clears cells it runs through, not corners it clips.

    Misses of a hit ray stop `keep_cells` before its end point, so a beam grazing a wall does
    not clear the wall cells next to its own return.
    """
    h, w = logodds.shape
    outside = 0
    eps = 1e-9
    for k in range(sx.shape[0]):
        x0 = sx[k]
        y0 = sy[k]
        dx = ex[k] - x0
        dy = ey[k] - y0
        # Clip the segment to the grid box (Liang-Barsky).
        t0 = 0.0
        t1 = 1.0
        ok = True
        for p, q in ((-dx, x0), (dx, w - eps - x0), (-dy, y0), (dy, h - eps - y0)):
            if p == 0.0:
                if q < 0.0:
                    ok = False
                    break
            else:
                t = q / p
                if p < 0.0:
                    t0 = max(t0, t)
                else:
                    t1 = min(t1, t)
        is_hit = hit[k]
        if not ok or t0 > t1:
            if is_hit:
                outside += 1
            continue
        end_inside = t1 >= 1.0
        if is_hit and not end_inside:
            outside += 1
            is_hit = False
        ax = x0 + t0 * dx
        ay = y0 + t0 * dy
        bx = x0 + t1 * dx
        by = y0 + t1 * dy
        ix = min(max(math.floor(ax), 0), w - 1)
        iy = min(max(math.floor(ay), 0), h - 1)
        jx = min(max(math.floor(bx), 0), w - 1)
        jy = min(max(math.floor(by), 0), h - 1)
        step_x = 1 if dx > 0 else -1
        step_y = 1 if dy > 0 else -1
        if thin:
            adx = abs(jx - ix)
            ady = abs(jy - iy)
            err = adx - ady
            keep2 = keep_cells * keep_cells if is_hit else -1.0
            while True:
                last = ix == jx and iy == jy
                if is_hit and (ix - jx) ** 2 + (iy - jy) ** 2 < keep2:
                    break
                if not (last and is_hit) and stamp[iy, ix] != tag:
                    stamp[iy, ix] = tag
                    prev[iy, ix] = logodds[iy, ix]
                    state[iy, ix] = 1
                    logodds[iy, ix] = min(max(prev[iy, ix] + l_miss, l_min), l_max)
                if last:
                    break
                e2 = 2 * err
                if e2 > -ady:
                    err -= ady
                    ix += step_x
                if e2 < adx:
                    err += adx
                    iy += step_y
        inf = 1e30
        if dx != 0.0:
            nx = ix + 1.0 if dx > 0 else float(ix)
            tmax_x = (nx - ax) / dx
            tdelta_x = abs(1.0 / dx)
        else:
            tmax_x = inf
            tdelta_x = inf
        if dy != 0.0:
            ny = iy + 1.0 if dy > 0 else float(iy)
            tmax_y = (ny - ay) / dy
            tdelta_y = abs(1.0 / dy)
        else:
            tmax_y = inf
            tdelta_y = inf
        n_steps = -1 if thin else abs(jx - ix) + abs(jy - iy)
        # Misses end where the remaining length to a return drops below keep_cells.
        t_stop = (t1 - t0) - keep_cells / max(math.hypot(dx, dy), eps) if is_hit else 2.0
        t_entry = 0.0
        for _ in range(n_steps + 1):
            last = ix == jx and iy == jy
            if is_hit and t_entry > t_stop:
                break
            if not (last and is_hit) and stamp[iy, ix] != tag:
                stamp[iy, ix] = tag
                prev[iy, ix] = logodds[iy, ix]
                state[iy, ix] = 1
                logodds[iy, ix] = min(max(prev[iy, ix] + l_miss, l_min), l_max)
            if last:
                break
            if tmax_x < tmax_y:
                t_entry = tmax_x
                ix += step_x
                tmax_x += tdelta_x
            else:
                t_entry = tmax_y
                iy += step_y
                tmax_y += tdelta_y
            if ix < 0 or ix >= w or iy < 0 or iy >= h:
                break
        if is_hit:
            # A hit counts from the cell's value before this insertion, whatever misses did.
            if stamp[jy, jx] != tag:
                stamp[jy, jx] = tag
                prev[jy, jx] = logodds[jy, jx]
                state[jy, jx] = 0
            if state[jy, jx] != 2:
                state[jy, jx] = 2
                logodds[jy, jx] = min(max(prev[jy, jx] + l_hit, l_min), l_max)
    return outside


_AZ_BINS = 62832  # 1e-4 rad direction bins for merging clearing-only cloud rays


@numba.njit(cache=True, nogil=True)
def _cloud_segments(
    pts: np.ndarray,
    rot: np.ndarray,
    su: float,
    sv: float,
    sz: float,
    z_min: float,
    z_max: float,
    max_range: float,
    min_range: float,
    inv_res: float,
    end_tag: np.ndarray,
    az_tag: np.ndarray,
    az_len: np.ndarray,
    az_hit: np.ndarray,
    tag: int,
    keep_cells: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """2-D segments (cell units) of a cloud's in-band rays, deduplicated.

    counts = [invalid, beyond max range, outside band, in-band returns].
    """
    n = pts.shape[0]
    h, w = end_tag.shape
    out_sx = np.empty(n, np.float64)
    out_sy = np.empty(n, np.float64)
    out_ex = np.empty(n, np.float64)
    out_ey = np.empty(n, np.float64)
    out_hit = np.empty(n, np.bool_)
    counts = np.zeros(4, np.int64)
    m = 0
    bins_used = np.empty(n, np.int64)
    nb = 0
    two_pi = 2.0 * math.pi
    for i in range(n):
        px = float(pts[i, 0])
        py = float(pts[i, 1])
        pz = float(pts[i, 2])
        if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
            counts[0] += 1
            continue
        d = math.sqrt(px * px + py * py + pz * pz)
        if d < min_range or d == 0.0:
            counts[0] += 1
            continue
        # Ray direction in the map frame, metres.
        vx = rot[0, 0] * px + rot[0, 1] * py + rot[0, 2] * pz
        vy = rot[1, 0] * px + rot[1, 1] * py + rot[1, 2] * pz
        vz = rot[2, 0] * px + rot[2, 1] * py + rot[2, 2] * pz
        far = d > max_range
        if far:
            f = max_range / d
            vx *= f
            vy *= f
            vz *= f
            counts[1] += 1
        ez = sz + vz
        in_band = (not far) and z_min <= ez <= z_max
        if not far and not in_band:
            counts[2] += 1
        if in_band:
            counts[3] += 1
        # Part of the ray inside the height band.
        if vz == 0.0:
            if z_min <= sz <= z_max:
                t0, t1 = 0.0, 1.0
            else:
                continue
        else:
            ta = (z_min - sz) / vz
            tb = (z_max - sz) / vz
            t0 = min(max(min(ta, tb), 0.0), 1.0)
            t1 = min(max(ta, tb, 0.0), 1.0)
        if in_band:
            t1 = 1.0
        if not in_band and t1 <= t0:
            continue
        ux = vx * inv_res
        uy = vy * inv_res
        if t0 == 0.0:
            b = int((math.atan2(uy, ux) + math.pi) / two_pi * _AZ_BINS) % _AZ_BINS
            length = t1 * math.sqrt(ux * ux + uy * uy)
            if az_tag[b] != tag:
                az_tag[b] = tag
                az_len[b] = 0.0
                az_hit[b] = 0.0
                bins_used[nb] = b
                nb += 1
            if in_band:
                # A return also clears its prefix: clearing rays along it are not needed.
                az_hit[b] = max(az_hit[b], length)
                jx = math.floor(su + ux)
                jy = math.floor(sv + uy)
                if 0 <= jx < w and 0 <= jy < h:
                    if end_tag[jy, jx] == tag:
                        continue  # same 2-D ray as an earlier return
                    end_tag[jy, jx] = tag
            else:
                az_len[b] = max(az_len[b], length)
                continue
        out_sx[m] = su + t0 * ux
        out_sy[m] = sv + t0 * uy
        out_ex[m] = su + t1 * ux
        out_ey[m] = sv + t1 * uy
        out_hit[m] = in_band
        m += 1
    for k in range(nb):
        b = bins_used[k]
        if az_len[b] <= az_hit[b] - keep_cells:
            continue
        ang = (b + 0.5) / _AZ_BINS * two_pi - math.pi
        out_sx[m] = su
        out_sy[m] = sv
        out_ex[m] = su + az_len[b] * math.cos(ang)
        out_ey[m] = sv + az_len[b] * math.sin(ang)
        out_hit[m] = False
        m += 1
    return out_sx[:m], out_sy[:m], out_ex[:m], out_ey[:m], out_hit[:m], counts


def rotation_rpy(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Rz(yaw)·Ry(pitch)·Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


class LogOddsGrid:
    """A fixed-extent log-odds grid that scans and clouds are integrated into."""

    def __init__(
        self,
        width: int,
        height: int,
        resolution_m: float,
        origin_x: float = 0.0,
        origin_y: float = 0.0,
        params: LogOddsParams | None = None,
        keep_before_hit_m: float = 0.0,
        thin_rays: bool = False,
    ) -> None:
        if width <= 0 or height <= 0:
            raise OccupancyParameterError(f"grid size must be positive, got {width}x{height}")
        if not (math.isfinite(resolution_m) and resolution_m > 0):
            raise OccupancyParameterError(f"resolution_m must be positive, got {resolution_m}")
        self.width, self.height = int(width), int(height)
        self.resolution_m = float(resolution_m)
        self.origin_x, self.origin_y = float(origin_x), float(origin_y)
        self.params = params or LogOddsParams()
        if not keep_before_hit_m >= 0:
            raise OccupancyParameterError(
                f"keep_before_hit_m must be >= 0, got {keep_before_hit_m}"
            )
        self.keep_before_hit_m = float(keep_before_hit_m)  # misses stop this short of a return
        self.thin_rays = bool(thin_rays)  # 8-connected lines instead of the exact traversal
        self.l_hit = logit(self.params.p_hit)
        self.l_miss = logit(self.params.p_miss)
        self.l_min = logit(self.params.p_min)
        self.l_max = logit(self.params.p_max)
        shape = (self.height, self.width)
        self.logodds = np.zeros(shape, np.float32)
        self._stamp = np.zeros(shape, np.int32)  # insertion tag of the last update per cell
        self._state = np.zeros(shape, np.int8)  # 1 = missed, 2 = hit in that insertion
        self._prev = np.zeros(shape, np.float32)  # value before that insertion
        self._end_tag = np.zeros(shape, np.int32)  # cloud return cells already traced
        self._az_tag = np.zeros(_AZ_BINS, np.int32)  # cloud clearing directions already seen
        self._az_len = np.zeros(_AZ_BINS, np.float64)  # longest clearing ray per direction
        self._az_hit = np.zeros(_AZ_BINS, np.float64)  # longest return per direction
        self._tag = 0
        self.insertions = 0

    # -- geometry ---------------------------------------------------------------------------

    def to_cells(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Map-frame metres -> continuous cell units (cell (0,0) spans [0,1]^2)."""
        return (x - self.origin_x) / self.resolution_m, (y - self.origin_y) / self.resolution_m

    # -- insertion --------------------------------------------------------------------------

    def _trace(
        self, sx: FloatArray, sy: FloatArray, ex: FloatArray, ey: FloatArray, hit: np.ndarray
    ) -> int:
        self._tag += 1
        if self._tag >= np.iinfo(np.int32).max:
            self._stamp[:] = 0
            self._tag = 1
        self.insertions += 1
        su, sv = self.to_cells(sx, sy)
        eu, ev = self.to_cells(ex, ey)
        return int(
            _integrate(
                self.logodds,
                self._stamp,
                self._state,
                self._prev,
                self._tag,
                np.ascontiguousarray(su, np.float64),
                np.ascontiguousarray(sv, np.float64),
                np.ascontiguousarray(eu, np.float64),
                np.ascontiguousarray(ev, np.float64),
                np.ascontiguousarray(hit, np.bool_),
                self.l_hit,
                self.l_miss,
                self.l_min,
                self.l_max,
                self.keep_before_hit_m / self.resolution_m,
                self.thin_rays,
            )
        )

    def insert_scan(
        self,
        ranges: npt.ArrayLike,
        angle_min_rad: float,
        angle_increment_rad: float,
        range_min_m: float,
        range_max_m: float,
        sensor_x: float,
        sensor_y: float,
        sensor_yaw: float,
        max_range_m: float | None = None,
        no_return_clear_m: float = 0.0,
    ) -> InsertStats:
        """Integrate one planar scan; beam i points at `yaw + angle_min + i·increment`."""
        r = np.asarray(ranges, dtype=np.float64).reshape(-1)
        limit = range_max_m if max_range_m is None else min(range_max_m, max_range_m)
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(r) & (r >= range_min_m) & (r < range_max_m) & (r <= limit)
            no_ret = (np.isposinf(r) | (r >= range_max_m) | (r > limit)) & ~np.isnan(r)
        invalid = ~(valid | no_ret)
        stats = InsertStats(
            hits=int(valid.sum()), no_return=int(no_ret.sum()), invalid=int(invalid.sum())
        )
        clear_m = min(no_return_clear_m, limit)
        use = valid | (no_ret & (clear_m > 0))
        if not use.any():
            return stats
        idx = np.flatnonzero(use)
        length = np.where(valid[idx], r[idx], clear_m)
        ang = sensor_yaw + angle_min_rad + idx * angle_increment_rad
        ex = sensor_x + length * np.cos(ang)
        ey = sensor_y + length * np.sin(ang)
        sx = np.full(len(idx), float(sensor_x))
        sy = np.full(len(idx), float(sensor_y))
        stats.rays = len(idx)
        stats.outside_grid = self._trace(sx, sy, ex, ey, valid[idx])
        stats.hits -= stats.outside_grid
        return stats

    def insert_cloud(
        self,
        points: npt.ArrayLike,
        sensor_pose: tuple[float, float, float, float, float, float],
        z_min_m: float,
        z_max_m: float,
        max_range_m: float = 10.0,
        min_range_m: float = 0.0,
    ) -> InsertStats:
        """Integrate a cloud (N, 3) in the sensor frame; pose = (x, y, z, roll, pitch, yaw).

        Rays that project onto the same 2-D ray are traced once: returns by their end cell,
        clearing-only rays by their direction (1e-4 rad bins, longest kept, dropped when a
        return in the same direction reaches at least as far).
        """
        if not z_min_m < z_max_m:
            raise OccupancyParameterError(f"need z_min_m < z_max_m, got {z_min_m}, {z_max_m}")
        if not max_range_m > 0:
            raise OccupancyParameterError(f"max_range_m must be positive, got {max_range_m}")
        p = np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        x, y, z, roll, pitch, yaw = (float(v) for v in sensor_pose)
        rot = rotation_rpy(roll, pitch, yaw)
        self._tag += 1
        if self._tag >= np.iinfo(np.int32).max:
            self._stamp[:] = 0
            self._end_tag[:] = 0
            self._az_tag[:] = 0
            self._tag = 1
        self.insertions += 1
        sx, sy, ex, ey, hit, counts = _cloud_segments(
            p,
            rot,
            (x - self.origin_x) / self.resolution_m,
            (y - self.origin_y) / self.resolution_m,
            z,
            z_min_m,
            z_max_m,
            max_range_m,
            min_range_m,
            1.0 / self.resolution_m,
            self._end_tag,
            self._az_tag,
            self._az_len,
            self._az_hit,
            self._tag,
            self.keep_before_hit_m / self.resolution_m,
        )
        stats = InsertStats(
            invalid=int(counts[0]),
            no_return=int(counts[1]),
            outside_band=int(counts[2]),
            rays=len(sx),
        )
        outside = int(
            _integrate(
                self.logodds,
                self._stamp,
                self._state,
                self._prev,
                self._tag,
                sx,
                sy,
                ex,
                ey,
                hit,
                self.l_hit,
                self.l_miss,
                self.l_min,
                self.l_max,
                self.keep_before_hit_m / self.resolution_m,
                self.thin_rays,
            )
        )
        stats.outside_grid = outside
        stats.hits = int(counts[3]) - outside
        return stats

    # -- output -----------------------------------------------------------------------------

    def restore(self, occupancy: npt.ArrayLike) -> int:
        """Seed the grid from an occupancy image of the same extent (int8 (H, W): -1 unknown,
        else round(100·p)), e.g. the last map a mapper published before it was restarted.

        Observed cells take the (clamped) log-odds of their probability and count as observed;
        unknown ones stay unknown. Returns the number of observed cells.
        """
        occ = np.asarray(occupancy)
        if occ.shape != self.logodds.shape:
            raise OccupancyParameterError(
                f"restore: occupancy of shape {occ.shape} does not fit the {self.width}x"
                f"{self.height} grid"
            )
        seen = occ >= 0
        p = np.clip(occ.astype(np.float64) / 100.0, 1e-6, 1.0 - 1e-6)
        lo = np.clip(np.log(p / (1.0 - p)), self.l_min, self.l_max).astype(np.float32)
        self._tag += 1  # a tag of its own, so the next insertion sees these cells as old
        self.logodds[seen] = lo[seen]
        self._stamp[seen] = self._tag
        return int(seen.sum())

    def observed(self) -> npt.NDArray[np.bool_]:
        """Cells some insertion has updated."""
        return self._stamp > 0

    def occupancy(self) -> npt.NDArray[np.int8]:
        """int8 (H, W): -1 never observed, else round(100·p)."""
        p = 1.0 / (1.0 + np.exp(-self.logodds.astype(np.float64)))
        occ = np.rint(100.0 * p).astype(np.int8)
        occ[~self.observed()] = -1
        return occ

    def to_gridmap(self, source: str = "live") -> GridMap:
        return GridMap(
            occupancy=self.occupancy(),
            resolution_m=self.resolution_m,
            origin_x=self.origin_x,
            origin_y=self.origin_y,
            source=source,
        )
