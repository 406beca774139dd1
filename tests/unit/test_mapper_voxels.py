"""Height-aware occupancy: voxel traversal, the log-odds update, the 2-D projection and the
height grid, grazing rays, bad input, restore and memory; low boxes in a simulated world; the
rule for moving obstacles (transient voxels) on synthetic rays."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np
import pytest

from services.mapper.occupancy import (
    LogOddsGrid,
    LogOddsParams,
    OccupancyParameterError,
    logit,
    rotation_rpy,
)
from services.mapper.voxels import LOGODDS_SCALE, UNKNOWN, Pose6, VoxelGrid, VoxelStats, _walk
from sim.core import Simulator
from sim.world import parse_world

Box = tuple[float, float, float, float, float]  # x0, y0, x1, y1 (m), height (m)


def make_grid(**kw) -> VoxelGrid:
    """10 x 10 m at 5 cm around the origin, band [0.05, 1.65) m in 32 layers."""
    return VoxelGrid(200, 200, 0.05, -5.0, -5.0, **kw)


def cell(g: VoxelGrid, x: float, y: float) -> tuple[int, int]:
    """(ix, iy) of the column holding map point (x, y)."""
    return math.floor((x - g.origin_x) / g.resolution_m), math.floor(
        (y - g.origin_y) / g.resolution_m
    )


def depth_camera_points(
    boxes: Sequence[Box],
    pose: tuple[float, float, float, float, float, float],
    cols: int = 80,
    rows: int = 60,
    hfov_deg: float = 80.0,
    vfov_deg: float = 60.0,
    max_range_m: float = 4.0,
) -> np.ndarray:
    """A noise-free depth camera looking along its x axis at the floor (z = 0) and axis-aligned
    boxes standing on it: float32 (N, 3) points in the sensor frame, returns within range."""
    az = np.deg2rad(np.linspace(-hfov_deg / 2, hfov_deg / 2, cols))
    el = np.deg2rad(np.linspace(-vfov_deg / 2, vfov_deg / 2, rows))
    A, E = np.meshgrid(az, el)
    d_s = np.stack([np.ones_like(A), np.tan(A), np.tan(E)], -1).reshape(-1, 3)
    d_s /= np.linalg.norm(d_s, axis=1, keepdims=True)
    d_w = d_s @ rotation_rpy(*pose[3:]).T
    o = np.array(pose[:3])
    t = np.full(len(d_w), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        floor = np.where(d_w[:, 2] < 0, -o[2] / d_w[:, 2], np.inf)
        t = np.minimum(t, floor)
        for x0, y0, x1, y1, h in boxes:
            lo = (np.array([x0, y0, 0.0]) - o) / d_w
            hi = (np.array([x1, y1, h]) - o) / d_w
            t_in = np.nanmax(np.minimum(lo, hi), axis=1)
            t_out = np.nanmin(np.maximum(lo, hi), axis=1)
            hit = (t_in <= t_out) & (t_out > 0)
            t = np.where(hit & (t_in > 0), np.minimum(t, t_in), t)
    keep = t <= max_range_m
    return (d_s[keep] * t[keep, None]).astype(np.float32)


# -- traversal ------------------------------------------------------------------------------


def reference_voxels(s: np.ndarray, e: np.ndarray, shape: tuple[int, int, int]) -> dict:
    """Brute force: every voxel of the box whose interior the segment meets, with the chord's
    parameter interval (slab test on each voxel of the segment's bounding box)."""
    d = e - s
    lo = np.maximum(np.floor(np.minimum(s, e)).astype(int), 0)
    hi = np.minimum(np.floor(np.maximum(s, e)).astype(int), np.array(shape) - 1)
    out = {}
    for i in range(lo[0], hi[0] + 1):
        for j in range(lo[1], hi[1] + 1):
            for k in range(lo[2], hi[2] + 1):
                v = np.array([i, j, k], float)
                t0, t1 = 0.0, 1.0
                for a in range(3):
                    if d[a] == 0.0:
                        if not v[a] <= s[a] < v[a] + 1:
                            t0, t1 = 1.0, 0.0
                        continue
                    ta, tb = (v[a] - s[a]) / d[a], (v[a] + 1 - s[a]) / d[a]
                    t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
                if t1 >= t0:
                    out[(i, j, k)] = (t0, t1)
    return out


def test_traversal_matches_brute_force_on_random_rays():
    rng = np.random.default_rng(7)
    shape = (14, 11, 9)
    vox = np.empty((64, 3), np.int64)
    tio = np.empty((64, 2), np.float64)
    checked = 0
    for _ in range(400):
        # Segments starting and ending inside or outside the box, some axis-parallel.
        s = rng.uniform(-3, np.array(shape) + 3)
        e = rng.uniform(-3, np.array(shape) + 3)
        if rng.random() < 0.2:
            axis = rng.integers(3)
            e[axis] = s[axis]
        n, end_inside = _walk(*s, *e, *shape, vox, tio)  # type: ignore[call-arg]
        assert end_inside == bool(((e >= 0) & (e < np.array(shape))).all())
        ref = reference_voxels(s, e, shape)
        got = [tuple(int(c) for c in v) for v in vox[:n]]
        assert len(set(got)) == len(got)  # each voxel once
        # Every voxel the segment really crosses is visited; extra ones only touch at a corner.
        big = {v for v, (t0, t1) in ref.items() if t1 - t0 > 1e-9}
        assert big <= set(got), (s, e)
        assert set(got) <= set(ref), (s, e)
        for a, b in itertools.pairwise(got):
            assert sum(abs(x - y) for x, y in zip(a, b, strict=True)) == 1  # face neighbours
        for v, (t_in, t_out) in zip(got, tio[:n], strict=False):
            r0, r1 = ref[v]
            assert t_in == pytest.approx(r0, abs=1e-7) and t_out == pytest.approx(r1, abs=1e-7)
        checked += len(big)
    assert checked > 1000


# -- the log-odds update --------------------------------------------------------------------


def test_one_update_per_voxel_per_insertion_and_a_hit_wins():
    g = make_grid()
    sensor = (0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    # Fifty copies of a ray ending 1 m ahead, and a ray running through that voxel to 2 m.
    pts = np.array([[1.02, 0.02, 0.01]] * 50 + [[2.02, 0.04, 0.02]], np.float32)
    s = g.insert_cloud(pts, sensor)
    assert s.hits == 51 and s.rays == 51
    ix, iy = cell(g, 1.02, 0.02)
    k = g.layer_of(1.01)
    assert g.q[iy, ix, k] == g.q_hit  # one hit, not fifty, and no miss from the long ray
    jx, jy = cell(g, 0.5, 0.01)
    assert g.q[jy, jx, k] == g.q_miss  # crossed by 51 rays, missed once
    assert g.q[cell(g, 2.02, 0.04)[1], cell(g, 2.02, 0.04)[0], g.layer_of(1.02)] == g.q_hit
    assert g.insertions == 1


def test_values_clamp_at_p_min_and_p_max():
    g = make_grid()
    for _ in range(40):
        g.insert_cloud(np.array([[1.02, 0.02, 0.01]], np.float32), (0, 0, 1.0, 0, 0, 0))
    ix, iy = cell(g, 1.02, 0.02)
    col = g.column_logodds(ix, iy)
    k = g.layer_of(1.01)
    assert col[k] == pytest.approx(logit(0.97), abs=1e-3)
    jx, jy = cell(g, 0.5, 0.02)
    assert g.column_logodds(jx, jy)[k] == pytest.approx(logit(0.12), abs=1e-3)
    assert np.isnan(g.column_logodds(jx, jy)[k + 1])  # a layer no ray crossed
    assert g.q.max() == g.q_max and g.q[g.q != UNKNOWN].min() == g.q_min


def test_floor_and_overhead_points_clear_the_band_part_of_their_rays_and_never_mark():
    g = make_grid()
    sensor = (0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    pts = np.array([[2.0, 0.0, -1.0], [1.0, 1.0, 1.5], [2.0, -1.0, -1.2]], np.float32)
    s = g.insert_cloud(pts, sensor)
    assert s.outside_band == 3 and s.hits == 0 and s.rays == 3
    assert (g.q < g.q_occ).all()
    # The floor ray crosses the band from z = 1 down to z = 0.05 over x in [0, 1.9].
    for x in (0.31, 1.02, 1.73):  # clear of voxel boundaries
        ix, iy = cell(g, x, 0.001)
        z = 1.0 - x / 2.0
        assert g.q[iy, ix, g.layer_of(z)] == g.q_miss
    # Under the floor point, below the band, nothing: the band starts 5 cm up.
    ix, iy = cell(g, 1.99, 0.001)
    assert (g.q[iy, ix, 1:] == UNKNOWN).all()
    # The overhead ray leaves the band at z = 1.65 (x = y = 0.65) and marks nothing beyond.
    ix, iy = cell(g, 0.9, 0.9)
    assert (g.q[iy, ix] == UNKNOWN).all()


def test_keep_before_hit_spares_voxels_next_to_the_return():
    plain, kept = make_grid(), make_grid(keep_before_hit_m=0.1)
    for g in (plain, kept):
        g.insert_cloud(np.array([[1.01, 0.01, 0.0]], np.float32), (0.0, 0.0, 1.02, 0.0, 0.0, 0.0))
    k = plain.layer_of(1.02)
    iy = cell(plain, 0, 0.01)[1]
    # Cells 1.0 m (hit), 0.95 m, 0.85 m ahead.
    assert plain.q[iy, 119, k] == plain.q_miss and kept.q[iy, 119, k] == UNKNOWN
    assert kept.q[iy, 116, k] == kept.q_miss
    assert plain.q[iy, 120, k] == kept.q[iy, 120, k] == plain.q_hit


def test_sensor_pose_rotates_the_cloud():
    g = make_grid()
    # Yaw 90 deg: x forward points north; pitch 90 deg down would point at the floor.
    g.insert_cloud(np.array([[1.0, 0.0, 0.0]], np.float32), (0.0, 0.0, 1.0, 0.0, 0.0, math.pi / 2))
    ix, iy = cell(g, 0.0, 1.0)
    assert g.occupancy()[iy, ix] == 70
    g2 = make_grid()
    s = g2.insert_cloud(
        np.array([[0.5, 0.0, 0.0]], np.float32), (0.0, 0.0, 0.8, 0.0, math.pi / 2, 0.0)
    )
    assert s.hits == 1
    ix, iy = cell(g2, 0.0, 0.0)
    assert g2.heights()[iy, ix] == pytest.approx(0.35)  # the point at z = 0.3: layer [0.3, 0.35)


def test_scan_counts_like_the_2d_grid_and_projects_onto_it():
    """A planar scan alone: the projection equals the 2-D LogOddsGrid's occupancy (to the
    percent rounding of the fixed-point log-odds), invalid and no-return beams alike."""
    rng = np.random.default_rng(3)
    n = 360
    r = rng.uniform(0.5, 4.5, n).astype(np.float32)
    r[::17] = np.inf
    r[::29] = np.nan
    r[5] = 0.01
    flat = LogOddsGrid(
        200, 200, 0.05, -5.0, -5.0, LogOddsParams(p_miss=0.45), keep_before_hit_m=0.1
    )
    vox = make_grid(params=LogOddsParams(p_miss=0.45), keep_before_hit_m=0.1)
    inc = 2 * math.pi / n
    for x, y, yaw in ((0.013, 0.021, 0.1), (0.61, -0.33, 1.0)):
        a = flat.insert_scan(r, 0.0, inc, 0.1, 20.0, x, y, yaw, no_return_clear_m=2.0)
        b = vox.insert_scan(
            r, 0.0, inc, 0.1, 20.0, (x, y, 0.5, 0.0, 0.0, yaw), no_return_clear_m=2.0
        )
        assert (a.hits, a.invalid, a.no_return, a.rays) == (b.hits, b.invalid, b.no_return, b.rays)
    fo, vo = flat.occupancy(), vox.occupancy()
    np.testing.assert_array_equal(fo >= 0, vo >= 0)
    np.testing.assert_array_equal(fo >= 50, vo >= 50)
    assert np.abs(fo.astype(int) - vo).max() <= 1
    # Only the scan plane's layer was observed: 0.5 m lies in layer 9, [0.5, 0.55).
    seen = (vox.q != UNKNOWN).any(axis=(0, 1))
    assert np.flatnonzero(seen).tolist() == [vox.layer_of(0.5)]


# -- projection, heights, grazing -----------------------------------------------------------


def test_projection_and_height_grid():
    g = make_grid(min_observed_voxels=1)
    sensor = (0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    # A return at 0.32 m 1 m ahead (obstacle top in layer [0.30, 0.35)), one at 1.2 m 1 m to
    # the left, and a floor point 2 m behind (free column, nothing occupied).
    pts = np.array([[1.01, 0.01, -0.68], [0.01, 1.01, 0.2], [-2.01, 0.01, -1.0]], np.float32)
    for _ in range(3):
        g.insert_cloud(pts, sensor)
    occ, hgt = g.occupancy(), g.heights()
    a, b, f = cell(g, 1.01, 0.01), cell(g, 0.01, 1.01), cell(g, -1.0, 0.01)
    assert occ[a[1], a[0]] >= 50 and hgt[a[1], a[0]] == pytest.approx(0.35)
    assert occ[b[1], b[0]] >= 50 and hgt[b[1], b[0]] == pytest.approx(1.25)
    assert 0 <= occ[f[1], f[0]] < 50 and hgt[f[1], f[0]] == 0.0
    # Each free column reports its highest observed voxel: on the floor ray's path, few
    # layers are observed, none occupied.
    p = 1 / (1 + math.exp(-(3 * g.q_miss / LOGODDS_SCALE)))
    assert occ[f[1], f[0]] == round(100 * p)
    assert (occ[0, :] == -1).all() and (hgt[0, :] == 0).all()  # never observed
    # Obstacle columns are exactly those with an occupied voxel, heights only there.
    occupied = (g.q >= g.q_occ).any(axis=2)
    np.testing.assert_array_equal(occ >= 50, occupied)
    np.testing.assert_array_equal(hgt > 0, occupied)
    # With min_observed_voxels, thinly observed free columns are reported unknown.
    strict = make_grid(min_observed_voxels=4)
    for _ in range(3):
        strict.insert_cloud(pts, sensor)
    so = strict.occupancy()
    nobs = (strict.q != UNKNOWN).sum(axis=2)
    np.testing.assert_array_equal(so == -1, (nobs < 4) & ~occupied)
    assert so[a[1], a[0]] == occ[a[1], a[0]]


def top_surface_cloud(box: Box, cam_x: float) -> np.ndarray:
    """Depth points of a camera 1 m up at x = cam_x looking 50 deg down along +x at `box`."""
    return depth_camera_points([box], (cam_x, 0.0, 1.0, 0.0, math.radians(50), 0.0))


def test_grazing_rays_over_a_low_top_spare_it_and_rays_through_its_volume_clear_it():
    """The voxel holding a 0.22 m box's top, [0.20, 0.25), is crossed by rays that pass 0.5 to
    5 cm over the top on their way to the floor behind: they must not erase the box (without
    the guard they do); rays into the box's volume (the box is gone) clear it."""
    box: Box = (1.0, -0.3, 1.4, 0.3, 0.22)
    cam = (0.0, 0.0, 1.0, 0.0, math.radians(50), 0.0)
    grids = make_grid(), make_grid(graze_guard=False)
    ix, iy = cell(grids[0], 1.2, 0.0)
    k = grids[0].layer_of(0.22)
    for g in grids:
        for _ in range(3):
            g.insert_cloud(top_surface_cloud(box, 0.0), cam)
        assert g.q[iy, ix, k] >= g.q_occ and g.heights()[iy, ix] == pytest.approx(0.25)
    # A sensor 0.5 m up, 2 m before the box: rays over its far edge at 0.225-0.245 m climb
    # 4 cm over the box's 0.4 m, so they cross the top voxel over most of it.
    sensor = np.array([-1.0, 0.0, 0.5])
    ys = np.linspace(-0.29, 0.29, 30)
    over = np.array([[1.4, y, z] for y in ys for z in (0.225, 0.235, 0.245)])
    floor = sensor + (over - sensor) * (sensor[2] / (sensor[2] - over[:, 2:3]))
    for _ in range(30):
        for g in grids:
            s = g.insert_cloud(floor - sensor, (*sensor, 0.0, 0.0, 0.0))
            assert s.outside_band == len(floor)
    guarded, bare = grids
    assert guarded.q[iy, ix, k] >= guarded.q_occ and guarded.occupancy()[iy, ix] >= 50
    assert guarded.heights()[iy, ix] == pytest.approx(0.25)
    assert bare.q[iy, ix, k] < bare.q_occ  # the same rays erase an unguarded top
    # The camera's rays into the box's volume (the box is gone) reach the floor through it.
    for _ in range(10):
        guarded.insert_cloud(top_surface_cloud((0, 0, 0, 0, 0.0), 0.0), cam)
    assert guarded.q[iy, ix, k] < guarded.q_occ and guarded.heights()[iy, ix] == 0


# -- the simulated world ---------------------------------------------------------------------

LOW_BOX_WORLD = """
bounds = [-1, -2, 8, 3]
[robot]
x = 0.0
y = 0.0
[[box]]
name = "low_box"
center = [2.5, 0.0]
size = [0.4, 0.4]
height = 0.2
[[wall]]
start = [-1, 2.5]
end = [8, 2.5]
[[wall]]
start = [6.5, -2]
end = [6.5, 2.5]
"""
BOX: Box = (2.3, -0.2, 2.7, 0.2, 0.2)


def box_columns(g: VoxelGrid) -> tuple[slice, slice]:
    """Rows and columns of the box's interior cells (one cell in from its faces)."""
    x0, y0 = cell(g, BOX[0] + 0.06, BOX[1] + 0.06)
    x1, y1 = cell(g, BOX[2] - 0.06, BOX[3] - 0.06)
    return slice(y0, y1 + 1), slice(x0, x1 + 1)


def sim_sweep(g: VoxelGrid, sim: Simulator, poses, seconds: float, lidar3d: bool = True) -> None:
    """Scans at 10 Hz (and 3-D lidar clouds with them) from each pose in turn."""
    c = sim.config
    inc = 2 * math.pi / c.lidar_beams
    for i in range(round(seconds * 10)):
        x, y, yaw = poses[i % len(poses)]
        sim.place(x, y, yaw)
        lx, ly, lz, lyaw = sim.lidar_pose()
        s = g.insert_scan(
            sim.scan(),
            float(sim.scan_angles[0]),
            inc,
            c.lidar_range_min_m,
            c.lidar_range_max_m,
            (lx, ly, lz, 0.0, 0.0, lyaw),
            no_return_clear_m=5.0,
        )
        assert s.rays > 0 and s.hits > 0
        if lidar3d:
            cx, cy, cz, cyaw = sim.cloud_pose()
            g.insert_cloud(sim.cloud(), (cx, cy, cz, 0.0, 0.0, cyaw), 10.0, 0.3)


def mark_box(g: VoxelGrid, boxes: Sequence[Box], frames: int = 3) -> None:
    """Depth frames (160 x 120) from a camera 1 m up, 1.2 m before the box, pitched 50 deg
    down."""
    pose = (1.1, 0.0, 1.0, 0.0, math.radians(50), 0.0)
    pts = depth_camera_points(boxes, pose, cols=160, rows=120)
    for _ in range(frames):
        s = g.insert_cloud(pts, pose, 4.0, 0.2, forward_only=True)
        assert s.rays > 0


SWEEP_POSES = [(0.0, 0.0, 0.0), (1.2, 0.8, -0.3), (4.0, -0.6, math.pi), (1.5, -1.0, 0.5)]


def test_low_box_under_the_scan_plane_stays_occupied_through_30_s_of_scans():
    """The bar: a 0.2 m box, seen by the depth camera, stays occupied while the 2-D lidar
    (0.5 m) sweeps over it for 30 s at 10 Hz from several poses, the 3-D lidar's rays passing
    over it too. The 2-D grid fed the same scans erases it."""
    sim = Simulator(parse_world(LOW_BOX_WORLD))
    g = make_grid(params=LogOddsParams(p_miss=0.45), keep_before_hit_m=0.1)
    flat = LogOddsGrid(200, 200, 0.05, -5.0, -5.0, LogOddsParams(p_miss=0.45))
    mark_box(g, [BOX])
    rows, cols = box_columns(g)
    assert (g.occupancy()[rows, cols] >= 50).all()
    flat.restore(np.where(g.occupancy() >= 50, 97, -1).astype(np.int8))
    sim_sweep(g, sim, SWEEP_POSES, 30.0)
    assert g.insertions == 3 + 600
    occ, hgt = g.occupancy(), g.heights()
    assert (occ[rows, cols] >= 50).all()
    assert ((hgt[rows, cols] >= 0.2 - 1e-6) & (hgt[rows, cols] <= 0.25 + 1e-6)).all()
    # The scans did observe the box's columns (in their own layer, 0.5 m up), and the room.
    k = g.layer_of(0.5)
    assert (g.q[rows, cols, k] == g.q_min).all()
    # The 2-D grid loses the box to the same scans.
    for x, y, yaw in SWEEP_POSES:
        sim.place(x, y, yaw)
        lx, ly, _, lyaw = sim.lidar_pose()
        inc = 2 * math.pi / sim.config.lidar_beams
        for _ in range(5):
            flat.insert_scan(
                sim.scan(),
                float(sim.scan_angles[0]),
                inc,
                0.1,
                20.0,
                lx,
                ly,
                lyaw,
                no_return_clear_m=5.0,
            )
    assert (flat.occupancy()[rows, cols] < 50).all()


def test_a_removed_box_is_cleared_by_the_rays_that_now_pass_through_its_voxels():
    g = make_grid(params=LogOddsParams(p_miss=0.45), keep_before_hit_m=0.1)
    mark_box(g, [BOX], frames=5)
    rows, cols = box_columns(g)
    assert (g.occupancy()[rows, cols] >= 50).all()
    # The box is gone: the depth camera now sees the floor through its voxels (a hit is
    # 0.85 log-odds, a miss -0.2: 18 frames undo 5 clamped hits).
    mark_box(g, [], frames=20)
    occ, hgt = g.occupancy(), g.heights()
    assert ((occ[rows, cols] >= 0) & (occ[rows, cols] < 50)).all()
    assert (hgt[rows, cols] == 0).all()
    assert (g.q[rows, cols, : g.layer_of(0.2) + 1] < g.q_occ).all()


# -- bad input -------------------------------------------------------------------------------


def seeded() -> VoxelGrid:
    g = make_grid()
    mark_box(g, [BOX])
    return g


def test_bad_points_are_counted_and_leave_the_map_alone():
    g = seeded()
    before = g.q.copy()
    pose = (1.1, 0.0, 1.0, 0.0, math.radians(50), 0.0)
    bad = np.array(
        [
            [np.nan, 0, 0],
            [np.inf, 0, 0],
            [1, -np.inf, 0],
            [1e30, 0, 0],
            [-1.0, 0.0, 0.0],
            [-1e30, 1, 1],
            [0.05, 0, 0],
            [0.0, 0.0, 0.0],
        ],
        np.float32,
    )
    s = g.insert_cloud(bad, pose, 4.0, 0.2, forward_only=True)
    assert (s.invalid, s.absurd, s.too_near, s.rays, s.hits) == (3, 4, 1, 0, 0)
    np.testing.assert_array_equal(g.q, before)
    # Empty clouds, in any shape numpy gives them.
    empties: list[object] = [np.zeros((0, 3), np.float32), np.zeros(0), []]
    for empty in empties:
        assert g.insert_cloud(empty, pose) == VoxelStats()  # type: ignore[arg-type]
    np.testing.assert_array_equal(g.q, before)
    # A 360-degree lidar: points behind it are fine, 1e30 still absurd (not a no-return).
    s = g.insert_cloud(np.array([[-1.0, 0.0, 0.0], [1e30, 0, 0]], np.float32), pose, 4.0)
    assert (s.rays, s.absurd) == (1, 1)


def test_unusable_sensor_poses_reject_the_whole_insertion():
    g = seeded()
    before = g.q.copy()
    pts = np.array([[1.0, 0.0, -0.5]], np.float32)
    ranges = np.full(36, 2.0, np.float32)
    for pose in (
        (np.nan, 0.0, 1.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, 1.0, np.inf, 0.0, 0.0),
        (0.0, 0.0, 1.0, 0.0, 0.0, np.nan),
        (100.0, 0.0, 1.0, 0.0, 0.0, 0.0),  # 95 m east of a grid that ends at 5 m
        (0.0, -1e20, 1.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, 50.0, 0.0, 0.0, 0.0),  # 50 m up
    ):
        assert g.insert_cloud(pts, pose, 4.0).pose_rejected
        assert g.insert_scan(ranges, 0.0, 0.17, 0.1, 20.0, pose, 10.0).pose_rejected
    np.testing.assert_array_equal(g.q, before)
    # Just outside the grid but within reach: the part of the rays inside the grid counts.
    s = g.insert_scan(np.array([7.0]), 0.0, 0.0, 0.1, 20.0, (-6.0, 0.0, 0.5, 0.0, 0.0, 0.0))
    assert not s.pose_rejected and s.hits == 1
    assert (g.occupancy()[100, :20] >= 0).all()


def test_bad_parameters_raise():
    with pytest.raises(OccupancyParameterError, match="whole number"):
        make_grid(band_min_m=0.05, band_max_m=1.63)
    with pytest.raises(OccupancyParameterError, match="layers"):
        make_grid(band_max_m=4.0, voxel_m=0.05)
    with pytest.raises(OccupancyParameterError, match="band_min_m"):
        make_grid(band_min_m=1.0, band_max_m=0.5)
    with pytest.raises(OccupancyParameterError, match="size"):
        VoxelGrid(0, 10, 0.05)
    with pytest.raises(OccupancyParameterError, match="max_range_m"):
        make_grid().insert_cloud(np.zeros((1, 3)), (0, 0, 0, 0, 0, 0), max_range_m=-1.0)


# -- restore and memory ----------------------------------------------------------------------


def test_restore_takes_up_a_published_map_and_its_heights():
    first = seeded()
    sim = Simulator(parse_world(LOW_BOX_WORLD))
    sim_sweep(first, sim, SWEEP_POSES[:1], 0.3, lidar3d=False)
    occ, hgt = first.occupancy(), first.heights()
    again = make_grid()
    n = again.restore(occ, hgt)
    assert n == int((occ >= 0).sum()) > 1000
    ro, rh = again.occupancy(), again.heights()
    np.testing.assert_array_equal(ro >= 0, occ >= 0)
    np.testing.assert_array_equal(ro >= 50, occ >= 50)
    obstacle = occ >= 50
    np.testing.assert_array_equal(ro[obstacle], occ[obstacle])
    np.testing.assert_allclose(rh, hgt, atol=1e-6)
    # Free columns come back free but weak: one hit makes a low obstacle appear there.
    free = (occ >= 0) & ~obstacle
    assert (ro[free] < 50).all() and (again.q[free] >= again.q_miss).all()
    # Without a height grid an obstacle column fills the band.
    full = make_grid()
    full.restore(occ)
    assert np.allclose(full.heights()[obstacle], 1.65)
    with pytest.raises(OccupancyParameterError, match="does not fit"):
        again.restore(np.zeros((10, 10), np.int8))
    with pytest.raises(OccupancyParameterError, match="do not fit"):
        again.restore(occ, np.zeros((10, 10), np.float32))


def test_memory_of_a_50_m_floor_at_5_cm_is_bounded():
    g = VoxelGrid(1000, 1000, 0.05, band_min_m=0.05, band_max_m=1.65, voxel_m=0.05)
    assert g.layers == 32
    cols = 1000 * 1000
    # int16 per voxel, 32 bytes per column, a transient table of one 36-byte entry per 16
    # columns (and its two counters), and the 64 KB occupancy table.
    assert g.nbytes == 2 * cols * 32 + 32 * cols + 36 * (cols // 16) + 16 + 65536
    assert g.nbytes < 100 * 2**20
    arrays = [v for v in vars(g).values() if isinstance(v, np.ndarray)]
    assert sum(a.nbytes for a in arrays) == g.nbytes  # nothing held outside the count
    # An insertion allocates nothing the size of the grid.
    pose = (25.0, 25.0, 1.0, 0.0, math.radians(50), 0.0)
    g.insert_cloud(depth_camera_points([], pose), pose, 4.0, 0.2, forward_only=True)
    assert sum(a.nbytes for a in vars(g).values() if isinstance(a, np.ndarray)) == g.nbytes


# -- moving obstacles (the transient rule) --------------------------------------------------

TICK_NS = 100_000_000  # 10 Hz
FAN_SENSOR = (0.0, 0.01, 1.0, 0.0, 0.0, 0.0)  # a lidar 1 m up
WALL_X_M = 3.02  # a wall across the fan's rays
MOVER_X_M = 2.02  # where something steps into them


def fan(x_m: float) -> np.ndarray:
    """A vertical fan of rays (sensor frame) towards the wall's points at heights 0.1-1.6 m,
    ending at `x_m`: the same rays, shortened where something stands in them."""
    z = np.linspace(0.1, 1.6, 31) - FAN_SENSOR[2]
    wall = np.column_stack([np.full_like(z, WALL_X_M), np.zeros_like(z), z])
    return (wall * (x_m / WALL_X_M)).astype(np.float32)


def level_scan(g: VoxelGrid, stamp_ns: int) -> VoxelStats:
    """One beam at 0.5 m along the fan's azimuth to the wall: it crosses one layer only."""
    pose = (0.0, 0.01, 0.52, 0.0, 0.0, 0.0)
    return g.insert_scan([WALL_X_M], 0.0, 0.0, 0.1, 20.0, pose, stamp_ns=stamp_ns)


def column_occupied(g: VoxelGrid, x: float) -> bool:
    ix, iy = cell(g, x, 0.01)
    return bool(g.occupancy()[iy, ix] >= 50)


def watch_the_wall(g: VoxelGrid, ticks: int, sensors: Sequence[Pose6] = (FAN_SENSOR,)) -> int:
    """The fan sees the empty space before the wall: its rays clear it."""
    for t in range(ticks):
        for pose in sensors:
            g.insert_cloud(fan(WALL_X_M), pose, 10.0, stamp_ns=t * TICK_NS)
    return ticks


def test_a_voxel_observed_free_then_hit_is_cleared_after_the_hold():
    """Something steps into rays that crossed free space, then leaves; afterwards only the
    level scan's layer is crossed again. The grid clears the whole column once the hold has
    passed since the last hit; without the rule its other layers stay occupied for good."""
    grids = [make_grid(keep_before_hit_m=0.1), make_grid(keep_before_hit_m=0.1, transient_hold_s=0)]
    for g in grids:
        t = watch_the_wall(g, 10)
        assert column_occupied(g, WALL_X_M) and not column_occupied(g, MOVER_X_M)
        ix, iy = cell(g, WALL_X_M, 0.01)
        assert not g.transient()[iy, ix].any()  # the wall was never seen free: static
        for _ in range(3):  # it stands there for 0.3 s
            g.insert_cloud(fan(MOVER_X_M), FAN_SENSOR, 10.0, stamp_ns=t * TICK_NS)
            t += 1
        last_hit_ns = (t - 1) * TICK_NS
        assert column_occupied(g, MOVER_X_M)
        jx, jy = cell(g, MOVER_X_M, 0.01)
        if g.transient_hold_s > 0:
            assert g.transient()[jy, jx].sum() >= 20  # marked in most of its layers
        # It has gone: the level scan passes through where it stood, at 10 Hz.
        cleared_at = None
        for _ in range(40):
            level_scan(g, t * TICK_NS)
            if cleared_at is None and not column_occupied(g, MOVER_X_M):
                cleared_at = t * TICK_NS
            t += 1
        assert column_occupied(g, WALL_X_M)  # the wall stays
        if g.transient_hold_s > 0:
            assert cleared_at is not None
            # Not before the hold, and at the first insertion after it.
            assert cleared_at - last_hit_ns == pytest.approx(1.1e9)
            assert (g.q[jy, jx] < g.q_occ).all() and not g.transient()[jy, jx].any()
            assert g.transient_cleared >= 1
        else:
            assert cleared_at is None
            assert (g.q[jy, jx] >= g.q_occ).sum() >= 20  # a ghost in every layer not crossed


def test_without_stamps_the_rule_never_clears():
    g = make_grid(keep_before_hit_m=0.1)
    for _ in range(10):
        g.insert_cloud(fan(WALL_X_M), FAN_SENSOR, 10.0)
    for _ in range(3):
        g.insert_cloud(fan(MOVER_X_M), FAN_SENSOR, 10.0)
    for _ in range(40):
        g.insert_scan([WALL_X_M], 0.0, 0.0, 0.1, 20.0, (0.0, 0.01, 0.52, 0.0, 0.0, 0.0))
    assert column_occupied(g, MOVER_X_M) and g.now_ns == 0 and g.transient_cleared == 0


def test_something_that_stays_long_enough_becomes_static():
    """Hit for transient_confirm_s without a gap: an obstacle; leaving, only misses clear it."""
    g = make_grid(keep_before_hit_m=0.1, transient_hold_s=1.0, transient_confirm_s=2.0)
    t = watch_the_wall(g, 10)
    for _ in range(25):  # 2.5 s
        g.insert_cloud(fan(MOVER_X_M), FAN_SENSOR, 10.0, stamp_ns=t * TICK_NS)
        t += 1
    jx, jy = cell(g, MOVER_X_M, 0.01)
    assert not g.transient()[jy, jx].any()
    for _ in range(40):
        level_scan(g, t * TICK_NS)
        t += 1
    assert column_occupied(g, MOVER_X_M) and g.transient_cleared == 0


def test_a_column_holding_a_static_obstacle_keeps_what_stepped_in_above_it():
    """Occupied voxels not transient (a low box seen before) make the column static: nothing
    of it is cleared, though rays pass through the transient voxels above the box."""
    g = make_grid(keep_before_hit_m=0.1)
    t = watch_the_wall(g, 10)
    jx, jy = cell(g, MOVER_X_M, 0.01)
    box = [(2.005, 0.005, 2.045, 0.045, 0.2)]  # inside the column the mover steps into
    cam = (MOVER_X_M - 1.0, 0.01, 1.0, 0.0, math.radians(45), 0.0)
    g.insert_cloud(depth_camera_points(box, cam), cam, 4.0, 0.2, forward_only=True, stamp_ns=0)
    box_layers = g.q[jy, jx] >= g.q_occ
    assert box_layers.any() and not g.transient()[jy, jx][box_layers].any()
    for _ in range(3):
        g.insert_cloud(fan(MOVER_X_M), FAN_SENSOR, 10.0, stamp_ns=t * TICK_NS)
        t += 1
    above = g.q[jy, jx] >= g.q_occ
    for _ in range(30):
        level_scan(g, t * TICK_NS)
        t += 1
    assert g.transient_cleared == 0
    assert (g.q[jy, jx][box_layers] >= g.q_occ).all()
    assert (above & (g.q[jy, jx] >= g.q_occ)).sum() >= above.sum() - 1  # but the scan's layer


def depth_frames(
    g: VoxelGrid, boxes: Sequence[Box], frames: int, t: int, every: int = 1
) -> tuple[int, VoxelStats]:
    """`mark_box`'s camera, stamped at 10 Hz from tick `t`; returns the next tick."""
    pose = (1.1, 0.0, 1.0, 0.0, math.radians(50), 0.0)
    pts = depth_camera_points(boxes, pose, cols=160, rows=120)
    s = VoxelStats()
    for _ in range(frames):
        s = g.insert_cloud(pts, pose, 4.0, 0.2, forward_only=True, stamp_ns=t * TICK_NS)
        t += every
    return t, s


def stamped_sweep(g: VoxelGrid, sim: Simulator, seconds: float, t: int) -> int:
    """`sim_sweep` with every scan and cloud stamped at 10 Hz from tick `t`."""
    c = sim.config
    inc = 2 * math.pi / c.lidar_beams
    for i in range(round(seconds * 10)):
        x, y, yaw = SWEEP_POSES[i % len(SWEEP_POSES)]
        sim.place(x, y, yaw)
        lx, ly, lz, lyaw = sim.lidar_pose()
        pose = (lx, ly, lz, 0.0, 0.0, lyaw)
        stamp = t * TICK_NS
        g.insert_scan(sim.scan(), float(sim.scan_angles[0]), inc, 0.1, 20.0, pose, 20.0, 5.0, stamp)
        cx, cy, cz, cyaw = sim.cloud_pose()
        g.insert_cloud(sim.cloud(), (cx, cy, cz, 0.0, 0.0, cyaw), 10.0, 0.3, stamp_ns=stamp)
        t += 1
    return t


@pytest.mark.parametrize("floor_seen_first", [False, True])
def test_a_low_box_seen_once_stays_through_30_s_of_stamped_scans(floor_seen_first: bool):
    """A 0.2 m box the depth camera saw once stays while the lidars sweep over it for 30 s:
    when it was never seen free before (a static obstacle seen for the first time, in one
    frame), and also when the camera had seen the floor there first (it moved in, its voxels
    are transient; seen in the three frames its hits need to outweigh the free evidence): rays
    over it cross no transient voxel of its columns, so they are no evidence of motion."""
    sim = Simulator(parse_world(LOW_BOX_WORLD))
    g = make_grid(params=LogOddsParams(p_miss=0.45), keep_before_hit_m=0.1)
    t = 0
    if floor_seen_first:
        t, _ = depth_frames(g, [], 10, t)
    t, s = depth_frames(g, [BOX], 3 if floor_seen_first else 1, t)
    assert s.hits > 0
    rows, cols = box_columns(g)
    assert (g.occupancy()[rows, cols] >= 50).all()
    assert g.transient()[rows, cols].any() == floor_seen_first
    t = stamped_sweep(g, sim, 30.0, t)
    occ, hgt = g.occupancy(), g.heights()
    assert (occ[rows, cols] >= 50).all()
    assert ((hgt[rows, cols] >= 0.2 - 1e-6) & (hgt[rows, cols] <= 0.25 + 1e-6)).all()
    assert not g.transient()[rows, cols].any()  # 30 s without a ray through it: static
    # The box is taken away: the camera's rays reach the floor through its voxels again.
    t, _ = depth_frames(g, [], 20, t)
    assert ((g.occupancy()[rows, cols] >= 0) & (g.occupancy()[rows, cols] < 50)).all()


def test_restore_starts_with_no_transient_voxels_and_a_full_table_keeps_hits():
    g = make_grid(keep_before_hit_m=0.1, transient_capacity=1)
    fans = (FAN_SENSOR, (0.0, 0.31, 1.0, 0.0, 0.0, 0.0))  # two fans, 0.3 m apart
    t = watch_the_wall(g, 10, fans)
    for _ in range(3):  # something steps into both: two columns, a table of one
        for pose in fans:
            g.insert_cloud(fan(MOVER_X_M), pose, 10.0, stamp_ns=t * TICK_NS)
        t += 1
    assert g.transient().any(axis=2).sum() == 1 and g.transient_unmarked > 0
    ix, iy = cell(g, MOVER_X_M, 0.31)
    assert g.occupancy()[iy, ix] >= 50  # the unmarked column is an ordinary obstacle
    occ, hgt = g.project()
    g.restore(occ, hgt)
    assert not g.transient().any()
