"""Footpath messages -> Rerun archetypes, logged on an explicit `RecordingStream` for one robot.

This is the one mapping shared by the live bridge (`services.viz.node`) and the MCAP converter
(`services.viz.convert`): given a key and its decoded message, `RerunMapper.log` sets the
timelines and logs the archetypes below. It does no I/O of its own beyond the stream it is given.

Entity paths (robot `digit`):

    /digit/map                      AnnotationContext (static): the cost/safety-layer classes
    /digit/legend                   TextDocument (static): what each colour in the map means
    /digit/map/occupancy            Image (L8) + Transform3D: occupancy grid in world metres
    /digit/map/costmap              SegmentationImage (class id = Nav2 cost) + Transform3D
    /digit/map/circles              Points2D (filled disks of the obstacle radii)
    /digit/map/circles_margin       Ellipses2D (radius + safety margin: the strict-safety edge)
    /digit/plan/path                LineStrips2D of the planned path
    /digit/plan/waypoints           Points2D of its waypoints
    /digit/plan/footsteps           LineStrips2D: the soles planned along the path (thin, left
                                    blue, right orange), beside the executed ones
    /digit/goal                     Points2D + Ellipses2D (position tolerance)
    /digit/robot/pose               Points2D + Arrows2D (heading)
    /digit/robot/footprint          Ellipses2D (body collision radius)
    /digit/robot/trajectory         LineStrips2D, one short segment per `trajectory_step_m`
                                    travelled; the blueprint shows every segment up to the cursor
    /digit/robot/footsteps          LineStrips2D: each sole's outline at touchdown (stepping
                                    walker; left blue, right orange), every one up to the cursor
    /digit/robot/capture            Points2D: the capture point and where a stop would end
    /digit/robot/swing              LineStrips2D: the swing sole's outline now, labelled with
                                    its height (cleared while both feet are down)
    /digit/lidar/points             Points2D of the latest scan's hits, map frame
    /digit/people                   Ellipses2D + Arrows2D: the world's people (simulator ground
                                    truth), named, and where each is walking
    /digit/metrics/{vx,vy,wz}/{commanded,measured}   Scalars (the thesis's Figure 4.6)
    /digit/metrics/cross_track_m, heading_error_rad   Scalars (one panel)
    /digit/metrics/distance_to_goal_m                  Scalars (its own panel: metres, not cm)
    /digit/events                   TextLog: goals, plan results, controller state changes

Map view frame. Rerun's 2D views draw their second axis downwards (image convention). Every
spatial entity is therefore logged in *view metres* `(u, v) = (x, -y)`: the same scale as the map
frame, east to the right and north up on the screen. Grids are placed in that frame by a
`Transform3D` on their entity (translation, rotation about z, uniform scale = resolution; no
mirroring), after flipping their rows so that image row 0 is the grid's top row (highest y).
`grid_transform` documents the algebra; `to_view`/`from_view` convert points.

Timelines: `sim_time` (a duration since the simulation started) = the message's
`header.stamp_ns` when it is a simulated time; a stamp on the wall clock (ns since the epoch:
a stack run without the simulator, or a service's first messages before the simulator's clock
reached it, or a static map served before the simulation started) goes on `wall_time` (a
timestamp) and on `sim_time` at the newest simulated stamp seen so far (0 before any), decided
message by message, so a few wall-stamped rows never turn the simulated timeline into dates,
and a map stamped before the simulation shows from its start. `step` (sequence) = the index
of the message in the mapper's input order, so a converted recording and the live bridge
number samples the same way. The blueprint opens on `sim_time` with every time series and the
walked trajectory shown over the whole mission.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import rerun as rr
import rerun.blueprint as rrb
import rerun.blueprint.archetypes as rrba
import rerun.blueprint.encodings as rrbe

from proto import keys
from proto.messages import (
    INSCRIBED_INFLATED_OBSTACLE,
    LETHAL_OBSTACLE,
    MAX_GRADED_COST,
    NO_INFORMATION,
    CircleSet,
    ContactEvent,
    ControllerStatus,
    CostGrid,
    Footstep,
    FootstepPlan,
    LaserScan,
    Message,
    OccupancyGrid,
    Odometry,
    Path,
    PeopleState,
    Pose2D,
    PositionGoal,
    VelocityCommand,
    WalkerState,
)
from proto.robot import DIGIT
from services.viz import events
from sim.world import sole_outline

F64 = npt.NDArray[np.float64]
_TEXT_LEVEL = {
    "info": rr.TextLogLevel.INFO,
    "warn": rr.TextLogLevel.WARN,
    "error": rr.TextLogLevel.ERROR,
}

SIM_TIME = "sim_time"
WALL_TIME = "wall_time"
WALL_CLOCK_MIN_NS = 10**17  # stamps from 1973 on are wall-clock times, not simulated durations
STEP = "step"

# Draw order in the map view: grids underneath, then obstacles, plan, robot on top.
_ORDER_OCCUPANCY = -30.0
_ORDER_COSTMAP = -20.0

# Colours (RGB or RGBA). The safety-layer palette follows the thesis's Figure 4.4: obstacles
# red, first safety layer purple, further layers cyan then yellow as their cost decreases.
RED = (220, 30, 30)
PURPLE = (150, 60, 200)
CYAN = (0, 200, 220)
YELLOW = (240, 220, 40)
PATH_GREEN = (20, 170, 60)
ROBOT_BLUE = (30, 110, 230)
GOAL_ORANGE = (255, 140, 0)
LIDAR_MAGENTA = (230, 40, 160)
PERSON_PURPLE = (120, 60, 200)
COMMANDED = (240, 120, 20)
MEASURED = (30, 110, 230)


class MappingError(ValueError):
    """A message cannot be drawn (for instance a grid whose data is not 2-D)."""


# --------------------------------------------------------------------------- entity paths
@dataclass(frozen=True)
class EntityPaths:
    """Every entity path the mapper logs for one robot."""

    robot: str

    @property
    def root(self) -> str:
        return f"/{self.robot}"

    @property
    def map(self) -> str:
        return f"{self.root}/map"

    @property
    def legend(self) -> str:
        return f"{self.root}/legend"

    @property
    def occupancy(self) -> str:
        return f"{self.root}/map/occupancy"

    @property
    def costmap(self) -> str:
        return f"{self.root}/map/costmap"

    @property
    def circles(self) -> str:
        return f"{self.root}/map/circles"

    @property
    def circles_margin(self) -> str:
        return f"{self.root}/map/circles_margin"

    @property
    def plan(self) -> str:
        return f"{self.root}/plan"

    @property
    def path(self) -> str:
        return f"{self.root}/plan/path"

    @property
    def waypoints(self) -> str:
        return f"{self.root}/plan/waypoints"

    @property
    def planned_footsteps(self) -> str:
        return f"{self.root}/plan/footsteps"

    @property
    def goal(self) -> str:
        return f"{self.root}/goal"

    @property
    def robot_root(self) -> str:
        return f"{self.root}/robot"

    @property
    def pose(self) -> str:
        return f"{self.root}/robot/pose"

    @property
    def footprint(self) -> str:
        return f"{self.root}/robot/footprint"

    @property
    def trajectory(self) -> str:
        return f"{self.root}/robot/trajectory"

    @property
    def contacts(self) -> str:
        return f"{self.root}/robot/contacts"

    @property
    def footsteps(self) -> str:
        return f"{self.root}/robot/footsteps"

    @property
    def capture(self) -> str:
        return f"{self.root}/robot/capture"

    @property
    def swing(self) -> str:
        return f"{self.root}/robot/swing"

    @property
    def lidar(self) -> str:
        return f"{self.root}/lidar/points"

    @property
    def people(self) -> str:
        return f"{self.root}/people"

    @property
    def metrics(self) -> str:
        return f"{self.root}/metrics"

    def velocity(self, axis: str, which: str) -> str:
        """`axis` in vx/vy/wz, `which` in commanded/measured."""
        return f"{self.root}/metrics/{axis}/{which}"

    def error(self, name: str) -> str:
        return f"{self.root}/metrics/{name}"

    @property
    def events(self) -> str:
        return f"{self.root}/events"


VELOCITY_AXES: tuple[str, ...] = ("vx", "vy", "wz")
SOLE_COLORS: dict[str, tuple[int, int, int]] = {"left": (60, 120, 230), "right": (240, 140, 40)}
TRACKING_SERIES: tuple[str, ...] = ("cross_track_m", "heading_error_rad")
ERROR_SERIES: tuple[str, ...] = (*TRACKING_SERIES, "distance_to_goal_m")
_VELOCITY_UNITS = {"vx": "m/s", "vy": "m/s", "wz": "rad/s"}
# Fixed y ranges of the time-series panels, a little beyond the controller gate's default
# limits (0.8 m/s forward, 0.3 m/s back and sideways, 0.8 rad/s), so a robot at rest shows a
# flat line instead of noise auto-scaled to fill the panel.
_VELOCITY_RANGE = {"vx": (-0.4, 1.0), "vy": (-0.4, 0.4), "wz": (-1.0, 1.0)}
_TRACKING_RANGE = (-0.5, 0.5)  # m and rad


# --------------------------------------------------------------------------- geometry
def to_view(xy: npt.ArrayLike) -> F64:
    """Map-frame points (N, 2) in metres -> map-view coordinates (u, v) = (x, -y)."""
    a = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    out = a.copy()
    out[:, 1] *= -1.0
    return out


def _closed_sole(x: float, y: float, yaw: float, length_m: float, width_m: float) -> F64:
    """A sole's outline in the view frame, its four corners closed into a loop."""
    corners = sole_outline(x, y, yaw, length_m, width_m)[::2]
    return to_view(np.vstack((corners, corners[:1])))


def from_view(uv: npt.ArrayLike) -> F64:
    """Inverse of `to_view` (the flip is its own inverse)."""
    return to_view(uv)


@dataclass(frozen=True)
class GridPlacement:
    """Where an image of a grid goes in the map view: view = T + R(angle) · (scale · pixel)."""

    translation: tuple[float, float]  # view metres of the image's top-left corner
    angle_rad: float  # rotation about the view's z axis
    scale: float  # view metres per pixel (the grid resolution)

    def pixel_to_view(self, px: npt.ArrayLike) -> F64:
        """Image pixel coordinates (column, row from the top; N, 2) -> view metres."""
        p = np.asarray(px, dtype=np.float64).reshape(-1, 2) * self.scale
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        rot = np.array([[c, -s], [s, c]])
        return p @ rot.T + np.asarray(self.translation)

    def transform(self) -> rr.Transform3D:
        return rr.Transform3D(
            translation=[self.translation[0], self.translation[1], 0.0],
            rotation=rr.RotationAxisAngle(axis=[0.0, 0.0, 1.0], radians=self.angle_rad),
            scale=self.scale,
        )


def grid_placement(origin: Pose2D, resolution_m: float, height: int) -> GridPlacement:
    """Placement of a grid image whose rows were flipped so image row 0 is the grid's top row.

    A cell corner at grid indices (c, r) (r counted from the bottom) lies at map point
    `o + R(yaw)·res·(c, r)`. The image pixel (c, r') with r' = height - r maps to view point
    `F·(o + R(yaw)·res·(c, height - r'))` with F = diag(1, -1). Since F·R(yaw)·F = R(-yaw), this is
    `res·R(-yaw)·(c, r') + F·(o + R(yaw)·(0, res·height))`: a rotation by -yaw, a uniform scale
    and a translation, i.e. a proper (non-mirroring) transform.
    """
    c, s = math.cos(origin.yaw), math.sin(origin.yaw)
    top_left_x = origin.x - s * resolution_m * height
    top_left_y = origin.y + c * resolution_m * height
    return GridPlacement((top_left_x, -top_left_y), -origin.yaw, resolution_m)


_OCC_LUT = np.full(256, 160, dtype=np.uint8)  # index = value as uint8; -1 -> 255 -> unknown grey
_OCC_LUT[:101] = np.round(255.0 - np.arange(101) * 2.55).astype(np.uint8)


def occupancy_image(data: npt.NDArray[np.int8]) -> npt.NDArray[np.uint8]:
    """Occupancy (-1 unknown, 0..100) -> grey L8 image, rows flipped (row 0 = top).

    Free is white, occupied black (map_server's trinary look); unknown is mid grey.
    """
    if data.ndim != 2:
        raise MappingError(f"occupancy data must be 2-D, got shape {data.shape}")
    # OpenCV's LUT and flip rather than numpy fancy indexing: faster on large grids
    # (BENCHMARKS.md, the viz table).
    return np.asarray(cv2.flip(cv2.LUT(np.ascontiguousarray(data).view(np.uint8), _OCC_LUT), 0))


def cost_classes() -> rr.AnnotationContext:
    """The legend of the cost grid's class ids (= Nav2 cost values) and safety layers."""
    infos: list[rr.AnnotationInfo] = [rr.AnnotationInfo(id=0, label="free", color=(0, 0, 0, 0))]
    for cost in range(1, MAX_GRADED_COST + 1):
        # Graded costs fade from cyan (just outside the first layer) to yellow (far away),
        # the colours of the thesis's second and third safety layers.
        t = cost / MAX_GRADED_COST
        rgb = tuple(round(YELLOW[i] + t * (CYAN[i] - YELLOW[i])) for i in range(3))
        infos.append(
            rr.AnnotationInfo(id=cost, label=f"graded safety layer, cost {cost}", color=(*rgb, 150))
        )
    infos.append(
        rr.AnnotationInfo(
            id=INSCRIBED_INFLATED_OBSTACLE,
            label="first safety layer (inscribed, lethal to the CoM)",
            color=(*PURPLE, 200),
        )
    )
    infos.append(rr.AnnotationInfo(id=LETHAL_OBSTACLE, label="obstacle", color=(*RED, 230)))
    infos.append(rr.AnnotationInfo(id=NO_INFORMATION, label="unknown", color=(128, 128, 128, 90)))
    return rr.AnnotationContext(infos)


def scan_points(scan: LaserScan) -> F64:
    """The map-frame (N, 2) hits of a planar scan (invalid and max-range beams dropped).

    The sensor's roll and pitch are ignored: the scan is treated as horizontal.
    """
    ranges = scan.ranges.to_numpy((None,)).astype(np.float64)
    n = ranges.shape[0]
    angles = scan.sensor_pose.yaw + scan.angle_min_rad + scan.angle_increment_rad * np.arange(n)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(ranges) & (ranges >= scan.range_min_m) & (ranges < scan.range_max_m)
    r, a = ranges[ok], angles[ok]
    pts = np.empty((r.shape[0], 2))
    pts[:, 0] = scan.sensor_pose.x + r * np.cos(a)
    pts[:, 1] = scan.sensor_pose.y + r * np.sin(a)
    return pts


def legend_markdown() -> str:
    """The map's colour legend (a Markdown table), shown beside the map view."""
    # Short rows: the legend panel is narrow, and every row should show without scrolling.
    rows = [
        ("white / black / grey", "free / occupied / unknown"),
        ("red", "obstacles (cells, circles), contacts"),
        ("purple", "first safety layer, circle margins"),
        ("cyan → yellow", "graded safety layers"),
        ("green", "planned path"),
        ("blue", "robot and walked trajectory"),
        ("orange", "goal and its tolerance"),
        ("magenta", "latest lidar hits"),
    ]
    lines = ["| colour | meaning |", "|---|---|", *(f"| {c} | {m} |" for c, m in rows)]
    return "\n".join(lines)


# The events table: time on the simulated timeline, level and text; the entity column would
# repeat one path on every row and crowd the text out.
_EVENT_COLUMNS = rrba.TextLogColumns(
    timeline_columns=[rrbe.TimelineColumn(SIM_TIME)],
    text_log_columns=[
        rrbe.TextLogColumn("loglevel"),
        rrbe.TextLogColumn("body"),
        rrbe.TextLogColumn("entitypath", visible=False),
    ],
)


def _all_time(timeline: str) -> rrb.VisibleTimeRange:
    return rrb.VisibleTimeRange(
        timeline,
        start=rr.TimeRangeBoundary.infinite(),
        end=rr.TimeRangeBoundary.infinite(),
    )


def _up_to_cursor(timeline: str) -> rrb.VisibleTimeRange:
    return rrb.VisibleTimeRange(
        timeline,
        start=rr.TimeRangeBoundary.infinite(),
        end=rr.TimeRangeBoundary.cursor_relative(),
    )


def blueprint(robot: str = keys.DEFAULT_ROBOT) -> rrb.Blueprint:
    """The default layout: the 2D map beside velocity and tracking-error time series.

    It opens on `sim_time`; the walked trajectory and contacts show from the start up to the
    cursor on every timeline, and the time series show the whole mission at fixed scales.
    """
    p = EntityPaths(robot)
    history = [_up_to_cursor(t) for t in (SIM_TIME, WALL_TIME, STEP)]
    whole = [_all_time(t) for t in (SIM_TIME, WALL_TIME, STEP)]
    map_view = rrb.Spatial2DView(
        origin=p.root,
        name=f"{robot}: map (north up, metres)",
        contents=[
            f"{p.map}/**",
            f"{p.plan}/**",
            f"{p.goal}/**",
            f"{p.robot_root}/**",
            f"{p.root}/lidar/**",
            f"{p.people}/**",
        ],
        overrides={
            p.trajectory: rrb.VisibleTimeRanges(history),
            p.contacts: rrb.VisibleTimeRanges(history),
            p.footsteps: rrb.VisibleTimeRanges(history),
        },
    )
    series = [
        rrb.TimeSeriesView(
            origin=f"{p.metrics}/{axis}",
            name=f"{axis} commanded vs measured [{_VELOCITY_UNITS[axis]}]",
            axis_y=rrb.ScalarAxis(range=_VELOCITY_RANGE[axis]),
            time_ranges=whole,
        )
        for axis in VELOCITY_AXES
    ]
    tracking = rrb.TimeSeriesView(
        origin=p.metrics,
        name="tracking errors [m, rad]",
        contents=[p.error(name) for name in TRACKING_SERIES],
        axis_y=rrb.ScalarAxis(range=_TRACKING_RANGE),
        time_ranges=whole,
    )
    distance = rrb.TimeSeriesView(
        origin=p.error("distance_to_goal_m"),
        name="distance to goal [m]",
        time_ranges=whole,
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                map_view,
                rrb.Horizontal(
                    rrb.TextLogView(origin=p.events, name="events", columns=_EVENT_COLUMNS),
                    rrb.TextDocumentView(origin=p.legend, name="legend"),
                    column_shares=[3, 2],
                ),
                # Room for the legend's eight rows under a map still most of the height.
                row_shares=[5, 2],
            ),
            rrb.Vertical(*series, tracking, distance),
            column_shares=[3, 2],
            name=robot,
        ),
        # Following: the cursor ends at the newest data, so a finished recording opens on its
        # last moment, with the whole walked trajectory drawn. Collapsed: the playback bar
        # only, so the views keep the height the stream tree would take.
        rrb.TimePanel(timeline=SIM_TIME, play_state="following", state="collapsed"),
        collapse_panels=True,
    )


# --------------------------------------------------------------------------- mapper
@dataclass
class MapperStats:
    """What the mapper did: samples seen and logged per key, grids skipped as unchanged."""

    seen: dict[str, int] = field(default_factory=dict)
    logged: dict[str, int] = field(default_factory=dict)
    unchanged_skipped: int = 0
    ignored: int = 0  # keys the mapper draws nothing for
    wall_stamped: int = 0  # messages stamped on the wall clock (drawn on `wall_time`)

    def bump(self, table: dict[str, int], key: str) -> None:
        table[key] = table.get(key, 0) + 1


@dataclass
class _Rows:
    """Buffered rows of one series entity (batch mode)."""

    kind: str
    wall: bool  # stamps on the wall clock (`wall_time`) rather than simulated (`sim_time`)
    stamps_ns: list[int] = field(default_factory=list)
    sim_ns: list[int] = field(default_factory=list)  # sim_time of wall-stamped rows
    steps: list[int] = field(default_factory=list)
    values: list[tuple[float, ...]] = field(default_factory=list)


def _row_archetypes(kind: str, values: tuple[float, ...]) -> list[Any]:
    """The archetypes of one series row, for `rec.log` (see `RerunMapper._row`)."""
    if kind == "scalar":
        return [rr.Scalars(values[0])]
    uv = [[values[0], values[1]]]
    if kind == "pose":
        return [rr.Points2D(uv), rr.Arrows2D(origins=uv, vectors=[[values[2], values[3]]])]
    if kind == "center":
        return [rr.Ellipses2D.from_fields(centers=uv)]
    raise MappingError(f"unknown series kind {kind!r}")


def _row_columns(kind: str, values: F64) -> list[Any]:
    """The same rows as columns, for `rec.send_columns` (one instance per row)."""
    if kind == "scalar":
        return list(rr.Scalars.columns(scalars=values[:, 0]))
    if kind == "pose":
        return [
            *rr.Points2D.columns(positions=values[:, :2]),
            *rr.Arrows2D.columns(origins=values[:, :2], vectors=values[:, 2:4]),
        ]
    if kind == "center":
        return list(rr.Ellipses2D.columns(centers=values[:, :2]))
    raise MappingError(f"unknown series kind {kind!r}")


def _grid_signature(
    origin: Pose2D, resolution_m: float, data: Any, extra: str = ""
) -> tuple[Any, ...]:
    return (origin.x, origin.y, origin.yaw, resolution_m, data.dtype, data.shape, data.data, extra)


class RerunMapper:
    """Logs footpath messages of one robot onto a `RecordingStream` (see the module docstring)."""

    def __init__(
        self,
        rec: rr.RecordingStream,
        robot: str = keys.DEFAULT_ROBOT,
        *,
        footprint_radius_m: float = DIGIT.footprint_radius_m,  # the body drawn around the pose
        # The sole (length, width) the swing foot is drawn with until a footstep gives it
        sole_m: tuple[float, float] = (DIGIT.envelope.sole_length_m, DIGIT.envelope.sole_width_m),
        trajectory_step_m: float = 0.05,
        lidar_point_radius_m: float = 0.03,
        batch_rows: int = 0,
    ) -> None:
        self.rec = rec
        self.robot = robot
        self.paths = EntityPaths(robot)
        self._series: dict[str, str] = {  # series entity paths, built once
            f"{axis}_{which}": self.paths.velocity(axis, which)
            for axis in VELOCITY_AXES
            for which in ("commanded", "measured")
        } | {name: self.paths.error(name) for name in ERROR_SERIES}
        self.footprint_radius_m = footprint_radius_m
        self._sole = sole_m
        self.trajectory_step_m = trajectory_step_m
        self.lidar_point_radius_m = lidar_point_radius_m
        self.stats = MapperStats()
        # batch_rows > 0: high-rate series (pose, velocities, errors) are buffered and sent as
        # columns every `batch_rows` rows (and by `flush`), far cheaper than one log call per
        # row; the converter uses it, the live bridge logs each row at once.
        self.batch_rows = batch_rows
        self._batches: dict[tuple[str, bool], _Rows] = {}
        self._stamp_ns = 0
        # Decided message by message (see the module docstring): a wall-clock stamp goes on
        # `wall_time`, a simulated one on `sim_time`.
        self._wall = False
        self._sim_ns = 0  # newest simulated stamp seen
        self._time_set = False
        self._route: dict[str, Callable[[Any], bool] | None] = {}
        self._step = 0
        self._grid_sig: dict[str, tuple[Any, ...]] = {}
        self._last_traj_xy: tuple[float, float] | None = None
        self._controller_state: dict[str, str] = {}
        self._handlers: dict[tuple[str, str], Callable[[Any], bool]] = {
            (keys.GRID.producer, keys.GRID.name): self._occupancy,
            (keys.COSTMAP.producer, keys.COSTMAP.name): self._costmap,
            (keys.CIRCLES.producer, keys.CIRCLES.name): self._circles,
            (keys.PATH.producer, keys.PATH.name): self._path,
            (keys.GOAL.producer, keys.GOAL.name): self._goal,
            (keys.GOTO.producer, keys.GOTO.name): self._goal,
            (keys.POSE.producer, keys.POSE.name): self._pose,
            (keys.SCAN.producer, keys.SCAN.name): self._scan,
            (keys.CMD_VEL.producer, keys.CMD_VEL.name): self._cmd_vel,
            (keys.CONTROLLER_STATUS.producer, keys.CONTROLLER_STATUS.name): self._status,
            (keys.GOTO_STATUS.producer, keys.GOTO_STATUS.name): self._status,
            (keys.CONTACT.producer, keys.CONTACT.name): self._contact,
            (keys.FOOTSTEP.producer, keys.FOOTSTEP.name): self._footstep,
            (keys.FOOTSTEP_PLAN.producer, keys.FOOTSTEP_PLAN.name): self._footstep_plan,
            (keys.WALKER.producer, keys.WALKER.name): self._walker,
            (keys.PEOPLE.producer, keys.PEOPLE.name): self._people,
        }
        self._log_static()

    # ------------------------------------------------------------------ public
    def _handler_for(self, key: str) -> Callable[[Any], bool] | None:
        try:
            return self._route[key]
        except KeyError:
            pass
        try:
            p = keys.parse(key)
            handler = self._handlers.get((p.producer, p.name)) if p.robot == self.robot else None
        except keys.KeyExprError:
            handler = None
        self._route[key] = handler
        return handler

    def handles(self, key: str) -> bool:
        """Whether `key` (a concrete footpath key) is one the mapper draws."""
        return self._handler_for(key) is not None

    def log(self, key: str, msg: Message) -> bool:
        """Log `msg` received on `key`; returns False if nothing was logged (ignored/unchanged)."""
        self.stats.bump(self.stats.seen, key)
        handler = self._handler_for(key)
        if handler is None:
            self.stats.ignored += 1
            return False
        header = getattr(msg, "header", None)
        self._stamp_ns = int(header.stamp_ns) if header is not None else 0
        self._wall = self._stamp_ns >= WALL_CLOCK_MIN_NS
        if self._wall:
            self.stats.wall_stamped += 1
        else:
            self._sim_ns = max(self._sim_ns, self._stamp_ns)
        self._time_set = False  # timelines are set on the first row-by-row log of this message
        done = handler(msg)
        self._step += 1
        if done:
            self.stats.bump(self.stats.logged, key)
        return done

    def flush(self) -> None:
        """Send every buffered series row (batch mode); a no-op when logging row by row."""
        for slot in list(self._batches):
            self._send_batch(slot)

    # ------------------------------------------------------------------ series rows
    def _row(self, entity: str, kind: str, values: tuple[float, ...]) -> None:
        """One row of a high-rate series: `kind` scalar (v,), pose (u, v, du, dv), center (u, v)."""
        if self.batch_rows <= 0:
            self._log(entity, *_row_archetypes(kind, values))
            return
        slot = (entity, self._wall)
        rows = self._batches.get(slot)
        if rows is None:
            rows = self._batches[slot] = _Rows(kind, self._wall)
        rows.stamps_ns.append(self._stamp_ns)
        rows.sim_ns.append(self._sim_ns)
        rows.steps.append(self._step)
        rows.values.append(values)
        if len(rows.values) >= self.batch_rows:
            self._send_batch(slot)

    def _send_batch(self, slot: tuple[str, bool]) -> None:
        rows = self._batches.pop(slot, None)
        if rows is None or not rows.values:
            return
        self.rec.send_columns(
            slot[0],
            indexes=[
                *(
                    [
                        rr.TimeColumn(
                            WALL_TIME, timestamp=np.asarray(rows.stamps_ns, "datetime64[ns]")
                        ),
                        rr.TimeColumn(
                            SIM_TIME, duration=np.asarray(rows.sim_ns, "timedelta64[ns]")
                        ),
                    ]
                    if rows.wall
                    else [
                        rr.TimeColumn(
                            SIM_TIME, duration=np.asarray(rows.stamps_ns, "timedelta64[ns]")
                        )
                    ]
                ),
                rr.TimeColumn(STEP, sequence=np.asarray(rows.steps, np.int64)),
            ],
            columns=_row_columns(rows.kind, np.asarray(rows.values, np.float64)),
        )

    # ------------------------------------------------------------------ static
    def _log_static(self) -> None:
        # Styles that never change are logged once as static components; the per-sample rows
        # then carry only positions/values, which more than halves the cost of a 100 Hz pose.
        p, rec = self.paths, self.rec
        rec.log(p.map, cost_classes(), static=True)
        rec.log(
            p.legend,
            rr.TextDocument(legend_markdown(), media_type=rr.MediaType.MARKDOWN),
            static=True,
        )
        r = self.footprint_radius_m
        styles: list[tuple[str, list[Any]]] = [
            (p.circles, [rr.Points2D.from_fields(colors=RED)]),
            (p.circles_margin, [rr.Ellipses2D.from_fields(colors=PURPLE, line_radii=0.01)]),
            (p.path, [rr.LineStrips2D.from_fields(colors=PATH_GREEN, radii=0.03)]),
            (p.waypoints, [rr.Points2D.from_fields(colors=PATH_GREEN, radii=0.05)]),
            (
                p.goal,
                [
                    rr.Points2D.from_fields(colors=GOAL_ORANGE, radii=0.08),
                    rr.Ellipses2D.from_fields(colors=GOAL_ORANGE, line_radii=0.01),
                ],
            ),
            (
                p.pose,
                [
                    # Large enough to find at a glance on a whole floor, at the goal's marker.
                    rr.Points2D.from_fields(colors=ROBOT_BLUE, radii=0.08),
                    rr.Arrows2D.from_fields(colors=ROBOT_BLUE, radii=0.03),
                ],
            ),
            (
                p.footprint,
                [
                    rr.Ellipses2D.from_fields(
                        half_sizes=[[r, r]], colors=ROBOT_BLUE, line_radii=0.02
                    )
                ],
            ),
            (p.trajectory, [rr.LineStrips2D.from_fields(colors=ROBOT_BLUE, radii=0.015)]),
            (p.contacts, [rr.Points2D.from_fields(colors=RED, radii=0.08)]),
            (
                p.lidar,
                [rr.Points2D.from_fields(colors=LIDAR_MAGENTA, radii=self.lidar_point_radius_m)],
            ),
        ]
        for entity, archetypes in styles:
            rec.log(entity, *archetypes, static=True)
        for axis in VELOCITY_AXES:
            unit = _VELOCITY_UNITS[axis]
            rec.log(
                p.velocity(axis, "commanded"),
                rr.SeriesLines(names=f"{axis} commanded [{unit}]", colors=COMMANDED, widths=1.5),
                static=True,
            )
            rec.log(
                p.velocity(axis, "measured"),
                rr.SeriesLines(names=f"{axis} measured [{unit}]", colors=MEASURED, widths=1.5),
                static=True,
            )
        for name in ERROR_SERIES:
            rec.log(p.error(name), rr.SeriesLines(names=name, widths=1.5), static=True)

    def _log(self, entity: str, *archetypes: Any) -> None:
        """`rec.log` on this message's timelines (set lazily: batched series rows need none)."""
        if not self._time_set:
            # A simulated row carries no wall_time: reset it, as the stream would otherwise
            # keep it from the previous message.
            if self._wall:
                self.rec.set_time(WALL_TIME, timestamp=np.datetime64(self._stamp_ns, "ns"))
                self.rec.set_time(SIM_TIME, duration=np.timedelta64(self._sim_ns, "ns"))
            else:
                self.rec.disable_timeline(WALL_TIME)
                self.rec.set_time(SIM_TIME, duration=np.timedelta64(self._stamp_ns, "ns"))
            self.rec.set_time(STEP, sequence=self._step)
            self._time_set = True
        self.rec.log(entity, *archetypes)

    def _event(self, event: tuple[events.Level, str]) -> None:
        level, text = event
        self._log(self.paths.events, rr.TextLog(text, level=_TEXT_LEVEL[level]))

    def _unchanged(self, entity: str, sig: tuple[Any, ...]) -> bool:
        if self._grid_sig.get(entity) == sig:
            self.stats.unchanged_skipped += 1
            return True
        self._grid_sig[entity] = sig
        return False

    # ------------------------------------------------------------------ handlers
    def _occupancy(self, msg: OccupancyGrid) -> bool:
        data = msg.data.to_numpy((None, None))
        entity = self.paths.occupancy
        if self._unchanged(entity, _grid_signature(msg.origin, msg.resolution_m, msg.data)):
            return False
        place = grid_placement(msg.origin, msg.resolution_m, data.shape[0])
        self._log(
            entity,
            rr.Image(
                occupancy_image(data.astype(np.int8, copy=False)), draw_order=_ORDER_OCCUPANCY
            ),
            place.transform(),
        )
        return True

    def _costmap(self, msg: CostGrid) -> bool:
        data = msg.data.to_numpy((None, None))
        entity = self.paths.costmap
        if self._unchanged(
            entity, _grid_signature(msg.origin, msg.resolution_m, msg.data, msg.method)
        ):
            return False
        place = grid_placement(msg.origin, msg.resolution_m, data.shape[0])
        flipped: npt.NDArray[np.uint8] = np.asarray(
            cv2.flip(np.ascontiguousarray(data, dtype=np.uint8), 0), dtype=np.uint8
        )
        self._log(
            entity,
            rr.SegmentationImage(
                flipped,
                opacity=0.6,
                draw_order=_ORDER_COSTMAP,
            ),
            place.transform(),
        )
        return True

    def _circles(self, msg: CircleSet) -> bool:
        centers = msg.centers.to_numpy((None, 2)).astype(np.float64)
        radii = msg.radii.to_numpy((centers.shape[0],)).astype(np.float64)
        sig = (msg.centers.data, msg.radii.data, msg.margin_m)
        if self._unchanged(self.paths.circles, sig):
            return False
        uv = to_view(centers)
        self._log(self.paths.circles, rr.Points2D(uv, radii=radii))
        grown = radii + msg.margin_m
        self._log(
            self.paths.circles_margin,
            rr.Ellipses2D(centers=uv, half_sizes=np.repeat(grown[:, None], 2, axis=1)),
        )
        return True

    def _path(self, msg: Path) -> bool:
        p = self.paths
        if msg.status != "ok":
            self._log(p.plan, rr.Clear(recursive=True))
            self._event(events.path_event(msg, 0))
            return True
        wp = msg.waypoints.to_numpy((None, 2)).astype(np.float64)
        uv = to_view(wp)
        self._log(p.path, rr.LineStrips2D([uv]))
        self._log(p.waypoints, rr.Points2D(uv))
        self._event(events.path_event(msg, wp.shape[0]))
        return True

    def _goal(self, msg: PositionGoal) -> bool:
        uv = to_view([[msg.x, msg.y]])
        tol = msg.position_tolerance_m
        self._log(
            self.paths.goal,
            # A short label: a long goal id drawn at the goal covers the robot arriving there
            # (the events log names the id).
            rr.Points2D(uv, labels=["goal"]),
            rr.Ellipses2D(centers=uv, half_sizes=[[tol, tol]]),
        )
        self._event(events.goal_event(msg))
        return True

    def _pose(self, msg: Odometry) -> bool:
        p, e = self.paths, self._series
        u, v = msg.x, -msg.y  # to_view of one point, inline: this runs at 100 Hz or more
        self._row(p.pose, "pose", (u, v, math.cos(msg.yaw) * 0.4, -math.sin(msg.yaw) * 0.4))
        self._row(p.footprint, "center", (u, v))
        last = self._last_traj_xy
        if last is None or math.hypot(msg.x - last[0], msg.y - last[1]) >= self.trajectory_step_m:
            start = last if last is not None else (msg.x, msg.y)
            self._log(p.trajectory, rr.LineStrips2D([to_view([start, (msg.x, msg.y)])]))
            self._last_traj_xy = (msg.x, msg.y)
        self._row(e["vx_measured"], "scalar", (msg.vx,))
        self._row(e["vy_measured"], "scalar", (msg.vy,))
        self._row(e["wz_measured"], "scalar", (msg.wz,))
        return True

    def _scan(self, msg: LaserScan) -> bool:
        pts = scan_points(msg)
        self._log(self.paths.lidar, rr.Points2D(to_view(pts)))
        return True

    def _cmd_vel(self, msg: VelocityCommand) -> bool:
        e = self._series
        self._row(e["vx_commanded"], "scalar", (msg.vx,))
        self._row(e["vy_commanded"], "scalar", (msg.vy,))
        self._row(e["wz_commanded"], "scalar", (msg.wz,))
        return True

    def _status(self, msg: ControllerStatus) -> bool:
        e = self._series
        self._row(e["cross_track_m"], "scalar", (msg.cross_track_m,))
        self._row(e["heading_error_rad"], "scalar", (msg.heading_error_rad,))
        self._row(e["distance_to_goal_m"], "scalar", (msg.distance_to_goal_m,))
        who = msg.controller or "controller"
        if self._controller_state.get(who) != msg.state:
            self._controller_state[who] = msg.state
            self._event(events.status_event(msg))
        return True

    def _footstep(self, msg: Footstep) -> bool:
        self._sole = (msg.length_m, msg.width_m)
        self._log(
            self.paths.footsteps,
            rr.LineStrips2D(
                [_closed_sole(msg.x, msg.y, msg.yaw, *self._sole)],
                colors=[SOLE_COLORS[msg.side]],
                radii=[0.01],
            ),
        )
        return True

    def _footstep_plan(self, msg: FootstepPlan) -> bool:
        if msg.status != "ok" or msg.sides.shape[0] == 0:
            self._log(self.paths.planned_footsteps, rr.Clear(recursive=False))
            return True
        sides = msg.sides.to_numpy((None,))
        poses = msg.poses.to_numpy((None, 3))
        self._log(
            self.paths.planned_footsteps,
            rr.LineStrips2D(
                [_closed_sole(x, y, yaw, msg.length_m, msg.width_m) for x, y, yaw in poses],
                colors=[SOLE_COLORS["left" if s == 0 else "right"] for s in sides],
                radii=[0.004],
            ),
        )
        return True

    def _walker(self, msg: WalkerState) -> bool:
        self._log(
            self.paths.capture,
            rr.Points2D(
                to_view([[msg.capture_x, msg.capture_y], [msg.rest_x, msg.rest_y]]),
                labels=["capture point", "stop"],
                radii=[0.04, 0.03],
            ),
        )
        if msg.stance in ("left", "right"):
            side = "right" if msg.stance == "left" else "left"
            self._log(
                self.paths.swing,
                rr.LineStrips2D(
                    [_closed_sole(msg.swing_x, msg.swing_y, msg.swing_yaw, *self._sole)],
                    colors=[SOLE_COLORS[side]],
                    radii=[0.006],
                    labels=[f"{side} swing {msg.swing_z_m:.2f} m"],
                ),
            )
        else:
            self._log(self.paths.swing, rr.Clear(recursive=False))
        return True

    def _people(self, msg: PeopleState) -> bool:
        people = msg.people
        centres = to_view([[p.x, p.y] for p in people]) if people else np.zeros((0, 2))
        radii = [p.radius_m for p in people]
        self._log(
            self.paths.people,
            rr.Ellipses2D(
                centers=centres,
                half_sizes=[[r, r] for r in radii],
                labels=[p.name for p in people],
                colors=[PERSON_PURPLE] * len(people),
            ),
            rr.Arrows2D(
                origins=centres,
                vectors=to_view(
                    [
                        [r * math.cos(p.yaw), r * math.sin(p.yaw)]
                        for p, r in zip(people, radii, strict=True)
                    ]
                )
                if people
                else np.zeros((0, 2)),
                colors=[PERSON_PURPLE] * len(people),
            ),
        )
        return True

    def _contact(self, msg: ContactEvent) -> bool:
        self._log(
            self.paths.contacts,
            rr.Points2D(to_view([[msg.x, msg.y]]), labels=[msg.other]),
        )
        self._event(events.contact_event(msg))
        return True
