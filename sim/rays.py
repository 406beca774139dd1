"""Exact batched ray casting against the static world, compiled with numba.

`RayCaster.cast` returns what one full-range `mj_multiRay` call returns (nearest hit distance
and geom id per ray, -1 = nothing within range), bit for bit, at a fraction of the cost:

- `mj_multiRay` visits every geom of the model for every ray (about 1 ns each even when the
  geom is excluded, 7 ns when it is in range), so a 360-beam scan of the 1000-pole forest
  costs 2-3 ms, although a beam meets only the few poles along its azimuth.
- Here each obstacle is first put in the azimuth bins (0.25°) that its footprint spans seen
  from the sensor (an upright prism: the circle around its box or disc, a little widened
  against rounding; anything tilted: its bounding sphere), nearer distance classes first,
  and a ray tests only the obstacles of its own bin, skipping those whose footprint lies
  beyond the nearest hit found so far and stopping at a distance class that lies beyond it,
  and those it passes over (or under): a ray that has climbed above an obstacle's top by the
  time it first reaches its footprint cannot meet it. A sensor's beams are fixed in its
  frame, so it may give their azimuths (body-frame ones plus its heading) instead of an
  atan2 per ray.
- Each ray-geom test is MuJoCo's own `ray_box` / `ray_cylinder` (engine_ray.c), operation for
  operation in the same order; numba compiles without fast-math flags (no reassociation, no
  fused multiply-adds), so the distances are the same doubles MuJoCo computes (the tests
  compare whole scans with `mj_multiRay`, and random rays with `mju_rayGeom`).
- Geoms are dropped by MuJoCo's own range test (centre farther than cutoff + bounding
  radius), ties go to the lower geom id as in MuJoCo's geom loop, and hits beyond the cutoff
  are misses.

Only static boxes and cylinders are handled (all our worlds are made of them, plus the floor
box); `RayCaster` falls back to `mj_multiRay` for anything else.
"""

from __future__ import annotations

import math

import mujoco
import numba as nb
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int32]

MJ_MINVAL = 1e-15  # mjMINVAL, MuJoCo's threshold in ray_quad and the face tests
AZ_BINS = 1440  # azimuth bins per turn (0.25°)
# Slack on the footprint radius and on the early stop: rounding in the culling arithmetic
# (~1e-15) must never cull a ray that MuJoCo's exact test would hit.
SLACK_M = 1e-9
SLACK_RAD = 1e-9
KIND_BOX = 0
KIND_CYLINDER = 1
_NO_AZIMUTH = np.empty(0)


@nb.njit(cache=True, nogil=True, inline="always")
def _ray_quad(a: float, b: float, c: float) -> float:
    """MuJoCo's ray_quad: smallest non-negative root of a x^2 + 2 b x + c, or -1."""
    det = b * b - a * c
    if det < MJ_MINVAL:
        return -1.0
    det = math.sqrt(det)
    x0 = (-b - det) / a
    x1 = (-b + det) / a
    if x0 >= 0:
        return x0
    if x1 >= 0:
        return x1
    return -1.0


@nb.njit(cache=True, nogil=True, inline="always")
def _closer(x: float, sol: float) -> bool:
    """MuJoCo's update rule inside one geom: `x < 0 || sol < x`."""
    return x < 0 or sol < x


@nb.njit(cache=True, nogil=True)
def _ray_geom(
    kind: int,
    pos: FloatArray,
    mat: FloatArray,
    size: FloatArray,
    pnt: FloatArray,
    vec: FloatArray,
) -> float:
    """MuJoCo's ray_box / ray_cylinder (with their bounding-sphere test); -1 = no hit.
    `pos` (3,), `mat` (9,) and `size` (3,) describe the geom, `pnt` and `vec` the ray."""
    return _ray_geom_at(kind, pos, mat, size, 0, pnt[0], pnt[1], pnt[2], vec[0], vec[1], vec[2])


@nb.njit(cache=True, nogil=True, inline="always")
def _ray_geom_at(
    kind: int,
    pos: FloatArray,
    mat: FloatArray,
    size: FloatArray,
    g: int,
    q0: float,
    q1: float,
    q2: float,
    v0: float,
    v1: float,
    v2: float,
) -> float:
    """`_ray_geom` for geom row `g` of flat (G*3,) / (G*9,) arrays, the ray as scalars
    (no array views in the inner loop)."""
    p, m = 3 * g, 9 * g
    d0, d1, d2 = q0 - pos[p], q1 - pos[p + 1], q2 - pos[p + 2]
    s0, s1, s2 = size[p], size[p + 1], size[p + 2]
    # The common case, a ray from above an unrotated box going down onto its top face (the
    # floor, under every downward beam), in closed form. With an identity frame, ray_map's
    # coordinates are the unmapped ones to the bit (it adds only products with zero), so
    # `sol` is MuJoCo's own top-face solution. No other face can be met sooner: the ray
    # crosses the top face's plane before it reaches any other point of the box; and as the
    # hit lies inside the face by a relative 1e-6 and the ray falls at least 1 cm per metre,
    # where it meets a side face's plane it is above the top by over 1e-10 m, which rounding
    # (~1e-15) cannot hide from that face's bounds test. The bounding-sphere test passes: the
    # ray passes inside the sphere by far more than rounding (det >= 2e-6 (s0^2 + s1^2),
    # boxes of 1 cm or more), and its far root lies beyond `sol` > 0. Elsewhere (near an
    # edge, near-level rays, other boxes) MuJoCo's whole test follows.
    if (
        kind == KIND_BOX
        and d2 > s2
        and v2 < -0.01
        and s0 >= 0.01
        and s1 >= 0.01
        and mat[m] == 1.0
        and mat[m + 4] == 1.0
        and mat[m + 8] == 1.0
        and mat[m + 1] == 0.0
        and mat[m + 2] == 0.0
        and mat[m + 3] == 0.0
        and mat[m + 5] == 0.0
        and mat[m + 6] == 0.0
        and mat[m + 7] == 0.0
    ):
        sol = (s2 - d2) / v2
        inner = 1.0 - 1e-6
        if sol > 1e-9 and abs(d0 + sol * v0) <= inner * s0 and abs(d1 + sol * v1) <= inner * s1:
            return sol
    # ray_sphere against the bounding sphere
    ssz = s0 * s0 + s1 * s1 if kind == KIND_CYLINDER else s0 * s0 + s1 * s1 + s2 * s2
    a = v0 * v0 + v1 * v1 + v2 * v2
    b = v0 * d0 + v1 * d1 + v2 * d2
    c = d0 * d0 + d1 * d1 + d2 * d2 - ssz
    if _ray_quad(a, b, c) < 0:
        return -1.0
    # ray_map: into the geom frame
    lp0 = mat[m] * d0 + mat[m + 3] * d1 + mat[m + 6] * d2
    lp1 = mat[m + 1] * d0 + mat[m + 4] * d1 + mat[m + 7] * d2
    lp2 = mat[m + 2] * d0 + mat[m + 5] * d1 + mat[m + 8] * d2
    lv0 = mat[m] * v0 + mat[m + 3] * v1 + mat[m + 6] * v2
    lv1 = mat[m + 1] * v0 + mat[m + 4] * v1 + mat[m + 7] * v2
    lv2 = mat[m + 2] * v0 + mat[m + 5] * v1 + mat[m + 8] * v2
    x = -1.0
    if kind == KIND_CYLINDER:
        if abs(lv2) > MJ_MINVAL:  # flat sides
            for side in (-1.0, 1.0):
                sol = (side * s1 - lp2) / lv2
                if sol >= 0:
                    p0 = lp0 + sol * lv0
                    p1 = lp1 + sol * lv1
                    if p0 * p0 + p1 * p1 <= s0 * s0 and _closer(x, sol):
                        x = sol
        a = lv0 * lv0 + lv1 * lv1
        b = lv0 * lp0 + lv1 * lp1
        c = lp0 * lp0 + lp1 * lp1 - s0 * s0
        sol = _ray_quad(a, b, c)
        if sol >= 0 and abs(lp2 + sol * lv2) <= s1 and _closer(x, sol):
            x = sol
        return x
    # box faces: axis i, the other two (j, k) bound the face
    for i in range(3):
        if i == 0:
            li, lj, lk, vi, vj, vk, si, sj, sk = lp0, lp1, lp2, lv0, lv1, lv2, s0, s1, s2
        elif i == 1:
            li, lj, lk, vi, vj, vk, si, sj, sk = lp1, lp0, lp2, lv1, lv0, lv2, s1, s0, s2
        else:
            li, lj, lk, vi, vj, vk, si, sj, sk = lp2, lp0, lp1, lv2, lv0, lv1, s2, s0, s1
        if abs(vi) > MJ_MINVAL:
            for side in (-1.0, 1.0):
                sol = (side * si - li) / vi
                if sol >= 0:
                    p0 = lj + sol * vj
                    p1 = lk + sol * vk
                    if abs(p0) <= sj and abs(p1) <= sk and _closer(x, sol):
                        x = sol
    return x


NEAR_BUCKETS = 64  # obstacles are ordered by nearness in this many distance classes


@nb.njit(cache=True, nogil=True)
def _cast(
    pnt: FloatArray,
    dirs: FloatArray,
    kind: npt.NDArray[np.int8],
    pos: FloatArray,
    mat: FloatArray,
    size: FloatArray,
    rbound: FloatArray,
    footprint: FloatArray,
    z_lo: FloatArray,
    z_hi: FloatArray,
    ids: IntArray,
    cutoff: float,
    n_bins: int,
    azimuth: FloatArray,
    dist: FloatArray,
    gid: IntArray,
) -> None:
    """Fill `dist` / `gid` (one entry per row of `dirs`) as mj_multiRay + a cutoff would.
    `pos`, `mat`, `size`: flat (G*3,), (G*9,), (G*3,) rows of the geoms. `azimuth`: each
    ray's azimuth (rad, any turn), or empty to take it from `dirs`."""
    n_geom = len(kind)
    nbin = n_bins
    scale = nbin / (2 * math.pi)
    q0, q1, q2 = pnt[0], pnt[1], pnt[2]
    # The geoms MuJoCo keeps (mju_multiRayPrepare: centre within cutoff + bounding radius),
    # with their least horizontal distance and azimuth bin span [lo, hi] (may wrap).
    near = np.empty(n_geom)
    lo = np.empty(n_geom, np.int64)
    hi = np.empty(n_geom, np.int64)
    bucket = np.full(n_geom, -1, np.int64)
    per_bucket = np.zeros(NEAR_BUCKETS + 1, np.int64)
    bucket_m = cutoff / NEAR_BUCKETS
    for g in range(n_geom):
        e0, e1, e2 = pos[3 * g] - q0, pos[3 * g + 1] - q1, pos[3 * g + 2] - q2
        if math.sqrt(e0 * e0 + e1 * e1 + e2 * e2) > cutoff + rbound[g]:
            continue
        horiz = math.sqrt(e0 * e0 + e1 * e1)
        r = footprint[g]
        near[g] = horiz - r
        if horiz > r:
            # asin(r / horiz) = atan(r / sqrt(horiz^2 - r^2)) <= r / sqrt(horiz^2 - r^2): a
            # square root instead of an asin, the span widened only for geoms within a few
            # radii of the sensor (by under 1% of the half-angle beyond 7 radii).
            half = r / math.sqrt(horiz * horiz - r * r)
            az = math.atan2(e1, e0) + math.pi
            lo[g] = math.floor((az - half - SLACK_RAD) * scale)
            hi[g] = math.floor((az + half + SLACK_RAD) * scale)
            if hi[g] - lo[g] + 1 >= nbin:
                lo[g], hi[g] = 0, nbin - 1
            elif lo[g] < 0:
                lo[g] += nbin
                hi[g] += nbin
        else:  # the sensor is over the footprint: every azimuth
            lo[g], hi[g] = 0, nbin - 1
        k = min(max(int(near[g] / bucket_m), 0), NEAR_BUCKETS - 1)
        bucket[g] = k
        per_bucket[k + 1] += 1
    # Counting sort by distance class (stable: geom order within a class).
    at = np.cumsum(per_bucket)
    order = np.empty(at[-1], np.int64)
    for g in range(n_geom):
        k = bucket[g]
        if k >= 0:
            order[at[k]] = g
            at[k] += 1
    # Bins -> geoms (CSR), each bin's list in distance class order. Per-bin counts from a
    # difference array: +1 where a span starts, -1 past its end (a wrapping span is two).
    diff = np.zeros(nbin + 1, np.int64)
    for g in order:
        if hi[g] < nbin:
            diff[lo[g]] += 1
            diff[hi[g] + 1] -= 1
        else:
            diff[lo[g]] += 1
            diff[0] += 1
            diff[hi[g] - nbin + 1] -= 1
    start = np.zeros(nbin + 1, np.int64)
    run = 0
    total = 0
    for b in range(nbin):
        run += diff[b]
        start[b] = total
        total += run
    start[nbin] = total
    fill = start[:-1].copy()
    entries = np.empty(start[-1], np.int64)
    for g in order:
        for k in range(lo[g], hi[g] + 1):
            b = k - nbin if k >= nbin else k
            entries[fill[b]] = g
            fill[b] += 1
    given = len(azimuth) == len(dirs)
    turn = 2 * math.pi
    for i in range(len(dirs)):
        v0, v1, v2 = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        if given:  # the same bin as atan2 would give, within the spans' slack
            a = azimuth[i] + math.pi
            a -= turn * math.floor(a / turn)
        else:
            a = math.atan2(v1, v0) + math.pi
        b = min(max(math.floor(a * scale), 0), nbin - 1)
        # Climb (or fall) per metre of horizontal travel: a ray that is already above a geom's
        # top (below its bottom) where it first reaches the geom's footprint cannot meet it.
        vh = math.sqrt(v0 * v0 + v1 * v1)
        slope = v2 / vh if vh > 0 else 0.0
        best, best_id = -1.0, -1
        for e in range(start[b], start[b + 1]):
            g = entries[e]
            if best >= 0 and near[g] - SLACK_M > best:
                if bucket[g] * bucket_m - SLACK_M > best:
                    break  # every later geom's footprint lies beyond the nearest hit
                continue
            if vh > 0:
                z = q2 + slope * max(near[g], 0.0)
                if (slope > 0 and z > z_hi[g] + SLACK_M) or (slope < 0 and z < z_lo[g] - SLACK_M):
                    continue
            x = _ray_geom_at(kind[g], pos, mat, size, g, q0, q1, q2, v0, v1, v2)
            if x >= 0 and (best < 0 or x < best or (x == best and ids[g] < best_id)):
                best, best_id = x, ids[g]
        if best < 0 or best > cutoff:
            dist[i], gid[i] = -1.0, -1
        else:
            dist[i], gid[i] = best, best_id


@nb.njit(cache=True, nogil=True)
def rotate_yaw(dirs: FloatArray, yaw: float) -> FloatArray:
    """`dirs` (N, 3) turned by `yaw` (rad) about the vertical axis: a sensor's fixed
    body-frame beams in the map frame."""
    c, s = math.cos(yaw), math.sin(yaw)
    out = np.empty_like(dirs)
    for i in range(len(dirs)):
        x, y = dirs[i, 0], dirs[i, 1]
        out[i, 0] = c * x - s * y
        out[i, 1] = s * x + c * y
        out[i, 2] = dirs[i, 2]
    return out


@nb.njit(cache=True, nogil=True)
def lidar_points(
    dirs: FloatArray,
    dist: FloatArray,
    noise: FloatArray,
    range_max_m: float,
    out: npt.NDArray[np.float32],
) -> int:
    """A 3-D lidar's returns as points: each ray's direction `dirs` (N, 3, sensor frame) times
    its noisy range `dist + noise`, for the rays that hit (`dist` >= 0) with a range in
    (0, range_max_m]; written to the first rows of `out` (float32, N x 3), returns how many.
    The same doubles as the numpy expression, rounded to float32 at the end."""
    n = 0
    for i in range(len(dist)):
        d = dist[i]
        if d < 0:
            continue
        r = d + noise[i]
        if r <= range_max_m and r > 0:
            out[n, 0] = dirs[i, 0] * r
            out[n, 1] = dirs[i, 1] * r
            out[n, 2] = dirs[i, 2] * r
            n += 1
    return n


@nb.njit(cache=True, nogil=True)
def depth_points(
    rays: FloatArray,
    dist: FloatArray,
    norms: FloatArray,
    unit_noise: FloatArray,
    noise_m: float,
    noise_quad_per_m: float,
    range_min_m: float,
    range_max_m: float,
    out: npt.NDArray[np.float32],
) -> int:
    """A depth camera's points: pixel `rays` (N, 3, camera frame, x component 1) times the
    noisy depth z + unit_noise * (noise_m + noise_quad_per_m z^2), z = dist / norms along the
    optical axis, for the pixels that hit with a depth in [range_min_m, range_max_m]; written
    to the first rows of `out` (float32, N x 3), returns how many."""
    n = 0
    for i in range(len(dist)):
        d = dist[i]
        if d < 0:
            continue
        z = d / norms[i]
        zn = z + unit_noise[i] * (noise_m + noise_quad_per_m * z * z)
        if range_min_m <= zn <= range_max_m:
            out[n, 0] = rays[i, 0] * zn
            out[n, 1] = rays[i, 1] * zn
            out[n, 2] = rays[i, 2] * zn
            n += 1
    return n


class RayCaster:
    """Nearest hits of rays from one point against the static geoms of some geom groups (and
    mocap ones, people, read from MjData at each cast)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        range_max_m: float,
        groups: tuple[int, ...],
        exclude_body: int,
    ) -> None:
        self.model = model
        self.range_max_m = range_max_m
        self.exclude_body = exclude_body
        self.geomgroup = np.zeros(6, dtype=np.uint8)
        self.geomgroup[list(groups)] = 1
        in_groups = np.isin(model.geom_group, groups) & (model.geom_bodyid != exclude_body)
        sel = np.flatnonzero(in_groups)
        types = model.geom_type[sel]
        box, cyl = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER
        bodies = model.geom_bodyid[sel]
        static = model.body_weldid[bodies] == 0
        # Mocap bodies (people) move between casts: their rows are refreshed from MjData at
        # every cast, which is all the kernel needs of them.
        moving = model.body_mocapid[bodies] >= 0
        self._moving = np.flatnonzero(moving)
        # The compiled kernel knows static or mocap boxes and cylinders only; anything else
        # goes to mj_multiRay (none of our worlds has any).
        self.compiled = bool(np.all((static | moving) & ((types == box) | (types == cyl))))
        self.ids = sel.astype(np.int32)
        self._kind = np.where(types == cyl, KIND_CYLINDER, KIND_BOX).astype(np.int8)
        self._pos = np.array(data.geom_xpos[sel], dtype=np.float64)
        self._mat = np.array(data.geom_xmat[sel], dtype=np.float64)
        self._size = np.array(model.geom_size[sel], dtype=np.float64)
        self._rbound = np.array(model.geom_rbound[sel], dtype=np.float64)
        # Horizontal footprint radius: a prism standing upright (box or cylinder yawed about
        # z only, so its frame's z axis is exactly vertical) fits in the circle of its
        # half-diagonal / radius; anything tilted, however little, in its bounding sphere.
        m = self._mat
        upright = (m[:, 2] == 0) & (m[:, 5] == 0) & (m[:, 6] == 0) & (m[:, 7] == 0)
        planar = np.where(
            types == cyl, self._size[:, 0], np.hypot(self._size[:, 0], self._size[:, 1])
        )
        self._footprint = np.where(upright, planar, self._rbound) * (1 + 1e-12) + SLACK_M
        # Vertical extent: an upright prism's half height (a box's z size, a cylinder's half
        # length), anything tilted its bounding sphere.
        self._half_z = np.where(
            upright, np.where(types == cyl, self._size[:, 1], self._size[:, 2]), self._rbound
        ) * (1 + 1e-12)
        self._z_lo = self._pos[:, 2] - self._half_z
        self._z_hi = self._pos[:, 2] + self._half_z
        self._pos_flat = self._pos.reshape(-1)
        self._mat_flat = self._mat.reshape(-1)
        self._size_flat = self._size.reshape(-1)
        self.azimuth_bins = AZ_BINS
        if self.compiled:
            # Load (or, after an edit, compile) the kernel now, at start-up: the first call
            # takes a noticeable while even from numba's on-disk cache, which must not stall the
            # first scan.
            self.cast(data, np.zeros(3), np.array([[1.0, 0.0, 0.0]]))

    def cast(
        self,
        data: mujoco.MjData,
        origin: FloatArray,
        dirs: FloatArray,
        reference: bool = False,
        azimuth: FloatArray | None = None,
    ) -> tuple[FloatArray, IntArray]:
        """Distances (N,) to the nearest hit along unit world-frame `dirs` (N, 3); -1 = none
        within range. Also returns the hit geom ids (-1 = none). `reference` casts with one
        full-range `mj_multiRay` call instead (the same answer, slower). `azimuth`: the rays'
        azimuths (N,) if the caller knows them (a sensor's fixed beams plus its heading),
        which saves an atan2 per ray; the answer is the same."""
        dirs = np.ascontiguousarray(dirs, dtype=np.float64)
        origin = np.asarray(origin, dtype=np.float64)
        if reference or not self.compiled:
            return self._multi_ray(data, origin, dirs)
        if len(self._moving):
            mv, g = self._moving, self.ids[self._moving]
            self._pos[mv] = data.geom_xpos[g]
            self._mat[mv] = data.geom_xmat[g]
            self._z_lo[mv] = self._pos[mv, 2] - self._half_z[mv]
            self._z_hi[mv] = self._pos[mv, 2] + self._half_z[mv]
        n = len(dirs)
        dist = np.empty(n)
        gid = np.empty(n, dtype=np.int32)
        _cast(
            origin,
            dirs,
            self._kind,
            self._pos_flat,
            self._mat_flat,
            self._size_flat,
            self._rbound,
            self._footprint,
            self._z_lo,
            self._z_hi,
            self.ids,
            self.range_max_m,
            self.azimuth_bins,
            _NO_AZIMUTH if azimuth is None else np.ascontiguousarray(azimuth, dtype=np.float64),
            dist,
            gid,
        )
        return dist, gid

    def _multi_ray(
        self, data: mujoco.MjData, origin: FloatArray, dirs: FloatArray
    ) -> tuple[FloatArray, IntArray]:
        n = len(dirs)
        dist = np.empty(n)
        gid = np.empty(n, dtype=np.int32)
        cutoff = self.range_max_m
        mujoco.mj_multiRay(
            self.model,
            data,
            origin,
            dirs.reshape(-1),
            self.geomgroup,
            1,
            self.exclude_body,
            gid,
            dist,
            None,
            n,
            cutoff,
        )
        miss = (gid < 0) | (dist > cutoff)
        dist[miss], gid[miss] = -1.0, -1
        return dist, gid
