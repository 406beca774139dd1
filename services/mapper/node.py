"""The mapper process: publishes the occupancy grid, the cost grid and the circle C-space.

Static mode (`map_file` set): loads the map once and publishes all three, latched, so a planner
that starts late fetches them at once. Live mode (`map_file` empty): integrates the
simulator's 2-D scans (keys.SCAN), 3-D lidar clouds (keys.CLOUD) and depth-camera clouds
(keys.DEPTH) into a height-aware voxel grid (`voxels.VoxelGrid`: a beam clears only the voxels
it passes through, so the 2-D scan no longer erases what lies below its plane) and republishes
the three products, which are built from the grid's 2-D projection, at most every
`publish_period_s` (stack clock), only when something changed. Each message is inserted with
its header's stamp, the clock of the grid's rule for moving obstacles (people walking through
leave no trail: `transient_*` settings, see voxels.py).

Every grid publish also publishes the height grid (keys.HEIGHT, latched): per cell the top of
the highest occupied voxel, 0 where none. A static map file has no heights, so in static mode
every occupied cell gets the band's top (an obstacle of unknown height is never one to step
over) and every other cell 0.

Bad sensor data never stops the mapper and never reaches the map: non-finite, absurd (beyond
`absurd_range_m`, or behind the depth camera), too near and malformed points, empty clouds and
unusable sensor poses are counted in the diagnostics' values (`<source>_<kind>`, source one of
scan, cloud, depth) and logged once per source and kind.

Live mode plans through unknown space optimistically: unknown cells travel as -1 in the grid
and cost `live_unknown_cost` (default 0, free) in the cost grid, while the inflation of known
obstacles still spreads into them; circles are built from known obstacles only and never
reach into unknown space. In static mode unknown space is not plannable (cost 255), so cover
circles may grow into it (`static_circles_into_unknown`), which takes fewer circles.

    python -m services.mapper --set map_file='"../shared/data/rosmaps/levine/map.yaml"'
    python -m services.mapper            # live mode
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from typing import Literal

import msgspec
import numpy as np

from proto import keys
from proto.messages import (
    NO_INFORMATION,
    Header,
    HeightGrid,
    LaserScan,
    PointCloud,
    Pose2D,
)
from proto.robot import RobotSpec
from services.mapper import voxels
from services.mapper.costs import straddle_depth_m
from services.mapper.maps import GridMap, InvalidMap, from_message, load_map, to_message
from services.mapper.occupancy import LogOddsParams
from services.mapper.products import (
    SafetySettings,
    build_circles,
    build_costs,
    circle_message,
    cost_message,
)
from services.mapper.voxels import VoxelGrid, VoxelStats
from services.runtime.config import ConfigError
from services.runtime.node import Node
from services.runtime.service import service_main

log = logging.getLogger("footpath.mapper")


class MapperConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Settings of the mapper (`[mapper]` table)."""

    map_file: str = ""  # static mode when set (.yaml, .map, image, .npy)
    map_resolution_m: float = 0.0  # cell size for images/.npy, or to override (0 = file's)
    occupied_threshold: int = 50
    # Safety layers: the strict margin and the inscribed radius are the robot's safety margin
    # and footprint (the `[robot]` table)
    robot: RobotSpec = msgspec.field(default_factory=RobotSpec)
    margin_to_cell_edge: bool = True
    inflation_radius_m: float = 0.8
    cost_scaling_factor: float = 5.0
    cost_method: Literal["inflation", "layers"] = "inflation"
    layer_costs: tuple[int, ...] = ()
    lenient_layers: tuple[int, ...] = (128, 64)
    static_unknown_cost: int = NO_INFORMATION
    live_unknown_cost: int = 0
    # Circles
    circle_method: Literal["cover", "thesis"] = "cover"
    r_th_m: float = 0.0  # 0 = one cell
    r0_m: float = 0.0  # 0 = one cell
    cover_slack_m: float = -1.0  # < 0: the default 0.2 cell
    max_circles: int = 0
    static_circles_into_unknown: bool = True  # static maps: cover circles may fill unknown
    # Live grid
    resolution_m: float = 0.05
    width_m: float = 40.0
    height_m: float = 40.0
    origin_x: float = -5.0  # the live grid spans [-5, 35] m: every sim world fits
    origin_y: float = -5.0
    p_hit: float = 0.7
    p_miss: float = 0.45
    p_min: float = 0.12
    p_max: float = 0.97
    keep_before_hit_m: float = 0.1
    # Height band of the voxel grid (m above the floor): floor + epsilon up to the robot's top.
    # The band starts above the depth noise of floor returns, so the floor is never an
    # obstacle; heights are voxel tops, so a voxel boundary at the step-over height (0.05 +
    # 0.05 = 0.10 m) tells what a walker on footstep plans may step over from what it may not.
    band_min_m: float = 0.05
    band_max_m: float = 0.0  # 0: the robot's height and one voxel more, in whole voxels
    voxel_m: float = 0.05  # voxel height
    graze_tol_m: float = 0.03  # rays this far over a top voxel's recorded surface spare it
    min_observed_voxels: int = 1  # fewer observed voxels (and no obstacle): column unknown
    # Moving obstacles (voxels.py, "Moving obstacles"): a voxel observed free (p <=
    # transient_free_p) and then hit is transient; it is cleared once no hit has confirmed it
    # for transient_hold_s (sensor stamps), unless hit for transient_confirm_s without such a
    # gap (then static). transient_hold_s = 0 turns the rule off.
    transient_hold_s: float = 1.0
    transient_confirm_s: float = 10.0
    transient_free_p: float = 0.45
    use_scan: bool = True
    use_cloud: bool = True
    use_depth: bool = True
    scan_max_range_m: float = 20.0
    no_return_clear_m: float = 5.0
    cloud_max_range_m: float = 10.0
    cloud_min_range_m: float = 0.3  # nearer points are the robot itself
    depth_max_range_m: float = 4.0  # the depth camera's useful range
    depth_min_range_m: float = 0.2
    absurd_range_m: float = 1000.0  # points farther than this are sensor garbage, not free rays
    publish_period_s: float = 0.5
    # Live mode: on start, take up the last map this robot's mapper published, if the bus
    # still has it (the router keeps it) and it has this grid's extent: a restarted mapper
    # goes on from where the one before it stopped instead of from an empty map.
    restore_from_bus: bool = True
    restore_timeout_s: float = 1.0

    def live_grid(self) -> VoxelGrid:
        """The empty live voxel grid these settings describe (raises ValueError if they
        cannot make one)."""
        return VoxelGrid(
            round(self.width_m / self.resolution_m),
            round(self.height_m / self.resolution_m),
            self.resolution_m,
            self.origin_x,
            self.origin_y,
            band_min_m=self.band_min_m,
            band_max_m=self.band_top_m(),
            voxel_m=self.voxel_m,
            params=LogOddsParams(
                p_hit=self.p_hit, p_miss=self.p_miss, p_min=self.p_min, p_max=self.p_max
            ),
            keep_before_hit_m=self.keep_before_hit_m,
            graze_tol_m=self.graze_tol_m,
            occupied_threshold=self.occupied_threshold,
            min_observed_voxels=self.min_observed_voxels,
            transient_hold_s=self.transient_hold_s,
            transient_confirm_s=self.transient_confirm_s,
            transient_free_p=self.transient_free_p,
        )

    def band_top_m(self) -> float:
        """Top of the voxel band (m): `band_max_m`, or, when 0, the robot's height and one voxel
        more (anything its body could touch), rounded up to whole voxels above `band_min_m`."""
        if self.band_max_m > 0.0:
            return self.band_max_m
        n = math.ceil((self.robot.height_m + self.voxel_m - self.band_min_m) / self.voxel_m - 1e-9)
        return round(self.band_min_m + n * self.voxel_m, 9)

    def safety(self, live: bool) -> SafetySettings:
        return SafetySettings(
            occupied_threshold=self.occupied_threshold,
            margin_m=self.robot.safety_margin_m,
            margin_to_cell_edge=self.margin_to_cell_edge,
            inscribed_radius_m=self.robot.footprint_radius_m,
            inflation_radius_m=self.inflation_radius_m,
            cost_scaling_factor=self.cost_scaling_factor,
            cost_method=self.cost_method,
            layer_costs=self.layer_costs,
            lenient_layers=self.lenient_layers,
            unknown_cost=self.live_unknown_cost if live else self.static_unknown_cost,
            circle_method=self.circle_method,
            r_th_m=self.r_th_m or None,
            r0_m=self.r0_m or None,
            cover_slack_m=self.cover_slack_m,
            max_circles=self.max_circles,
            circles_into_unknown=self.static_circles_into_unknown and not live,
            step_over_height_m=(
                self.robot.stepping.step_over_height_m
                if self.robot.command_interface == "footsteps"
                else 0.0
            ),
            step_over_depth_m=straddle_depth_m(self.robot),
        )


class Mapper:
    """Holds the current grid and publishes its products (runs on the node's loop)."""

    def __init__(self, node: Node, cfg: MapperConfig, live: bool) -> None:
        self.node = node
        self.cfg = cfg
        self.settings = cfg.safety(live)
        self.grid_pub = node.publisher(keys.GRID)
        self.cost_pub = node.publisher(keys.COSTMAP)
        self.circle_pub = node.publisher(keys.CIRCLES)
        self.height_pub = node.publisher(keys.HEIGHT)
        self.dirty = False
        self.live: VoxelGrid | None = None
        self.inserted = {"scan": 0, "cloud": 0, "depth": 0}
        self._logged: set[tuple[str, str]] = set()  # (source, kind) already logged
        # Stamp of the newest scan or cloud in the live grid: the map's products carry it, so
        # readers know how old the map's content is (a mapper that lags behind its sensors
        # publishes maps that look old, not fresh).
        self.data_stamp_ns = 0

    def publish(self, grid: GridMap, heights: np.ndarray, stamp_ns: int = 0) -> None:
        """Publish grid, height grid, cost grid and circles computed from `grid` (and its
        heights, m; sent as centimetres), stamped `stamp_ns` (default: the newest sensor data
        in a live grid, else now)."""
        t0 = time.perf_counter()
        stamp = stamp_ns or self.data_stamp_ns or self.node.clock.now_ns()
        grid_msg = self.grid_pub.put(to_message(grid, Header(stamp_ns=stamp)))
        src = grid_msg.header.stamp_ns
        c = self.cfg
        self.height_pub.put(
            HeightGrid(
                header=Header(stamp_ns=stamp),
                resolution_m=grid.resolution_m,
                origin=Pose2D(x=grid.origin_x, y=grid.origin_y, yaw=grid.origin_yaw),
                data=HeightGrid.encode_heights(heights),
                band_min_m=c.band_min_m,
                band_max_m=c.band_top_m(),
                voxel_m=c.voxel_m,
                source_stamp_ns=src,
            )
        )
        costs = build_costs(grid, self.settings, heights)
        t1 = time.perf_counter()
        self.cost_pub.put(
            cost_message(grid, costs, self.settings.cost_method, Header(stamp_ns=stamp), src)
        )
        centers, radii = build_circles(grid, self.settings, heights_m=heights)
        t2 = time.perf_counter()
        self.circle_pub.put(
            circle_message(
                grid,
                centers,
                radii,
                self.settings.circle_method,
                self.settings.margin_m,
                Header(stamp_ns=stamp),
                src,
            )
        )
        v = self.node.values
        v["circles"] = float(len(radii))
        v["costs_ms"] = (t1 - t0) * 1e3
        v["circles_ms"] = (t2 - t1) * 1e3
        v["publish_ms"] = (time.perf_counter() - t0) * 1e3
        v["occupied_cells"] = float(grid.occupied(self.settings.occupied_threshold).sum())

    # -- live mode -------------------------------------------------------------------------

    def _bad(self, source: str, kind: str, n: float, detail: str = "") -> None:
        """Count `n` bad readings of one kind; log the first time a source shows it."""
        key = f"{source}_{kind}"
        v = self.node.values
        v[key] = v.get(key, 0.0) + n
        if (source, kind) not in self._logged:
            self._logged.add((source, kind))
            log.warning("%s: %s (counted in %s, logged once)%s", source, kind, key, detail)

    def _account(self, source: str, s: VoxelStats, stamp_ns: int) -> None:
        if s.pose_rejected:
            self._bad(source, "pose_rejected", 1, ": sensor pose not finite or off the map")
            return
        for kind in ("invalid", "absurd", "too_near", "outside_grid"):
            n = getattr(s, kind)
            if n:
                self._bad(source, kind, n)
        v = self.node.values
        for kind in ("no_return", "outside_band"):
            v[f"{source}_{kind}"] = v.get(f"{source}_{kind}", 0.0) + getattr(s, kind)
        self.inserted[source] += 1
        v[f"{source}s"] = float(self.inserted[source])
        if s.rays:
            self.dirty = True
        self.data_stamp_ns = max(self.data_stamp_ns, stamp_ns)

    def on_scan(self, msg: LaserScan, key: str) -> None:
        assert self.live is not None
        c = self.cfg
        if math.prod(msg.ranges.shape) == 0:
            self._bad("scan", "empty", 1)
            return
        try:
            ranges = msg.ranges.to_numpy((None,))
        except ValueError as exc:
            self._bad("scan", "malformed", 1, f": {exc}")
            return
        p = msg.sensor_pose
        s = self.live.insert_scan(
            ranges,
            msg.angle_min_rad,
            msg.angle_increment_rad,
            msg.range_min_m,
            msg.range_max_m,
            (p.x, p.y, p.z, p.roll, p.pitch, p.yaw),
            max_range_m=c.scan_max_range_m,
            no_return_clear_m=c.no_return_clear_m,
            stamp_ns=msg.header.stamp_ns,
        )
        self._account("scan", s, msg.header.stamp_ns)

    def _insert_cloud(
        self, source: str, msg: PointCloud, max_m: float, min_m: float, forward: bool
    ) -> None:
        assert self.live is not None
        if math.prod(msg.points.shape) == 0:
            self._bad(source, "empty", 1)
            return
        try:
            pts = msg.points.to_numpy((None, 3))
        except ValueError as exc:
            self._bad(source, "malformed", 1, f": {exc}")
            return
        p = msg.sensor_pose
        s = self.live.insert_cloud(
            pts,
            (p.x, p.y, p.z, p.roll, p.pitch, p.yaw),
            max_range_m=max_m,
            min_range_m=min_m,
            absurd_range_m=max(self.cfg.absurd_range_m, max_m),
            forward_only=forward,
            stamp_ns=msg.header.stamp_ns,
        )
        self._account(source, s, msg.header.stamp_ns)

    def on_cloud(self, msg: PointCloud, key: str) -> None:
        c = self.cfg
        self._insert_cloud("cloud", msg, c.cloud_max_range_m, c.cloud_min_range_m, False)

    def on_depth(self, msg: PointCloud, key: str) -> None:
        c = self.cfg
        self._insert_cloud("depth", msg, c.depth_max_range_m, c.depth_min_range_m, True)

    def on_timer(self, now_ns: int) -> None:
        if self.dirty and self.live is not None:
            self.dirty = False
            t0 = time.perf_counter()
            occ, heights = self.live.project()
            grid = self.live.to_gridmap(source="live", occupancy=occ)
            self.node.values["project_ms"] = (time.perf_counter() - t0) * 1e3
            self.publish(grid, heights)


def _restored_heights(
    node: Node, grid: VoxelGrid, stamp_ns: int, timeout_s: float
) -> np.ndarray | None:
    """The height grid published with the map of stamp `stamp_ns`, if the bus has it and it
    fits this grid (extent, band and voxels); None otherwise."""
    try:
        msg = node.fetch(keys.HEIGHT, timeout_s=timeout_s)
    except Exception as exc:  # no router, session closing: restore without heights
        log.warning("no height grid to restore: %s", exc)
        return None
    if msg is None:
        return None
    fits = (
        msg.source_stamp_ns == stamp_ns
        and msg.data.shape == (grid.height, grid.width)
        and abs(msg.band_min_m - grid.band_min_m) < 1e-6
        and abs(msg.band_max_m - grid.band_max_m) < 1e-6
        and abs(msg.voxel_m - grid.voxel_m) < 1e-6
    )
    if not fits:
        log.info("the height grid on the bus does not belong to that map: obstacles fill the band")
        return None
    try:
        return msg.heights_m()
    except ValueError as exc:
        log.warning("not restoring the height grid on the bus: %s", exc)
        return None


def restore_live_map(node: Node, grid: VoxelGrid, timeout_s: float) -> int:
    """Seed `grid` from the latest `OccupancyGrid` (and the `HeightGrid` published with it) on
    the bus; returns that map's stamp (ns), 0 when nothing was restored (then the first
    publish is stamped now). Obstacle columns come back up to their published height (the
    whole band without one), free ones as weakly free (`VoxelGrid.restore`)."""
    try:
        msg = node.fetch(keys.GRID, timeout_s=timeout_s)
    except Exception as exc:  # no router, session closing: start from an empty map
        log.warning("no map to restore: %s", exc)
        return 0
    if msg is None:
        return 0
    try:
        prev = from_message(msg)
    except InvalidMap as exc:
        log.warning("not restoring the map on the bus: %s", exc)
        return 0
    same = (
        prev.occupancy.shape == (grid.height, grid.width)
        and abs(prev.resolution_m - grid.resolution_m) < 1e-9
        and abs(prev.origin_x - grid.origin_x) < 1e-6
        and abs(prev.origin_y - grid.origin_y) < 1e-6
        and prev.origin_yaw == 0.0
    )
    if not same:
        log.info("the map on the bus has another extent than this live grid: not restored")
        return 0
    heights = _restored_heights(node, grid, msg.header.stamp_ns, timeout_s)
    n = grid.restore(prev.occupancy, heights)
    node.values["restored_cells"] = float(n)
    log.info(
        "restored the last published map from the bus: %d observed cells, %s",
        n,
        "with its heights" if heights is not None else "obstacles filling the band",
    )
    return msg.header.stamp_ns


def setup(node: Node, cfg: MapperConfig) -> None:
    """Wire the mapper: static map published once, or live integration with a publish timer."""
    live = not cfg.map_file
    mapper = Mapper(node, cfg, live)
    if not live:
        try:
            grid = load_map(cfg.map_file, cfg.map_resolution_m or None)
        except InvalidMap as exc:
            raise ConfigError(f"map_file: {exc}") from None
        log.info(
            "static map %s: %dx%d cells of %.3f m",
            cfg.map_file,
            grid.width,
            grid.height,
            grid.resolution_m,
        )
        occupied = grid.occupied(cfg.occupied_threshold)
        mapper.publish(grid, np.where(occupied, cfg.band_top_m(), 0.0).astype(np.float32))
        return
    try:
        mapper.live = cfg.live_grid()
    except ValueError as exc:
        raise ConfigError(f"mapper live grid: {exc}") from None
    # Kernels load (or, on a fresh checkout, compile) now rather than on the first scan.
    voxels.warm_up()
    restored_stamp_ns = 0
    if cfg.restore_from_bus:
        restored_stamp_ns = restore_live_map(node, mapper.live, cfg.restore_timeout_s)
    if cfg.use_scan:
        node.subscribe(keys.SCAN, mapper.on_scan, mode="queue", depth=50)
    if cfg.use_cloud:
        node.subscribe(keys.CLOUD, mapper.on_cloud, mode="queue", depth=10)
    if cfg.use_depth:
        node.subscribe(keys.DEPTH, mapper.on_depth, mode="queue", depth=10)
    node.every(cfg.publish_period_s, mapper.on_timer)
    # An empty (all unknown) or restored map at once, so late planners see the live grid's
    # extent; a restored one keeps its stamp, as its content is that old.
    occ, heights = mapper.live.project()
    mapper.publish(mapper.live.to_gridmap(source="live", occupancy=occ), heights, restored_stamp_ns)


def main(argv: Sequence[str] | None = None) -> int:
    return service_main("mapper", MapperConfig, setup, argv, description=__doc__)
