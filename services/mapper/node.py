"""The mapper process: publishes the occupancy grid, the cost grid and the circle C-space.

Static mode (`map_file` set): loads the map once and publishes all three, latched, so a planner
that starts late fetches them at once. Live mode (`map_file` empty): integrates the
simulator's scans (keys.SCAN) and clouds (keys.CLOUD) into a log-odds grid and republishes the
three products at most every `publish_period_s` (stack clock), only when something changed.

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
import time
from collections.abc import Sequence
from typing import Literal

import msgspec

from proto import keys
from proto.messages import NO_INFORMATION, Header, LaserScan, PointCloud
from services.mapper.maps import GridMap, InvalidMap, from_message, load_map, to_message
from services.mapper.occupancy import LogOddsGrid, LogOddsParams
from services.mapper.products import (
    SafetySettings,
    build_circles,
    build_costs,
    circle_message,
    cost_message,
)
from services.runtime.config import ConfigError
from services.runtime.node import Node
from services.runtime.service import service_main

log = logging.getLogger("footpath.mapper")


class MapperConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Settings of the mapper (`[mapper]` table)."""

    map_file: str = ""  # static mode when set (.yaml, .map, image, .npy)
    map_resolution_m: float = 0.0  # cell size for images/.npy, or to override (0 = file's)
    occupied_threshold: int = 50
    # Safety layers
    margin_m: float = 0.35
    margin_to_cell_edge: bool = True
    inscribed_radius_m: float = 0.25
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
    use_scan: bool = True
    use_cloud: bool = True
    scan_max_range_m: float = 20.0
    no_return_clear_m: float = 5.0
    cloud_z_min_m: float = 0.1  # obstacle band: above the floor ...
    cloud_z_max_m: float = 1.6  # ... below the robot's top
    cloud_max_range_m: float = 10.0
    cloud_min_range_m: float = 0.3  # nearer points are the robot itself
    publish_period_s: float = 0.5
    # Live mode: on start, take up the last map this robot's mapper published, if the bus
    # still has it (the router keeps it) and it has this grid's extent: a restarted mapper
    # goes on from where the one before it stopped instead of from an empty map.
    restore_from_bus: bool = True
    restore_timeout_s: float = 1.0

    def safety(self, live: bool) -> SafetySettings:
        return SafetySettings(
            occupied_threshold=self.occupied_threshold,
            margin_m=self.margin_m,
            margin_to_cell_edge=self.margin_to_cell_edge,
            inscribed_radius_m=self.inscribed_radius_m,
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
        )


class Mapper:
    """Holds the current grid and publishes its products (runs on the node's loop)."""

    def __init__(self, node: Node, cfg: MapperConfig, live: bool) -> None:
        self.node = node
        self.cfg = cfg
        self.settings = cfg.safety(live)
        self.grid_pub = node.publisher(keys.GRID, latched=True)
        self.cost_pub = node.publisher(keys.COSTMAP, latched=True)
        self.circle_pub = node.publisher(keys.CIRCLES, latched=True)
        self.dirty = False
        self.live: LogOddsGrid | None = None
        self.scans = 0
        self.clouds = 0
        # Stamp of the newest scan or cloud in the live grid: the map's products carry it, so
        # readers know how old the map's content is (a mapper that lags behind its sensors
        # publishes maps that look old, not fresh).
        self.data_stamp_ns = 0

    def publish(self, grid: GridMap, stamp_ns: int = 0) -> None:
        """Publish grid, cost grid and circles computed from `grid`, stamped `stamp_ns`
        (default: the newest sensor data in a live grid, else now)."""
        t0 = time.perf_counter()
        stamp = stamp_ns or self.data_stamp_ns or self.node.clock.now_ns()
        grid_msg = self.grid_pub.put(to_message(grid, Header(stamp_ns=stamp)))
        costs = build_costs(grid, self.settings)
        t1 = time.perf_counter()
        src = grid_msg.header.stamp_ns
        self.cost_pub.put(
            cost_message(grid, costs, self.settings.cost_method, Header(stamp_ns=stamp), src)
        )
        centers, radii = build_circles(grid, self.settings)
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

    def on_scan(self, msg: LaserScan, key: str) -> None:
        assert self.live is not None
        c = self.cfg
        s = self.live.insert_scan(
            msg.ranges.to_numpy((None,)),
            msg.angle_min_rad,
            msg.angle_increment_rad,
            msg.range_min_m,
            msg.range_max_m,
            msg.sensor_pose.x,
            msg.sensor_pose.y,
            msg.sensor_pose.yaw,
            max_range_m=c.scan_max_range_m,
            no_return_clear_m=c.no_return_clear_m,
        )
        self.scans += 1
        self.dirty = True
        self.data_stamp_ns = max(self.data_stamp_ns, msg.header.stamp_ns)
        v = self.node.values
        v["scans"] = float(self.scans)
        v["scan_invalid"] = v.get("scan_invalid", 0.0) + s.invalid
        v["scan_no_return"] = v.get("scan_no_return", 0.0) + s.no_return

    def on_cloud(self, msg: PointCloud, key: str) -> None:
        assert self.live is not None
        c = self.cfg
        p = msg.sensor_pose
        s = self.live.insert_cloud(
            msg.points.to_numpy((None, 3)),
            (p.x, p.y, p.z, p.roll, p.pitch, p.yaw),
            c.cloud_z_min_m,
            c.cloud_z_max_m,
            max_range_m=c.cloud_max_range_m,
            min_range_m=c.cloud_min_range_m,
        )
        self.clouds += 1
        self.dirty = True
        self.data_stamp_ns = max(self.data_stamp_ns, msg.header.stamp_ns)
        v = self.node.values
        v["clouds"] = float(self.clouds)
        v["cloud_invalid"] = v.get("cloud_invalid", 0.0) + s.invalid
        v["cloud_outside_band"] = v.get("cloud_outside_band", 0.0) + s.outside_band

    def on_timer(self, now_ns: int) -> None:
        if self.dirty and self.live is not None:
            self.dirty = False
            self.publish(self.live.to_gridmap(source="live"))


def restore_live_map(node: Node, grid: LogOddsGrid, timeout_s: float) -> int:
    """Seed `grid` from the latest `OccupancyGrid` on the bus; returns that map's stamp (ns),
    0 when nothing was restored (then the first publish is stamped now)."""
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
    n = grid.restore(prev.occupancy)
    node.values["restored_cells"] = float(n)
    log.info("restored the last published map from the bus: %d observed cells", n)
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
        mapper.publish(grid)
        return
    try:
        mapper.live = LogOddsGrid(
            round(cfg.width_m / cfg.resolution_m),
            round(cfg.height_m / cfg.resolution_m),
            cfg.resolution_m,
            cfg.origin_x,
            cfg.origin_y,
            LogOddsParams(p_hit=cfg.p_hit, p_miss=cfg.p_miss, p_min=cfg.p_min, p_max=cfg.p_max),
            keep_before_hit_m=cfg.keep_before_hit_m,
        )
    except ValueError as exc:
        raise ConfigError(f"mapper live grid: {exc}") from None
    restored_stamp_ns = 0
    if cfg.restore_from_bus:
        restored_stamp_ns = restore_live_map(node, mapper.live, cfg.restore_timeout_s)
    if cfg.use_scan:
        node.subscribe(keys.SCAN, mapper.on_scan, mode="queue", depth=50)
    if cfg.use_cloud:
        node.subscribe(keys.CLOUD, mapper.on_cloud, mode="queue", depth=10)
    node.every(cfg.publish_period_s, mapper.on_timer)
    # An empty (all unknown) or restored map at once, so late planners see the live grid's
    # extent; a restored one keeps its stamp, as its content is that old.
    mapper.publish(mapper.live.to_gridmap(source="live"), restored_stamp_ns)


def main(argv: Sequence[str] | None = None) -> int:
    return service_main("mapper", MapperConfig, setup, argv, description=__doc__)
