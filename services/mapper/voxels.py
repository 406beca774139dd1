"""Height-aware log-odds occupancy: a voxel grid over the robot's band, fed by scans and clouds.

The grid has the x/y extent, cell size, origin and row order of `LogOddsGrid` (W x H columns,
row 0 at the bottom, origin = map pose of cell (0, 0)'s corner, no yaw) and `L` layers of
`voxel_m` over the obstacle band `[band_min_m, band_max_m)` above the floor (floor + epsilon up
to the robot's top; default [0.05, 1.65) m in 32 layers of 5 cm). Everything below the band
(the floor) and above it (ceilings, overhangs the robot walks under) is not mapped.

Insertion. Every beam (a scan's beams and a cloud's points, with the sensor pose x, y, z, roll,
pitch, yaw; rotation `Rz(yaw)·Ry(pitch)·Rx(roll)`) is clipped to the grid's box and traced with
an exact 3-D voxel traversal (Amanatides & Woo 1987: every voxel the segment passes through, in
order). Voxels before the end point are *misses*; the end voxel of a real return inside the
band is a *hit*. A point below or above the band (a floor return, a ceiling) clears the in-band
part of its ray and never marks. As in OctoMap (Hornung et al. 2013) one insertion updates each
voxel at most once and a hit wins over misses of the same insertion: pass 1 traces every ray
into per-column bit masks (one bit per layer for "missed", one for "hit"), pass 2 applies
`logit(p_hit)` / `logit(p_miss)` once per marked voxel and clamps to `[logit(p_min),
logit(p_max)]` (`LogOddsParams`). Misses of a real return stop `keep_before_hit_m` short of it
(in or out of the band), so a beam does not clear the voxels next to its own return.

Grazing rays. The voxel that holds a low obstacle's top surface is partly free (above the
surface), and rays that pass just over the top on their way to the floor behind it cross that
voxel; left alone they would erase the obstacle's top every frame. Each column remembers the
height of the highest return seen in its top occupied voxel (`surface`, mm); a miss on that
voxel counts only when the ray goes through it no higher than `surface - graze_tol_m` (or
leaves it through its bottom face, i.e. crosses the voxel's whole height). A ray over the
surface is spared, a ray through where the surface was measured (the obstacle is gone) clears
it. With no recorded surface (a restored map, a top voxel uncovered by clearing above it) the
voxel's top face stands in for it.

Scans follow REP 117 as in `LogOddsGrid`: a finite return in `[range_min, min(range_max,
max_range)]` is a hit, `+inf` / at or beyond the limit is no return and clears up to
`no_return_clear_m`, NaN / `-inf` / below `range_min` are invalid. Cloud points beyond
`max_range_m` clear up to that range; points nearer than `min_range_m` (the robot's own body)
are ignored; so are non-finite points and *absurd* ones (farther than `absurd_range_m`, or, for
a forward-looking sensor such as a depth camera, at or behind the image plane: x <= 0). An
insertion whose sensor pose is not finite, or lies farther from the grid's box than the
sensor's reach, is rejected as a whole. Every kind is counted in `VoxelStats`; none changes the
map.

Projection (what the planner uses). A column is an obstacle when any voxel of it is occupied
(`round(100·p) >= occupied_threshold`). `occupancy()` is int8 (H, W) like
`LogOddsGrid.occupancy()`: -1 where no voxel of the column was ever observed, else
`round(100·p)` of the column's highest log-odds over its *observed* voxels. Unknown voxels do
not count: the 2-D lidar observes one layer only, and treating the other layers as p = 0.5
would mark every column it sweeps (at a 50 threshold) or leave it unknown forever; the
obstacle that may hide in an unobserved layer is what the depth camera and the 3-D lidar are
for. This is Nav2's voxel layer with its default `unknown_threshold` (any observed voxel makes a
column known); `min_observed_voxels` > 1 reports columns with fewer observed voxels (and no
obstacle) as unknown instead. The height grid holds per column the top of the highest occupied
voxel (m above the floor: `band_min + (layer + 1)·voxel_m`), 0 where none. Both read per-column
summaries (highest log-odds, top occupied layer, observed count) that pass 2 keeps up to date
for the columns it touched, so a projection costs O(W·H), not O(W·H·L).

Moving obstacles. People walk through the map. Log-odds misses clear the voxels a body filled
only where later rays cross them, and many are never crossed again (the 2-D lidar sweeps one
layer, the 3-D lidar's rings and the camera's rows leave gaps between them), so a walking
person would leave a trail of occupied columns that blocks corridors. The grid keeps evidence
of motion instead, in the spirit of the decaying voxels of the spatio-temporal voxel layer
(Macenski et al., "Spatio-Temporal Voxel Layer: A View on Robot Perception for the Dynamic
World", 2020), but with rays, not time alone, deciding what goes:

- Mark. A hit on a voxel the map had observed free (log-odds <= logit(`transient_free_p`):
  rays have passed through it; by default one miss will do, as a walking robot's rays cross
  most places only once or twice before someone steps in) marks it *transient*: something
  moved in. Rays end at a static obstacle's surface, so its voxels are not observed free
  before they are hit (a box seen for the first time is ordinary and stays, as before).
- Clear. A column's transient voxels are set back to the free threshold (the next hit brings
  a returning person back) when all of these hold: none of them has been hit for
  `transient_hold_s`; since that last hit a ray has passed through one of them (free where
  something was hit: it has gone; a walking thing is a vertical body, so the layer a ray does
  cross stands for the layers no ray crosses); every occupied voxel of the column is transient
  (otherwise it held something before the motion, and is static); and no column within
  `EDGE_CELLS` holds a static obstacle (otherwise it may be that obstacle's partly free edge
  or corner, and is kept).
- Stay. A column hit for `transient_confirm_s` with no gap of `transient_hold_s` (a person
  who stops and stays, an object put down in view), or still waiting that long after its last
  hit for a ray through it, becomes static: its voxels stay and only misses clear them.
- Time is the insertion's `stamp_ns` (the sensor message's stamp: simulated time in the
  simulator, never the wall clock), so lockstep runs repeat to the bit; the clock never goes
  back, and without stamps it stands still (nothing is cleared or confirmed).

Why static obstacles do not erode. The voxels of a static obstacle that rays do cross before
hitting it are the partly free ones at its surface: a desk's top voxel, crossed by rays on their
way over it to the floor, and a wall's face voxels, crossed by grazing rays. Both may be marked
transient. The desk's top is the column's top occupied voxel, and the grazing guard above does
not count rays over its surface as misses, so they are no evidence; a face voxel's column lies
within two cells of other columns of the same face that were hit without being crossed first,
which are static, so it is kept; and an obstacle seen before any motion is static in every
column. A ray at a layer where a column has no transient voxel (the 2-D lidar passing over a
low box) is never evidence.

Limits. It cannot clear: a trail that no ray passes through after the person has left (behind
an occluder, out of every sensor's view, or in the shadow of a person who stays; it becomes
static after `transient_confirm_s`); a person's columns within two cells of a static obstacle
(a person brushing past a desk or a wall); where a person stood for `transient_confirm_s` or
more; voxels of a person that were unknown when hit (the robot first looks where someone
stands, or a walking robot's rays had not crossed them yet: the upper layers, which only the
3-D lidar's rising rings reach, most often). It may clear what was put down where the floor
had been seen free and was seen for less than `transient_confirm_s`, if a ray then crosses one
of its partly free voxels: a moved-in obstacle may lose columns at its edges (its interior's
voxels are crossed by no ray, and a low one is never cleared by rays passing over it). These
arguments, and tests in rooms and an office with the robot standing and walking, are what
the rule's safety rests on, not a proof: a static obstacle's column crossed by rays before and
after its hits, with every column within two cells transient too, would be cleared. Hold
and confirm are per column, not per voxel. When the table of transient columns is full, further
motion hits are plain hits, as without the rule (counted in `transient_unmarked`).

Memory, for W·H columns of L <= 64 layers: log-odds int16 per voxel (fixed point, 1/1000 of a
log-odds unit; a sentinel marks unknown) = 2·W·H·L bytes; per column the two uint64 insertion
masks (16 B), highest-hit height (uint16), touched-list slot (int32), highest log-odds (int16),
top layer (int8), observed count (uint8), surface height (uint16) and transient-table slot
(int32) = 32 B; the transient table holds `transient_capacity` columns (default one in 16),
each with its column (int32), layer mask (uint64) and three stamps (int64: last hit, first hit,
last ray through) = 36 B, 2.25 B a column. A 50 x 50 m floor at 5 cm (1000 x 1000 columns x
32 layers) costs 64 MB + 32 MB + 2.25 MB = 98.25 MB (`nbytes`); a per-voxel int32 insertion
tag (the 2-D grid's dedup) would cost 128 MB on its own, a per-voxel int64 hit stamp 256 MB.

Restore. `restore(occupancy, heights)` seeds the grid from a published occupancy image (and
the height grid published with it, when there is one): an occupied column gets its log-odds in
every layer from the band's bottom to its published height (the whole band without a height),
so it stays an obstacle of that height; a free column gets its free log-odds in every layer, but
never freer than one miss (`logit(p_miss)`), because the image cannot say which layers were
seen and a low obstacle that shows up there must take one hit, not several, to appear; unknown
columns stay unknown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from services.mapper.maps import GridMap
from services.mapper.occupancy import (
    LogOddsParams,
    OccupancyParameterError,
    logit,
    rotation_rpy,
)

FloatArray = npt.NDArray[np.float64]
Pose6 = tuple[float, float, float, float, float, float]  # x, y, z (m), roll, pitch, yaw (rad)

LOGODDS_SCALE = 1000.0  # int16 voxel value = round(log-odds · scale)
UNKNOWN = -32768  # int16 sentinel: never observed (below every clamped value)
NO_SURFACE = 0xFFFF  # uint16 `surface`: no return recorded in the column's top voxel
MAX_LAYERS = 64  # one bit per layer in a uint64 mask
EDGE = -2  # transient-table slot of a column settled as a static obstacle's edge (not in it)
EDGE_CELLS = 2  # a column this near a static obstacle's column (in cells) may be its edge
_EPS = 1e-9  # keeps clipped end points inside the box (index units)


@dataclass
class VoxelStats:
    """What one insertion did with its beams or points."""

    rays: int = 0  # rays traced (returns + clearing rays)
    hits: int = 0  # returns that marked a voxel
    no_return: int = 0  # beams without a return / points beyond max range (cleared only)
    invalid: int = 0  # NaN / inf readings and points, below a scan's range_min
    too_near: int = 0  # cloud points nearer than min_range_m (the robot's body)
    absurd: int = 0  # points beyond absurd_range_m, or behind a forward-only sensor
    outside_band: int = 0  # returns below or above the band (clear, never mark)
    outside_grid: int = 0  # in-band returns whose voxel lies outside the grid
    pose_rejected: bool = False  # the sensor pose was unusable: nothing inserted


# --------------------------------------------------------------------------------------------
# kernels (index units: x, y in cells, z in layers; voxel (i, j, k) spans [i, i+1) x ...)


@numba.njit(cache=True, nogil=True)
def _walk(
    sx: float,
    sy: float,
    sz: float,
    ex: float,
    ey: float,
    ez: float,
    w: int,
    h: int,
    nl: int,
    vox: np.ndarray,
    tio: np.ndarray,
) -> tuple[int, bool]:
    """Voxels the segment s -> e crosses inside the box [0, w) x [0, h) x [0, nl), in order.

    Writes voxel indices to `vox[:n]` (n, 3) and the segment parameters t (0 at s, 1 at e) at
    which it enters and leaves each one to `tio[:n]` (n, 2); returns (n, end point inside).
    """
    dx = ex - sx
    dy = ey - sy
    dz = ez - sz
    # Clip to the box (Liang-Barsky).
    t0 = 0.0
    t1 = 1.0
    for p, q in (
        (-dx, sx),
        (dx, w - _EPS - sx),
        (-dy, sy),
        (dy, h - _EPS - sy),
        (-dz, sz),
        (dz, nl - _EPS - sz),
    ):
        if p == 0.0:
            if q < 0.0:
                return 0, False
        else:
            t = q / p
            if p < 0.0:
                t0 = max(t0, t)
            else:
                t1 = min(t1, t)
    if t0 > t1:
        return 0, False
    end_inside = t1 >= 1.0
    ax = sx + t0 * dx
    ay = sy + t0 * dy
    az = sz + t0 * dz
    ix = min(max(math.floor(ax), 0), w - 1)
    iy = min(max(math.floor(ay), 0), h - 1)
    iz = min(max(math.floor(az), 0), nl - 1)
    jx = min(max(math.floor(sx + t1 * dx), 0), w - 1)
    jy = min(max(math.floor(sy + t1 * dy), 0), h - 1)
    jz = min(max(math.floor(sz + t1 * dz), 0), nl - 1)
    inf = 1e30
    step_x = 1 if dx > 0 else -1
    step_y = 1 if dy > 0 else -1
    step_z = 1 if dz > 0 else -1
    if dx != 0.0:
        tmax_x = t0 + ((ix + 1.0 if dx > 0 else float(ix)) - ax) / dx
        tdelta_x = abs(1.0 / dx)
    else:
        tmax_x = inf
        tdelta_x = inf
    if dy != 0.0:
        tmax_y = t0 + ((iy + 1.0 if dy > 0 else float(iy)) - ay) / dy
        tdelta_y = abs(1.0 / dy)
    else:
        tmax_y = inf
        tdelta_y = inf
    if dz != 0.0:
        tmax_z = t0 + ((iz + 1.0 if dz > 0 else float(iz)) - az) / dz
        tdelta_z = abs(1.0 / dz)
    else:
        tmax_z = inf
        tdelta_z = inf
    n_steps = abs(jx - ix) + abs(jy - iy) + abs(jz - iz)
    t_in = t0
    n = 0
    for _ in range(n_steps + 1):
        t_out = min(tmax_x, tmax_y, tmax_z, t1)
        vox[n, 0] = ix
        vox[n, 1] = iy
        vox[n, 2] = iz
        tio[n, 0] = t_in
        tio[n, 1] = t_out
        n += 1
        if ix == jx and iy == jy and iz == jz:
            break
        if tmax_x <= tmax_y and tmax_x <= tmax_z:
            t_in = tmax_x
            ix += step_x
            tmax_x += tdelta_x
        elif tmax_y <= tmax_z:
            t_in = tmax_y
            iy += step_y
            tmax_y += tdelta_y
        else:
            t_in = tmax_z
            iz += step_z
            tmax_z += tdelta_z
        if ix < 0 or ix >= w or iy < 0 or iy >= h or iz < 0 or iz >= nl:
            break
    return n, end_inside


@numba.njit(cache=True, nogil=True)
def _trace(
    q: np.ndarray,
    q_min: int,
    miss: np.ndarray,
    hit: np.ndarray,
    hitz: np.ndarray,
    touched: np.ndarray,
    top: np.ndarray,
    surface: np.ndarray,
    w: int,
    h: int,
    nl: int,
    sx: float,
    sy: float,
    sz: float,
    ends: np.ndarray,
    is_ret: np.ndarray,
    len_m: np.ndarray,
    keep_m: float,
    graze_layers: float,
    layer_mm: float,
) -> tuple[int, int, int]:
    """Pass 1: every ray's misses and hit into the column masks (no voxel changes yet).
    `graze_layers` < 0 turns the grazing guard off.

    Returns (touched columns, returns that marked a voxel, in-band returns outside the grid).
    """
    n_touched = 0
    hits = 0
    outside = 0
    hw = w * h
    cap = w + h + nl + 4
    vox = np.empty((cap, 3), np.int64)
    tio = np.empty((cap, 2), np.float64)
    for r in range(ends.shape[0]):
        ex = ends[r, 0]
        ey = ends[r, 1]
        ez = ends[r, 2]
        n, end_inside = _walk(sx, sy, sz, ex, ey, ez, w, h, nl, vox, tio)
        ret = is_ret[r]
        in_band = 0.0 <= ez < nl
        is_hit = ret and end_inside
        if ret and in_band and not end_inside:
            outside += 1
        # Misses of a real return stop keep_m (metres) short of it.
        t_stop = 1.0 - keep_m / max(len_m[r], 1e-12) if ret else 2.0
        dz = ez - sz
        last = n - 1 if is_hit else n
        for i in range(last):
            if tio[i, 0] > t_stop:
                break
            ix = vox[i, 0]
            iy = vox[i, 1]
            iz = vox[i, 2]
            c = iy * w + ix
            if q[iz * hw + c] == q_min:
                continue  # a miss changes nothing on a voxel clamped free (most of a map)
            if iz == top[c] and graze_layers >= 0.0:
                # The column's top occupied voxel: spare rays that pass over its surface.
                s = surface[c]
                s_layers = iz + 1.0 if s == NO_SURFACE else s / layer_mm
                guard = max(s_layers - graze_layers, float(iz))
                # The ray's lowest point in the voxel: where it enters (rising) or leaves it.
                z_low = sz + dz * (tio[i, 0] if dz >= 0 else tio[i, 1])
                if z_low > guard + 1e-9:
                    continue
            bit = np.uint64(1) << np.uint64(iz)
            if miss[c] == 0 and hit[c] == 0:
                touched[n_touched] = c
                n_touched += 1
            miss[c] |= bit
        if is_hit:
            ix = vox[n - 1, 0]
            iy = vox[n - 1, 1]
            iz = vox[n - 1, 2]
            c = iy * w + ix
            if miss[c] == 0 and hit[c] == 0:
                touched[n_touched] = c
                n_touched += 1
            hit[c] |= np.uint64(1) << np.uint64(iz)
            mm = min(max(round(ez * layer_mm), 0), 65533) + 1
            hitz[c] = max(hitz[c], mm)
            hits += 1
    return n_touched, hits, outside


@numba.njit(cache=True, nogil=True)
def _apply(
    q: np.ndarray,
    nl: int,
    miss: np.ndarray,
    hit: np.ndarray,
    hitz: np.ndarray,
    touched: np.ndarray,
    n_touched: int,
    colmax: np.ndarray,
    top: np.ndarray,
    nobs: np.ndarray,
    surface: np.ndarray,
    q_hit: int,
    q_miss: int,
    q_min: int,
    q_max: int,
    q_occ: int,
    layer_mm: float,
    tslot: np.ndarray,
    tcol: np.ndarray,
    tmask: np.ndarray,
    tlast: np.ndarray,
    tsince: np.ndarray,
    tfree: np.ndarray,
    tcount: np.ndarray,
    q_free: int,
    now_ns: int,
    hold_ns: int,
) -> None:
    """Pass 2: one update per marked voxel (a hit wins), column summaries kept current.

    A hit on a voxel observed free (log-odds <= `q_free`, never UNKNOWN) marks it transient in
    its column's entry of the transient table (`tslot` -> `tcol`, `tmask`, `tlast`, `tsince`;
    `tcount` = [entries, hits left unmarked because the table was full]); any hit on a
    transient voxel stamps the entry's `tlast` with `now_ns`. `q_free` = UNKNOWN: no marks."""
    hw = colmax.shape[0]
    cap = tcol.shape[0]
    for j in range(n_touched):
        c = touched[j]
        hb = hit[c]
        s_t = int(tslot[c])
        tm = tmask[s_t] if s_t >= 0 else np.uint64(0)
        t_hit = False
        any_hit = hb != 0
        mb = miss[c] & ~hb
        if mb & tm:
            tfree[s_t] = now_ns  # a ray through a transient voxel: free where it was hit
        old_top = int(top[c])
        t = old_top
        cm = int(colmax[c])
        rescan_max = False
        rescan_top = False
        k = 0
        while mb != 0:
            if mb & np.uint64(1):
                old = int(q[k * hw + c])
                if old == UNKNOWN:
                    nobs[c] += 1
                    new = min(max(q_miss, q_min), q_max)
                else:
                    new = min(max(old + q_miss, q_min), q_max)
                    if old == cm and new < old:
                        rescan_max = True
                q[k * hw + c] = new
                cm = max(cm, new)
                if k == t and new < q_occ:
                    rescan_top = True
            mb >>= np.uint64(1)
            k += 1
        k = 0
        while hb != 0:
            if hb & np.uint64(1):
                old = int(q[k * hw + c])
                bit = np.uint64(1) << np.uint64(k)
                if old == UNKNOWN:
                    nobs[c] += 1
                    old = 0
                elif old <= q_free:
                    tm |= bit  # rays passed through it before: something moved in
                if tm & bit:
                    t_hit = True
                new = min(max(old + q_hit, q_min), q_max)
                q[k * hw + c] = new
                cm = max(cm, new)
                if new >= q_occ and k > t:
                    t = k
            hb >>= np.uint64(1)
            k += 1
        if rescan_max:
            cm = UNKNOWN
            for kk in range(nl):
                v = int(q[kk * hw + c])
                cm = max(cm, v)
        if rescan_top and t == old_top:
            t = -1
            for kk in range(old_top, -1, -1):
                if q[kk * hw + c] >= q_occ:
                    t = kk
                    break
        # The surface of the top voxel: this insertion's highest return, if it lies there.
        hz = int(hitz[c])
        if t < 0:
            surface[c] = NO_SURFACE
        else:
            s_new = -1
            if hz > 0 and math.floor((hz - 1) / layer_mm) == t:
                s_new = hz - 1
            if t == old_top:
                if s_new >= 0 and (surface[c] == NO_SURFACE or s_new > surface[c]):
                    surface[c] = s_new
            else:
                surface[c] = s_new if s_new >= 0 else NO_SURFACE
        colmax[c] = cm
        top[c] = t
        miss[c] = 0
        hit[c] = 0
        hitz[c] = 0
        if s_t == EDGE and any_hit and not t_hit:
            tslot[c] = -1  # hit again, without motion evidence: a static obstacle's column
        if t_hit:
            if s_t < 0:
                if tcount[0] < cap:
                    s_t = int(tcount[0])
                    tcount[0] += 1
                    tslot[c] = s_t
                    tcol[s_t] = c
                    tsince[s_t] = now_ns
                    tfree[s_t] = -1
                else:
                    tcount[1] += 1  # table full: the hit stays, as a static one would
            elif now_ns - tlast[s_t] > hold_ns:
                tsince[s_t] = now_ns  # seen again after a gap: a new stay begins
            if s_t >= 0:
                tmask[s_t] = tm
                tlast[s_t] = now_ns


@numba.njit(cache=True, nogil=True)
def _expire(
    q: np.ndarray,
    w: int,
    h: int,
    nl: int,
    colmax: np.ndarray,
    top: np.ndarray,
    surface: np.ndarray,
    tslot: np.ndarray,
    tcol: np.ndarray,
    tmask: np.ndarray,
    tlast: np.ndarray,
    tsince: np.ndarray,
    tfree: np.ndarray,
    tcount: np.ndarray,
    now_ns: int,
    hold_ns: int,
    confirm_ns: int,
    q_occ: int,
    q_clear: int,
) -> int:
    """Settle the transient table at time `now_ns`; returns the columns cleared.

    An entry whose column has not been hit for more than `hold_ns` and has had a ray through one
    of its transient voxels since (`tfree` after `tlast`) is settled: its transient voxels are
    set to at most `q_clear` when every occupied voxel of the column is transient and no
    column within EDGE_CELLS holds a static obstacle; otherwise the column is static (it held
    something before the motion: tslot -1) or the edge of one (tslot EDGE). An entry hit for
    `confirm_ns` without such a gap, or waiting `confirm_ns` for a ray after its last hit, is
    dropped as static: its voxels stay, and only rays clear them. The rest are kept, compacted.
    """
    hw = colmax.shape[0]
    n = int(tcount[0])
    kept = 0
    cleared = 0
    for i in range(n):
        c = int(tcol[i])
        m = tmask[i]
        keep = True
        age = now_ns - tlast[i]
        if age > hold_ns and tfree[i] > tlast[i]:
            keep = False
            mixed = False
            for k in range(nl):
                if q[k * hw + c] >= q_occ and not (m >> np.uint64(k)) & np.uint64(1):
                    mixed = True
                    break
            # A column next to a static obstacle (occupied, never transient) may be its edge,
            # whose partly free voxels rays do cross: kept, but not counted as static itself.
            edge = False
            cy, cx = divmod(c, w)
            for ny in range(max(cy - EDGE_CELLS, 0), min(cy + EDGE_CELLS + 1, h)):
                for nx in range(max(cx - EDGE_CELLS, 0), min(cx + EDGE_CELLS + 1, w)):
                    nc = ny * w + nx
                    if top[nc] >= 0 and tslot[nc] == -1:
                        edge = True
            if mixed:
                tslot[c] = -1
            elif edge:
                tslot[c] = EDGE
            else:
                cleared += 1
                cm = UNKNOWN
                for k in range(nl):
                    v = int(q[k * hw + c])
                    if (m >> np.uint64(k)) & np.uint64(1) and v > q_clear:
                        v = q_clear
                        q[k * hw + c] = v
                    cm = max(cm, v)
                colmax[c] = cm
                top[c] = -1  # every occupied voxel was transient: none is left
                surface[c] = NO_SURFACE
                tslot[c] = -1
        elif tlast[i] - tsince[i] >= confirm_ns or age > confirm_ns:
            keep = False
            tslot[c] = -1
        if keep:
            tcol[kept] = c
            tmask[kept] = m
            tlast[kept] = tlast[i]
            tsince[kept] = tsince[i]
            tfree[kept] = tfree[i]
            tslot[c] = kept
            kept += 1
    tcount[0] = kept
    return cleared


@numba.njit(cache=True, nogil=True)
def _cloud_rays(
    pts: np.ndarray,
    rot: np.ndarray,
    sx: float,
    sy: float,
    sz: float,
    inv_res: float,
    inv_vz: float,
    band_min: float,
    band_max: float,
    max_range: float,
    min_range: float,
    absurd_range: float,
    forward_only: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """End points (index units), return flags and lengths (m) of a cloud's usable rays.

    counts = [invalid, too near, absurd, beyond max range, outside band]. Rays whose whole
    length lies below or above the band are counted and left out (they touch no voxel).
    """
    n = pts.shape[0]
    ends = np.empty((n, 3), np.float64)
    ret = np.empty(n, np.bool_)
    length = np.empty(n, np.float64)
    counts = np.zeros(5, np.int64)
    m = 0
    for i in range(n):
        px = float(pts[i, 0])
        py = float(pts[i, 1])
        pz = float(pts[i, 2])
        if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
            counts[0] += 1
            continue
        d = math.sqrt(px * px + py * py + pz * pz)
        if d > absurd_range or (forward_only and px <= 0.0):
            counts[2] += 1
            continue
        if d < min_range or d == 0.0:
            counts[1] += 1
            continue
        vx = rot[0, 0] * px + rot[0, 1] * py + rot[0, 2] * pz
        vy = rot[1, 0] * px + rot[1, 1] * py + rot[1, 2] * pz
        vz = rot[2, 0] * px + rot[2, 1] * py + rot[2, 2] * pz
        far = d > max_range
        if far:
            f = max_range / d
            vx *= f
            vy *= f
            vz *= f
            d = max_range
            counts[3] += 1
        ez = sz + vz
        if not far and not (band_min <= ez < band_max):
            counts[4] += 1
        if (sz < band_min and ez < band_min) or (sz >= band_max and ez >= band_max):
            continue  # never enters the band
        ends[m, 0] = (sx + vx) * inv_res
        ends[m, 1] = (sy + vy) * inv_res
        ends[m, 2] = (ez - band_min) * inv_vz
        ret[m] = not far
        length[m] = d
        m += 1
    return ends[:m], ret[:m], length[:m], counts


@numba.njit(cache=True, nogil=True)
def _summarize(
    q: np.ndarray,
    nl: int,
    colmax: np.ndarray,
    top: np.ndarray,
    nobs: np.ndarray,
    surface: np.ndarray,
    q_occ: int,
) -> None:
    """Recompute every column's summary from its voxels (after a restore)."""
    hw = colmax.shape[0]
    for c in range(hw):
        cm = UNKNOWN
        t = -1
        no = 0
        for k in range(nl):
            v = int(q[k * hw + c])
            if v != UNKNOWN:
                no += 1
                cm = max(cm, v)
                if v >= q_occ:
                    t = k
        colmax[c] = cm
        top[c] = t
        nobs[c] = no
        surface[c] = NO_SURFACE


@numba.njit(cache=True, nogil=True)
def _project(
    colmax: np.ndarray,
    top: np.ndarray,
    nobs: np.ndarray,
    lut: np.ndarray,
    min_observed: int,
    band_min: float,
    voxel_m: float,
    occ: np.ndarray,
    hgt: np.ndarray,
) -> None:
    """Occupancy (int8) and heights (float32, m) of every column from its summary."""
    for c in range(colmax.shape[0]):
        t = top[c]
        if t >= 0:
            occ[c] = lut[int(colmax[c]) + 32768]
            hgt[c] = band_min + (t + 1) * voxel_m
        else:
            occ[c] = lut[int(colmax[c]) + 32768] if nobs[c] >= min_observed else -1
            hgt[c] = 0.0


# --------------------------------------------------------------------------------------------


class VoxelGrid:
    """A fixed-extent log-odds voxel grid over the obstacle band; see the module docstring."""

    def __init__(
        self,
        width: int,
        height: int,
        resolution_m: float,
        origin_x: float = 0.0,
        origin_y: float = 0.0,
        band_min_m: float = 0.05,
        band_max_m: float = 1.65,
        voxel_m: float = 0.05,
        params: LogOddsParams | None = None,
        keep_before_hit_m: float = 0.0,
        graze_tol_m: float = 0.03,
        graze_guard: bool = True,
        occupied_threshold: int = 50,
        min_observed_voxels: int = 1,
        transient_hold_s: float = 1.0,
        transient_confirm_s: float = 10.0,
        transient_free_p: float = 0.45,
        transient_capacity: int = 0,
    ) -> None:
        if width <= 0 or height <= 0:
            raise OccupancyParameterError(f"grid size must be positive, got {width}x{height}")
        if not (math.isfinite(resolution_m) and resolution_m > 0):
            raise OccupancyParameterError(f"resolution_m must be positive, got {resolution_m}")
        if not (math.isfinite(voxel_m) and voxel_m > 0):
            raise OccupancyParameterError(f"voxel_m must be positive, got {voxel_m}")
        if not (math.isfinite(band_min_m) and math.isfinite(band_max_m)):
            raise OccupancyParameterError("band_min_m and band_max_m must be finite")
        if not 0.0 <= band_min_m < band_max_m:
            raise OccupancyParameterError(
                f"need 0 <= band_min_m < band_max_m, got {band_min_m}, {band_max_m}"
            )
        layers = round((band_max_m - band_min_m) / voxel_m)
        if abs(layers * voxel_m - (band_max_m - band_min_m)) > 1e-6:
            raise OccupancyParameterError(
                f"the band [{band_min_m}, {band_max_m}) m is not a whole number of "
                f"{voxel_m} m voxels"
            )
        if not 1 <= layers <= MAX_LAYERS:
            raise OccupancyParameterError(f"the band needs 1..{MAX_LAYERS} layers, got {layers}")
        if not keep_before_hit_m >= 0:
            raise OccupancyParameterError(
                f"keep_before_hit_m must be >= 0, got {keep_before_hit_m}"
            )
        if not graze_tol_m >= 0:
            raise OccupancyParameterError(f"graze_tol_m must be >= 0, got {graze_tol_m}")
        if not 1 <= occupied_threshold <= 100:
            raise OccupancyParameterError(
                f"occupied_threshold must lie in 1..100, got {occupied_threshold}"
            )
        if not 1 <= min_observed_voxels <= layers:
            raise OccupancyParameterError(
                f"min_observed_voxels must lie in 1..{layers}, got {min_observed_voxels}"
            )
        if not (math.isfinite(transient_hold_s) and transient_hold_s >= 0):
            raise OccupancyParameterError(
                f"transient_hold_s must be >= 0 (0: off), got {transient_hold_s}"
            )
        if not (math.isfinite(transient_confirm_s) and transient_confirm_s > 0):
            raise OccupancyParameterError(
                f"transient_confirm_s must be positive, got {transient_confirm_s}"
            )
        if not 0.0 < transient_free_p < 0.5:
            raise OccupancyParameterError(
                f"transient_free_p must lie in (0, 0.5), got {transient_free_p}"
            )
        if transient_capacity < 0:
            raise OccupancyParameterError(
                f"transient_capacity must be >= 0 (0: one column in 16), got {transient_capacity}"
            )
        self.width, self.height, self.layers = int(width), int(height), int(layers)
        self.resolution_m = float(resolution_m)
        self.origin_x, self.origin_y = float(origin_x), float(origin_y)
        self.band_min_m, self.band_max_m = float(band_min_m), float(band_max_m)
        self.voxel_m = float(voxel_m)
        self.params = params or LogOddsParams()
        self.keep_before_hit_m = float(keep_before_hit_m)
        self.graze_tol_m = float(graze_tol_m)
        self.graze_guard = bool(graze_guard)  # False: plain misses on top voxels too (tests)
        self.occupied_threshold = int(occupied_threshold)
        self.min_observed_voxels = int(min_observed_voxels)
        p = self.params
        self.q_hit = round(logit(p.p_hit) * LOGODDS_SCALE)
        self.q_miss = round(logit(p.p_miss) * LOGODDS_SCALE)
        self.q_min = round(logit(p.p_min) * LOGODDS_SCALE)
        self.q_max = round(logit(p.p_max) * LOGODDS_SCALE)
        # int16 value -> int8 occupancy (round(100·p); -1 for UNKNOWN), and the least value
        # that counts as occupied under the same rounding.
        allq = np.arange(-32768, 32768, dtype=np.float64)
        lut = np.rint(100.0 / (1.0 + np.exp(-allq / LOGODDS_SCALE))).astype(np.int8)
        lut[0] = -1
        self._lut = lut
        self.q_occ = int(np.flatnonzero(lut >= self.occupied_threshold)[0]) - 32768
        n = self.width * self.height
        self._q = np.full(n * self.layers, UNKNOWN, np.int16)  # log-odds · scale per voxel
        self._miss = np.zeros(n, np.uint64)  # pass 1: layers missed in this insertion
        self._hit = np.zeros(n, np.uint64)  # pass 1: layers hit in this insertion
        self._hitz = np.zeros(n, np.uint16)  # pass 1: highest hit (mm above band_min) + 1
        self._touched = np.zeros(n, np.int32)  # pass 1: columns with a mask bit set
        self._colmax = np.full(n, UNKNOWN, np.int16)  # highest observed value per column
        self._top = np.full(n, -1, np.int8)  # highest occupied layer, -1 none
        self._nobs = np.zeros(n, np.uint8)  # observed voxels per column
        self._surface = np.full(n, NO_SURFACE, np.uint16)  # mm above band_min, top voxel
        # Motion evidence (module docstring, "Moving obstacles"): a table of the columns that
        # hold transient voxels, and each column's slot in it.
        self.transient_hold_s = float(transient_hold_s)  # 0: no voxel is ever transient
        self.transient_confirm_s = float(transient_confirm_s)
        self.transient_free_p = float(transient_free_p)
        self.q_free = round(logit(self.transient_free_p) * LOGODDS_SCALE)
        cap = transient_capacity or max(1024, n // 16)
        self._tslot = np.full(n, -1, np.int32)  # column -> table slot, -1 none
        self._tcol = np.zeros(cap, np.int32)  # slot -> column
        self._tmask = np.zeros(cap, np.uint64)  # slot -> transient layers (one bit each)
        self._tlast = np.zeros(cap, np.int64)  # slot -> stamp (ns) of the last transient hit
        self._tsince = np.zeros(cap, np.int64)  # slot -> stamp (ns) of the first one
        self._tfree = np.zeros(cap, np.int64)  # slot -> last ray through a transient voxel
        self._tcount = np.zeros(2, np.int64)  # [slots in use, hits unmarked: table full]
        self.now_ns = 0  # newest insertion stamp: the grid's clock (simulated time in sims)
        self.transient_cleared = 0  # columns cleared by the rule since the start
        self.insertions = 0

    # -- geometry and state -----------------------------------------------------------------

    @property
    def nbytes(self) -> int:
        """Bytes held by the grid's arrays (voxels, insertion masks, column summaries)."""
        return sum(
            a.nbytes
            for a in (
                self._q,
                self._miss,
                self._hit,
                self._hitz,
                self._touched,
                self._colmax,
                self._top,
                self._nobs,
                self._surface,
                self._lut,
                self._tslot,
                self._tcol,
                self._tmask,
                self._tlast,
                self._tsince,
                self._tfree,
                self._tcount,
            )
        )

    @property
    def q(self) -> npt.NDArray[np.int16]:
        """The voxels, int16 (H, W, L) view: round(log-odds · LOGODDS_SCALE), UNKNOWN unseen.

        Stored layer by layer (L, H, W): a level ray, and every cell of a ray within one layer,
        walks memory in order, which the traversal's speed depends on."""
        return self._q.reshape(self.layers, self.height, self.width).transpose(1, 2, 0)

    def transient(self) -> npt.NDArray[np.bool_]:
        """bool (H, W, L): voxels whose occupancy is transient now (observed free, then hit)."""
        out = np.zeros((self.height * self.width, self.layers), bool)
        n = int(self._tcount[0])
        bits = (self._tmask[:n, None] >> np.arange(self.layers, dtype=np.uint64)) & np.uint64(1)
        out[self._tcol[:n]] = bits.astype(bool)
        return out.reshape(self.height, self.width, self.layers)

    @property
    def transient_unmarked(self) -> int:
        """Hits that found the transient table full and stayed as static ones would."""
        return int(self._tcount[1])

    def column_logodds(self, ix: int, iy: int) -> FloatArray:
        """Log-odds of column (ix, iy)'s voxels, bottom first; NaN where never observed."""
        v = self.q[iy, ix].astype(np.float64)
        return np.where(v == UNKNOWN, np.nan, v / LOGODDS_SCALE)

    def layer_of(self, z_m: float) -> int:
        """Layer holding height z (m above the floor); may fall outside 0..L-1."""
        return math.floor((z_m - self.band_min_m) / self.voxel_m)

    def _reach_ok(self, pose: Pose6, reach_m: float) -> bool:
        if not all(math.isfinite(float(v)) for v in pose):
            return False
        x, y, z = float(pose[0]), float(pose[1]), float(pose[2])
        x1 = self.origin_x + self.width * self.resolution_m
        y1 = self.origin_y + self.height * self.resolution_m
        return (
            self.origin_x - reach_m <= x <= x1 + reach_m
            and self.origin_y - reach_m <= y <= y1 + reach_m
            and self.band_min_m - reach_m <= z <= self.band_max_m + reach_m
        )

    # -- insertion --------------------------------------------------------------------------

    def _insert(
        self,
        sensor: tuple[float, float, float],
        ends: np.ndarray,
        ret: np.ndarray,
        length: np.ndarray,
        stamp_ns: int | None,
    ) -> tuple[int, int]:
        """Both passes for rays from `sensor` (metres) to `ends` (index units), then the
        transient table settled at the insertion's stamp."""
        self.insertions += 1
        if stamp_ns is not None:
            # Sensors arrive interleaved and a little out of order: the clock never goes back.
            self.now_ns = max(self.now_ns, int(stamp_ns))
        on = self.transient_hold_s > 0
        inv_res = 1.0 / self.resolution_m
        layer_mm = self.voxel_m * 1000.0
        n_touched, hits, outside = _trace(
            self._q,
            self.q_min,
            self._miss,
            self._hit,
            self._hitz,
            self._touched,
            self._top,
            self._surface,
            self.width,
            self.height,
            self.layers,
            (sensor[0] - self.origin_x) * inv_res,
            (sensor[1] - self.origin_y) * inv_res,
            (sensor[2] - self.band_min_m) / self.voxel_m,
            ends,
            ret,
            length,
            self.keep_before_hit_m,
            self.graze_tol_m / self.voxel_m if self.graze_guard else -1.0,
            layer_mm,
        )
        _apply(
            self._q,
            self.layers,
            self._miss,
            self._hit,
            self._hitz,
            self._touched,
            n_touched,
            self._colmax,
            self._top,
            self._nobs,
            self._surface,
            self.q_hit,
            self.q_miss,
            self.q_min,
            self.q_max,
            self.q_occ,
            layer_mm,
            self._tslot,
            self._tcol,
            self._tmask,
            self._tlast,
            self._tsince,
            self._tfree,
            self._tcount,
            self.q_free if on else UNKNOWN,
            self.now_ns,
            round(self.transient_hold_s * 1e9),
        )
        if on and self._tcount[0]:
            self.transient_cleared += _expire(
                self._q,
                self.width,
                self.height,
                self.layers,
                self._colmax,
                self._top,
                self._surface,
                self._tslot,
                self._tcol,
                self._tmask,
                self._tlast,
                self._tsince,
                self._tfree,
                self._tcount,
                self.now_ns,
                round(self.transient_hold_s * 1e9),
                round(self.transient_confirm_s * 1e9),
                self.q_occ,
                self.q_free,
            )
        return hits, outside

    def insert_scan(
        self,
        ranges: npt.ArrayLike,
        angle_min_rad: float,
        angle_increment_rad: float,
        range_min_m: float,
        range_max_m: float,
        sensor_pose: Pose6,
        max_range_m: float | None = None,
        no_return_clear_m: float = 0.0,
        stamp_ns: int | None = None,
    ) -> VoxelStats:
        """Integrate one planar scan; beam i points at `angle_min + i·increment` in the sensor
        frame (its x-y plane), moved to the map with `sensor_pose` (x, y, z, roll, pitch, yaw).
        `stamp_ns`: the scan's time, the clock of the transient rule (None: it stands still)."""
        r = np.asarray(ranges, dtype=np.float64).reshape(-1)
        limit = range_max_m if max_range_m is None else min(range_max_m, max_range_m)
        if not (math.isfinite(limit) and limit > 0):
            raise OccupancyParameterError(f"the scan's range limit must be positive, got {limit}")
        if not self._reach_ok(sensor_pose, limit):
            return VoxelStats(pose_rejected=True)
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(r) & (r >= range_min_m) & (r < range_max_m) & (r <= limit)
            no_ret = (np.isposinf(r) | (r >= range_max_m) | (r > limit)) & ~np.isnan(r)
        stats = VoxelStats(no_return=int(no_ret.sum()), invalid=int((~(valid | no_ret)).sum()))
        clear_m = min(no_return_clear_m, limit)
        use = valid | (no_ret & (clear_m > 0))
        if not use.any():
            return stats
        idx = np.flatnonzero(use)
        length = np.where(valid[idx], r[idx], clear_m)
        ang = angle_min_rad + idx * angle_increment_rad
        x, y, z, roll, pitch, yaw = (float(v) for v in sensor_pose)
        dirs = np.column_stack([np.cos(ang), np.sin(ang), np.zeros(len(idx))])
        if roll == 0.0 and pitch == 0.0:
            cy, sy = math.cos(yaw), math.sin(yaw)
            rot = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        else:
            rot = rotation_rpy(roll, pitch, yaw)
        pts = np.array([x, y, z]) + (dirs @ rot.T) * length[:, None]
        ret = valid[idx]
        ez = pts[:, 2]
        stats.outside_band = int((ret & ((ez < self.band_min_m) | (ez >= self.band_max_m))).sum())
        ends = np.column_stack(
            [
                (pts[:, 0] - self.origin_x) / self.resolution_m,
                (pts[:, 1] - self.origin_y) / self.resolution_m,
                (ez - self.band_min_m) / self.voxel_m,
            ]
        )
        stats.rays = len(idx)
        stats.hits, stats.outside_grid = self._insert(
            (x, y, z), np.ascontiguousarray(ends), np.ascontiguousarray(ret), length, stamp_ns
        )
        return stats

    def insert_cloud(
        self,
        points: npt.ArrayLike,
        sensor_pose: Pose6,
        max_range_m: float = 10.0,
        min_range_m: float = 0.0,
        absurd_range_m: float = 1000.0,
        forward_only: bool = False,
        stamp_ns: int | None = None,
    ) -> VoxelStats:
        """Integrate a cloud (N, 3) in the sensor frame (x forward, y left, z up) taken from
        `sensor_pose` (x, y, z, roll, pitch, yaw in the map). `forward_only`: the sensor sees
        only ahead (a depth camera), so points at x <= 0 are absurd. `stamp_ns`: the cloud's
        time, the clock of the transient rule (None: it stands still)."""
        if not (math.isfinite(max_range_m) and max_range_m > 0):
            raise OccupancyParameterError(f"max_range_m must be positive, got {max_range_m}")
        if not (min_range_m >= 0 and absurd_range_m >= max_range_m):
            raise OccupancyParameterError(
                f"need 0 <= min_range_m and absurd_range_m >= max_range_m, got {min_range_m}, "
                f"{absurd_range_m}"
            )
        if not self._reach_ok(sensor_pose, max_range_m):
            return VoxelStats(pose_rejected=True)
        p = np.asarray(points, dtype=np.float32)
        if p.size == 0:
            return VoxelStats()
        p = np.ascontiguousarray(p.reshape(-1, 3))
        x, y, z, roll, pitch, yaw = (float(v) for v in sensor_pose)
        ends, ret, length, counts = _cloud_rays(
            p,
            rotation_rpy(roll, pitch, yaw),
            x - self.origin_x,
            y - self.origin_y,
            z,
            1.0 / self.resolution_m,
            1.0 / self.voxel_m,
            self.band_min_m,
            self.band_max_m,
            float(max_range_m),
            float(min_range_m),
            float(absurd_range_m),
            bool(forward_only),
        )
        stats = VoxelStats(
            invalid=int(counts[0]),
            too_near=int(counts[1]),
            absurd=int(counts[2]),
            no_return=int(counts[3]),
            outside_band=int(counts[4]),
            rays=len(ends),
        )
        if len(ends):
            stats.hits, stats.outside_grid = self._insert((x, y, z), ends, ret, length, stamp_ns)
        return stats

    # -- output -----------------------------------------------------------------------------

    def project(self) -> tuple[npt.NDArray[np.int8], npt.NDArray[np.float32]]:
        """(occupancy, heights) in one pass over the column summaries; see both below."""
        n = self.width * self.height
        occ = np.empty(n, np.int8)
        hgt = np.empty(n, np.float32)
        _project(
            self._colmax,
            self._top,
            self._nobs,
            self._lut,
            self.min_observed_voxels,
            self.band_min_m,
            self.voxel_m,
            occ,
            hgt,
        )
        shape = (self.height, self.width)
        return occ.reshape(shape), hgt.reshape(shape)

    def occupancy(self) -> npt.NDArray[np.int8]:
        """int8 (H, W): -1 never observed, else round(100·p) of the column's highest observed
        log-odds (see the module docstring for unknown voxels under a free column)."""
        return self.project()[0]

    def heights(self) -> npt.NDArray[np.float32]:
        """float32 (H, W): top of the highest occupied voxel (m above the floor), 0 where none."""
        return self.project()[1]

    def observed(self) -> npt.NDArray[np.bool_]:
        """Columns with at least one observed voxel."""
        return (self._nobs > 0).reshape(self.height, self.width)

    def to_gridmap(
        self, source: str = "live", occupancy: npt.NDArray[np.int8] | None = None
    ) -> GridMap:
        """The projection as a GridMap (`occupancy`: one `project()` already made)."""
        return GridMap(
            occupancy=self.occupancy() if occupancy is None else occupancy,
            resolution_m=self.resolution_m,
            origin_x=self.origin_x,
            origin_y=self.origin_y,
            source=source,
        )

    def restore(self, occupancy: npt.ArrayLike, heights: npt.ArrayLike | None = None) -> int:
        """Seed the grid from a published occupancy image (int8 (H, W)) and, when given, the
        height grid published with it (float32 (H, W), m); see the module docstring. Returns
        the number of observed columns."""
        occ = np.asarray(occupancy)
        shape = (self.height, self.width)
        if occ.shape != shape:
            raise OccupancyParameterError(
                f"restore: occupancy of shape {occ.shape} does not fit the {self.width}x"
                f"{self.height} grid"
            )
        top = np.full(shape, self.layers - 1, np.int64)
        if heights is not None:
            hg = np.asarray(heights, dtype=np.float64)
            if hg.shape != shape:
                raise OccupancyParameterError(
                    f"restore: heights of shape {hg.shape} do not fit the {self.width}x"
                    f"{self.height} grid"
                )
            with np.errstate(invalid="ignore"):
                k = np.ceil((hg - self.band_min_m) / self.voxel_m - 1e-6).astype(np.int64) - 1
            top = np.where(np.isfinite(hg) & (hg > 0), np.clip(k, 0, self.layers - 1), top)
        seen = occ >= 0
        pr = np.clip(occ.astype(np.float64) / 100.0, 1e-6, 1.0 - 1e-6)
        val = np.rint(np.log(pr / (1.0 - pr)) * LOGODDS_SCALE)
        val = np.clip(val, self.q_min, self.q_max)
        is_occ = self._lut[val.astype(np.int64) + 32768] >= self.occupied_threshold
        # Free columns: no freer than one miss (the image does not say which layers were seen).
        val = np.where(is_occ, val, np.maximum(val, self.q_miss)).astype(np.int16)
        layer = np.arange(self.layers)
        fill = seen[..., None] & (~is_occ[..., None] | (layer <= top[..., None]))
        self.q[...] = np.where(fill, val[..., None], np.int16(UNKNOWN))
        _summarize(
            self._q, self.layers, self._colmax, self._top, self._nobs, self._surface, self.q_occ
        )
        # The image holds no motion evidence: restored obstacles are static ones.
        self._tslot[:] = -1
        self._tcount[:] = 0
        return int(seen.sum())


def warm_up() -> None:
    """Load (or compile, once per checkout) every kernel with the types the mapper uses, so
    the first sensor message does not wait on numba."""
    g = VoxelGrid(8, 8, 0.5, band_min_m=0.05, band_max_m=1.65, voxel_m=0.05)
    scan_pose = (2.0, 2.0, 0.5, 0.0, 0.0, 0.0)
    # Free, free, free, hit (transient), then long after: the transient rule's kernels too.
    for stamp_ns, r in (
        (0, 3.0),
        (10**8, 3.0),
        (2 * 10**8, 3.0),
        (3 * 10**8, 1.0),
        (4 * 10**9, 3.0),
    ):
        g.insert_scan(np.full(8, r, np.float32), 0.0, 0.8, 0.1, 20.0, scan_pose, stamp_ns=stamp_ns)
    g.insert_cloud(np.array([[1.0, 0.0, -0.5]], np.float32), (2.0, 2.0, 1.0, 0, 0.5, 0), 4.0)
    occ, heights = g.project()
    g.restore(occ, heights)
