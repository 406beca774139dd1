"""Mapper benchmark: grid -> circles, scan -> grid, cloud -> grid, each beside a peer.

1. Grid -> circles on 2048 x 2048 maps (the real Levine Hall map and two synthetic ones like
   the peer baselines': random blobs and a braided maze), against a straightforward OpenCV
   Algorithm 1 (connectedComponentsWithStats, findContours on the largest component, a numpy
   centroid / max-radius per component over its bounding box). Ours: `thesis_circles` (the
   same algorithm plus the safety fixes) and `cover_circles`; count, coverage and free space
   lost are reported for all three.
2. One 360-beam scan, ray-cast on the Willow Garage map (real building, 20 m range), into a
   1000 x 1000 log-odds grid at 5 cm (target <= 1 ms), beside pyoctomap inserting the same
   360 end points as a planar cloud.
3. A 16 x 900-point cloud (16 rings, +-15 degrees, sensor 1 m high, 2.5 m walls, floor) from
   the same map, into the 1000 x 1000 grid with the height band (target <= 5 ms), beside
   pyoctomap's `insertPointCloud` of the same cloud at 5 cm voxels.
4. The height-aware grid (`VoxelGrid`, 1000 x 1000 columns x 32 layers of 5 cm over
   [0.05, 1.65) m) at the same place: one 160 x 120 depth cloud (a camera 1.0 m up pitched 50
   degrees down, 80 x 60 degree field of view, floor and two low boxes, 0.2-4 m) and one
   16 x 360 lidar cloud (1.45 m up, +-15 degrees, 20 m), each beside pyoctomap inserting the
   same points from the same origin at 5 cm with the same max range; the 360-beam scan into
   the voxel grid (target <= 1 ms); and the publish-time projection (occupancy + heights) of
   an 800 x 800 x 32 grid.
5. People in view: the live mapper (the node's handlers and settings, its 800 x 800 x 32
   grid) fed the simulator's real sensor messages (2-D scan and depth camera at 10 Hz, 3-D
   lidar at 5 Hz) from a standing robot while a person crosses the room ahead of it twice
   (`tests.unit.test_mapper_people`), per insertion, with the rule for moving obstacles
   (voxels.py, "Moving obstacles") and without it (`transient_hold_s = 0`), and in the same
   room without the person; beside it what the rule is for: how long occupied cells outlive
   the person.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable

import cv2
import numpy as np
import numpy.typing as npt

from services.mapper.circles import circle_metrics, cover_circles, thesis_circles, warm_up
from services.mapper.maps import GridMap, load_map
from services.mapper.occupancy import LogOddsGrid, rotation_rpy
from services.mapper.voxels import VoxelGrid
from tests.bench.harness import Report, Stats, measure, ratio
from tests.support import SHARED_DATA
from tests.unit.test_mapper_voxels import depth_camera_points

RES_M = 0.05
CircleFn = Callable[[npt.NDArray[np.bool_]], tuple[np.ndarray, np.ndarray]]
GRID_CELLS = 1000
SENSOR_XY = (20.0, 24.0)  # m, in the Willow Garage map (a corridor crossing)
MAX_RANGE_M = 20.0


# --------------------------------------------------------------------------------------------
# peer: straightforward OpenCV Algorithm 1


def opencv_algorithm1(
    occ: npt.NDArray[np.bool_], res: float, r_th: float, r0: float
) -> tuple[np.ndarray, np.ndarray]:
    mask = occ.astype(np.uint8)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return np.zeros((0, 2)), np.zeros(0)
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    centers, radii = [], []
    for i in range(1, n):
        if i == largest:
            continue
        x, y, w, h = stats[i, :4]
        ys, xs = np.nonzero(labels[y : y + h, x : x + w] == i)
        cx, cy = cents[i]
        r = np.sqrt(((xs + x - cx) ** 2 + (ys + y - cy) ** 2).max()) + max(w, h) / (w + h)
        r_m = r * res
        centers.append(((cx + 0.5) * res, (cy + 0.5) * res))
        radii.append(r0 if r_m < r_th else r_m)
    contours, _ = cv2.findContours(
        (labels == largest).astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE
    )
    pts = np.unique(np.concatenate([c.reshape(-1, 2) for c in contours]), axis=0)
    for px, py in pts:
        centers.append(((px + 0.5) * res, (py + 0.5) * res))
        radii.append(r0 if 0.5 * res < r_th else 0.5 * res)
    return np.asarray(centers), np.asarray(radii)


# --------------------------------------------------------------------------------------------
# maps


def blobs(n: int, seed: int = 1) -> npt.NDArray[np.bool_]:
    rng = np.random.default_rng(seed)
    occ = np.zeros((n, n), bool)
    while occ.mean() < 0.2:
        x, y = rng.integers(0, n, 2)
        w, h = rng.integers(n // 64, n // 10, 2)
        occ[y : y + h, x : x + w] = True
    return occ


def braided_maze(n: int, corridor: int = 3, seed: int = 2) -> npt.NDArray[np.bool_]:
    """A maze of 1-cell walls around `corridor`-wide passages, with ~10 % walls removed."""
    rng = np.random.default_rng(seed)
    step = corridor + 1
    cells = n // step
    occ = np.ones((cells * step + 1, cells * step + 1), bool)
    seen = np.zeros((cells, cells), bool)
    stack = [(0, 0)]
    seen[0, 0] = True
    occ[1 : 1 + corridor, 1 : 1 + corridor] = False
    while stack:
        cx, cy = stack[-1]
        nbrs = [
            (cx + dx, cy + dy)
            for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))
            if 0 <= cx + dx < cells and 0 <= cy + dy < cells and not seen[cy + dy, cx + dx]
        ]
        if not nbrs:
            stack.pop()
            continue
        nx, ny = nbrs[rng.integers(len(nbrs))]
        seen[ny, nx] = True
        x0, y0 = min(cx, nx) * step + 1, min(cy, ny) * step + 1
        occ[
            y0 : y0 + (abs(ny - cy) * step + corridor), x0 : x0 + (abs(nx - cx) * step + corridor)
        ] = False
        stack.append((nx, ny))
    walls = np.argwhere(occ[1:-1, 1:-1])
    drop = walls[rng.random(len(walls)) < 0.1] + 1
    occ[drop[:, 0], drop[:, 1]] = False
    out = np.zeros((n, n), bool)
    m = min(n, occ.shape[0])
    out[:m, :m] = occ[:m, :m]
    return out


# --------------------------------------------------------------------------------------------
# sensors


def raycast(grid: GridMap, x: float, y: float, angles: np.ndarray, max_r: float) -> np.ndarray:
    """Ranges from (x, y) to the first occupied cell along each angle (inf = none in range)."""
    occ = grid.occupied()
    t = np.arange(0.0, max_r, grid.resolution_m / 4)
    px = x + np.cos(angles)[:, None] * t[None, :]
    py = y + np.sin(angles)[:, None] * t[None, :]
    ix, iy = grid.world_to_cell(np.stack([px, py], -1).reshape(-1, 2))
    inside = grid.in_bounds(ix, iy)
    hit = np.zeros(ix.shape, bool)
    hit[inside] = occ[iy[inside], ix[inside]]
    hit = hit.reshape(px.shape)
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), -1)
    return np.where(first >= 0, t[np.maximum(first, 0)], np.inf)


def lidar_cloud(
    grid: GridMap, sensor_z: float = 1.0, wall_h: float = 2.5, n_az: int = 900
) -> np.ndarray:
    az = np.linspace(-math.pi, math.pi, n_az, endpoint=False)
    el = np.deg2rad(np.linspace(-15.0, 15.0, 16))
    dxy = raycast(grid, *SENSOR_XY, az, MAX_RANGE_M)
    E, D = np.meshgrid(el, dxy, indexing="ij")
    A = np.broadcast_to(az, E.shape)
    with np.errstate(invalid="ignore"):
        d = D / np.cos(E)
        z = sensor_z + d * np.sin(E)
        floor = (z < 0) | (~np.isfinite(d) & (E < 0))
        d = np.where(floor, sensor_z / np.abs(np.sin(np.minimum(E, -1e-6))), d)
        ceiling = (z > wall_h) | (~np.isfinite(d) & (E >= 0))
        d = np.where(ceiling & ~floor, (wall_h - sensor_z) / np.maximum(np.sin(E), 1e-6), d)
    d = np.minimum(d, 30.0)
    pts = np.stack([d * np.cos(E) * np.cos(A), d * np.cos(E) * np.sin(A), d * np.sin(E)], -1)
    return pts.reshape(-1, 3)


# --------------------------------------------------------------------------------------------


def interleaved(fns: list[Callable[[], object]], repeat: int) -> list[Stats]:
    """Time several callables round-robin (one warm-up each), so that the machine's load,
    which changes by the second on a shared host, weighs on all of them alike."""
    for fn in fns:
        fn()
    samples: list[list[float]] = [[] for _ in fns]
    for _ in range(repeat):
        for fn, out in zip(fns, samples, strict=True):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
    return [Stats(tuple(s)) for s in samples]


def _circles_section(report: Report) -> None:
    report.heading("Grid -> circles, 2048 x 2048")
    maps: list[tuple[str, npt.NDArray[np.bool_], npt.NDArray[np.bool_]]] = []
    levine = SHARED_DATA / "rosmaps" / "levine" / "map.yaml"
    if levine.is_file():
        g = load_map(levine)
        maps.append(("levine (real)", g.occupied(), g.free()))
    for name, occ in (("blobs2048", blobs(2048)), ("maze2048", braided_maze(2048))):
        maps.append((name, occ, ~occ))
    warm_up()
    methods: list[tuple[str, CircleFn]] = [
        ("OpenCV Algorithm 1 (peer)", lambda o: opencv_algorithm1(o, RES_M, RES_M, RES_M)),
        ("ours: thesis_circles", lambda o: thesis_circles(o, RES_M)),
        ("ours: cover_circles", lambda o: cover_circles(o, RES_M)),
    ]
    rows = []
    for name, occ, free in maps:
        stats = interleaved([functools.partial(fn, occ) for _, fn in methods], repeat=7)
        peer = stats[0]
        for (label, fn), st in zip(methods, stats, strict=True):
            c, r = fn(occ)
            m = circle_metrics(occ, free, RES_M, (0.0, 0.0), c, r)
            rows.append(
                [
                    name,
                    label,
                    st.ms(),
                    "—" if st is peer else ratio(st, peer),
                    m.circles,
                    f"{100 * m.coverage:.2f}%",
                    f"{100 * m.free_space_lost:.3f}%",
                ]
            )
    report.table(
        [
            "map",
            "method",
            "ms median (min–max)",
            "vs peer",
            "circles",
            "coverage",
            "free space lost",
        ],
        rows,
    )
    report.note(
        "Coverage = occupied cells whose whole square lies inside one circle; the peer (the "
        "algorithm as written) leaves corners out, ours adds the safety fixes. Target: ours "
        "no slower than the peer (ratio >= 1). The three methods run round-robin, 7 times each."
    )


def _sensor_section(report: Report) -> None:
    import pyoctomap

    willow = SHARED_DATA / "rosmaps" / "willow_garage" / "map.yaml"
    if not willow.is_file():
        report.note("Sensor benchmarks skipped: shared data absent.")
        return
    g = load_map(willow)
    sx, sy = SENSOR_XY
    origin = (sx - GRID_CELLS * RES_M / 2, sy - GRID_CELLS * RES_M / 2)
    inc = 2 * math.pi / 360
    ranges = raycast(g, sx, sy, np.arange(360) * inc, MAX_RANGE_M)
    grid = LogOddsGrid(GRID_CELLS, GRID_CELLS, RES_M, *origin)

    def scan() -> None:
        grid.insert_scan(ranges, 0.0, inc, 0.05, MAX_RANGE_M, sx, sy, 0.0, no_return_clear_m=5.0)

    ok = np.isfinite(ranges)
    ang = np.arange(360)[ok] * inc
    ends = np.column_stack(
        [sx + ranges[ok] * np.cos(ang), sy + ranges[ok] * np.sin(ang), np.full(ok.sum(), 1.0)]
    )
    tree = pyoctomap.OcTree(RES_M)
    sensor3 = np.array([sx, sy, 1.0])

    def octo_scan() -> None:
        tree.insertPointCloud(ends, sensor3, max_range=MAX_RANGE_M)

    cloud = lidar_cloud(g)
    cgrid = LogOddsGrid(GRID_CELLS, GRID_CELLS, RES_M, *origin)
    pose = (sx, sy, 1.0, 0.0, 0.0, 0.0)

    def ours_cloud() -> None:
        cgrid.insert_cloud(cloud, pose, 0.1, 1.6, max_range_m=MAX_RANGE_M, min_range_m=0.3)

    world = cloud + sensor3
    tree2 = pyoctomap.OcTree(RES_M)

    def octo_cloud() -> None:
        tree2.insertPointCloud(world, sensor3, max_range=MAX_RANGE_M)

    s_ours = measure(scan, repeat=51, warmup=3)
    s_peer = measure(octo_scan, repeat=7, warmup=1)
    c_ours = measure(ours_cloud, repeat=31, warmup=3)
    c_peer = measure(octo_cloud, repeat=5, warmup=1)
    report.heading("Sensor insertion")
    report.table(
        [
            "input",
            "ours ms median (min–max)",
            "pyoctomap ms median (min–max)",
            "vs pyoctomap",
            "target",
        ],
        [
            [
                f"360-beam scan ({int(ok.sum())} returns) -> 1000², 5 cm",
                s_ours.ms(),
                s_peer.ms(),
                ratio(s_ours, s_peer),
                f"<= 1 ms: {'met' if s_ours.median <= 1e-3 else 'NOT met'}",
            ],
            [
                f"16 x 900 cloud ({len(cloud)} points) -> 1000², 5 cm",
                c_ours.ms(),
                c_peer.ms(),
                ratio(c_ours, c_peer),
                f"<= 5 ms: {'met' if c_ours.median <= 5e-3 else 'NOT met'}",
            ],
        ],
    )
    report.note(
        "pyoctomap builds a 3-D octree (5 cm voxels) by ray casting every point; ours traces the "
        "2-D projection of each ray's in-band part into the log-odds grid (exact grid "
        "traversal), with rays that share a 2-D projection traced once. The scan row gives "
        "pyoctomap the scan's end points as a planar cloud."
    )


def _voxel_section(report: Report) -> None:
    import pyoctomap

    willow = SHARED_DATA / "rosmaps" / "willow_garage" / "map.yaml"
    if not willow.is_file():
        report.note("Height-aware benchmarks skipped: shared data absent.")
        return
    g = load_map(willow)
    sx, sy = SENSOR_XY
    origin = (sx - GRID_CELLS * RES_M / 2, sy - GRID_CELLS * RES_M / 2)

    def grid() -> VoxelGrid:
        return VoxelGrid(GRID_CELLS, GRID_CELLS, RES_M, *origin, keep_before_hit_m=0.1)

    # Depth camera 1.0 m up, pitched 50 deg down, looking east at two low boxes on the floor.
    cam = (sx, sy, 1.0, 0.0, math.radians(50), 0.0)
    boxes = [
        (sx + 0.9, sy - 0.3, sx + 1.3, sy + 0.1, 0.2),
        (sx + 1.5, sy + 0.2, sx + 1.9, sy + 0.6, 0.4),
    ]
    depth = depth_camera_points(boxes, cam, cols=160, rows=120, hfov_deg=80.0, vfov_deg=60.0)
    depth_world = depth.astype(np.float64) @ rotation_rpy(*cam[3:]).T + np.array(cam[:3])
    lidar = lidar_cloud(g, sensor_z=1.45, n_az=360)
    lidar_pose = (sx, sy, 1.45, 0.0, 0.0, 0.0)
    lidar_world = lidar + np.array(lidar_pose[:3])
    dgrid, lgrid = grid(), grid()
    dtree, ltree = pyoctomap.OcTree(RES_M), pyoctomap.OcTree(RES_M)

    def ours_depth() -> None:
        dgrid.insert_cloud(depth, cam, 4.0, 0.2, forward_only=True)

    def octo_depth() -> None:
        dtree.insertPointCloud(depth_world, np.array(cam[:3]), max_range=4.0)

    def ours_lidar() -> None:
        lgrid.insert_cloud(lidar, lidar_pose, MAX_RANGE_M, 0.3)

    def octo_lidar() -> None:
        ltree.insertPointCloud(lidar_world, np.array(lidar_pose[:3]), max_range=MAX_RANGE_M)

    inc = 2 * math.pi / 360
    ranges = raycast(g, sx, sy, np.arange(360) * inc, MAX_RANGE_M)
    sgrid = grid()
    scan_pose = (sx, sy, 0.5, 0.0, 0.0, 0.0)

    def ours_scan() -> None:
        sgrid.insert_scan(ranges, 0.0, inc, 0.05, MAX_RANGE_M, scan_pose, no_return_clear_m=5.0)

    d_ours, d_peer, l_ours, l_peer = interleaved(
        [ours_depth, octo_depth, ours_lidar, octo_lidar], repeat=7
    )
    flat = LogOddsGrid(GRID_CELLS, GRID_CELLS, RES_M, *origin)

    def flat_scan() -> None:
        flat.insert_scan(ranges, 0.0, inc, 0.05, MAX_RANGE_M, sx, sy, 0.0, no_return_clear_m=5.0)

    s_ours, s_flat = interleaved([ours_scan, flat_scan], repeat=51)
    # The publish-time projection of the live mapper's default grid (40 x 40 m at 5 cm).
    live = VoxelGrid(800, 800, RES_M, sx - 20.0, sy - 20.0, keep_before_hit_m=0.1)
    live.insert_cloud(lidar, lidar_pose, MAX_RANGE_M, 0.3)
    live.insert_cloud(depth, cam, 4.0, 0.2, forward_only=True)

    def project() -> None:
        occ, _ = live.project()
        live.to_gridmap(occupancy=occ)

    p_ours = measure(project, repeat=21, warmup=2)
    report.heading("Height-aware grid (voxels), 1000 x 1000 x 32, 5 cm")
    report.table(
        ["input", "ours ms median (min–max)", "pyoctomap ms median (min–max)", "vs pyoctomap"],
        [
            [
                f"160 x 120 depth cloud ({len(depth)} points, 1.0 m up, 50° down, 4 m)",
                d_ours.ms(),
                d_peer.ms(),
                ratio(d_ours, d_peer),
            ],
            [
                f"16 x 360 lidar cloud ({len(lidar)} points, 1.45 m up, ±15°, 20 m)",
                l_ours.ms(),
                l_peer.ms(),
                ratio(l_ours, l_peer),
            ],
        ],
    )
    report.table(
        ["operation", "ours ms median (min–max)", "target"],
        [
            [
                "360-beam scan -> voxel grid (0.5 m plane, 20 m)",
                s_ours.ms(),
                f"<= 1 ms: {'met' if s_ours.median <= 1e-3 else 'NOT met'}",
            ],
            [
                "the same scan -> 2-D LogOddsGrid (round-robin with the row above)",
                s_flat.ms(),
                f"voxel / 2-D: {s_ours.median / s_flat.median:.2f}",
            ],
            ["projection + heights, 800 x 800 x 32 (publish)", p_ours.ms(), "a few ms"],
        ],
    )
    report.note(
        "Both sides trace every point's full ray with an exact voxel traversal and update each "
        "voxel once per insertion (hits win); ours keeps only the robot's band [0.05, 1.65) m, "
        f"so rays are clipped to it, in a flat array of {dgrid.nbytes / 2**20:.0f} MiB; "
        "pyoctomap keeps an octree of all of 3-D space. Clouds run round-robin, 7 times each, "
        "into one grid/tree each after a warm-up insertion (steady state: ours skips misses on "
        "voxels already clamped free, which change nothing)."
    )


def _people_section(report: Report) -> None:
    from tests.unit.test_mapper_people import (
        GONE_S,
        RoomRun,
        insert,
        live_mapper,
        room,
        room_walk,
        run_world,
        sensor_messages,
        trail,
    )

    seconds = 16.0
    cases: list[tuple[str, bool, dict[str, float]]] = [
        ("person, rule on (default)", True, {}),
        ("person, rule off (transient_hold_s = 0)", True, {"transient_hold_s": 0.0}),
        ("no person, rule on", False, {}),
    ]
    recorded = {p: list(sensor_messages(room(p), seconds)) for p in (True, False)}
    samples: dict[tuple[str, str], list[float]] = {}
    for _ in range(3):  # the cases in turn, so the machine's load weighs on all alike
        for label, person, settings in cases:
            m = live_mapper((-5.0, -5.0, 40.0, 40.0), **settings)
            for _, messages, _ in recorded[person]:
                for kind, msg in messages:
                    t0 = time.perf_counter()
                    insert(m, kind, msg)
                    samples.setdefault((label, kind), []).append(time.perf_counter() - t0)
    rows = []
    for label, _, _ in cases:
        for kind in ("scan", "cloud", "depth"):
            st = Stats(tuple(samples[label, kind]))
            p99 = float(np.percentile(st.samples, 99)) * 1e3
            rows.append([label, kind, len(st.samples) // 3, st.ms(), f"{p99:.3f}"])
    report.heading("People in view: live mapper insertion, 800 x 800 x 32")
    report.table(
        ["case", "message", "per run", "ms median (min–max)", "ms p99"],
        rows,
    )

    def outlived(run: RoomRun) -> float:
        worst = 0.0
        for t, occ, now in zip(run.times_s, run.occupied, run.covered_now, strict=True):
            m = occ & np.isfinite(run.last_covered_s) & ~now
            if m.any():
                worst = max(worst, float((t - run.last_covered_s[m]).max()))
        return worst

    effect = []
    for robot, walk in (("standing", None), ("walking (`room_walk`)", room_walk)):
        for label, settings in (("rule on", {}), ("rule off", {"transient_hold_s": 0.0})):
            run = run_world(room(True), seconds, (-0.5, -0.5, 9.0, 9.5), walk, **settings)
            effect.append(
                [
                    robot,
                    label,
                    max(n for _, n in trail(run)),
                    f"{outlived(run):.2f}",
                    run.grid.transient_cleared,
                ]
            )
    report.table(
        [
            "robot",
            "map",
            f"most cells occupied {GONE_S} s after the person left",
            "longest an occupied cell outlived the person (s)",
            "columns cleared by the rule",
        ],
        effect,
    )
    report.note(
        f"{seconds:.0f} s of simulated sensor messages (the simulator node's rates, stamped with "
        "simulated time), recorded once and replayed 3 times per case through the mapper "
        "node's handlers (message decoding included), cases in turn. The rule costs a table "
        "look-up per touched column and one pass over the columns holding transient voxels "
        "per insertion. The effect rows run the simulator with the mapper in step "
        "(`test_mapper_people`); a cell counts as left once the person's disc, widened by half "
        "a cell's diagonal and 5 cm of sensor noise, no longer reaches it. A walking robot's "
        "rays have crossed fewer of the person's voxels before the person steps in (unknown "
        "voxels hit are not transient), which is what the rule leaves of its trail."
    )


def run(report: Report) -> None:
    _circles_section(report)
    _sensor_section(report)
    _voxel_section(report)
    _people_section(report)
