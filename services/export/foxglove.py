"""Footpath messages -> Foxglove's own schemas (`foxglove.*`), as JSON-ready dicts.

Pure functions and one stateful mapper, no I/O: `FoxgloveMapper.map(key, msg)` returns the
`Out(topic, schema, message)` records to write for one footpath message; the MCAP writer is in
`services.export.mcap`. Each record's message follows Foxglove's JSON encoding: times as
`{sec, nsec}`, byte buffers as base64 strings, enums as integers.

Channels (robot `digit`; every topic starts with `/<robot>`):

    /digit/tf                 foxglove.FrameTransforms  map -> base (every pose); base -> lidar,
                                                        base -> depth, base -> cloud (mounts,
                                                        with each sensor message)
    /digit/robot/pose         foxglove.PoseInFrame      the robot in `map`
    /digit/robot/trajectory   foxglove.PosesInFrame     the walked trajectory so far (one pose
                                                        per `trajectory_step_m`, sent every
                                                        `trajectory_period_s` of stack time)
    /digit/plan/path          foxglove.PosesInFrame     the planned path (headings along it)
    /digit/map/occupancy      foxglove.Grid             int8 field `occupancy` (-1, 0..100)
    /digit/map/costmap        foxglove.Grid             uint8 field `cost` (Nav2 values)
    /digit/map/height         foxglove.Grid             float32 field `height_m`
    /digit/scene              foxglove.SceneUpdate      entities `circles`, `margins`, `path`,
                                                        `goal`, `footprint` (in `base`)
    /digit/lidar/scan         foxglove.LaserScan        in frame `lidar`
    /digit/lidar/cloud        foxglove.PointCloud       in frame `cloud`
    /digit/depth/cloud        foxglove.PointCloud       in frame `depth`
    /digit/events             foxglove.Log              goals, plans, follower states, contacts

Geometry: footpath's grids and Foxglove's Grid share their layout (row-major, row 0 at the
lowest y, `pose` = the corner of cell (0, 0)), so grid bytes pass through unchanged. Sensor
messages carry the sensor's map pose at capture time; the mount (base -> sensor) is that pose
seen from the latest robot pose, so with the pose and the scan stamped alike it is exact.
"""

from __future__ import annotations

import base64
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from proto import keys
from proto.messages import (
    CircleSet,
    ContactEvent,
    ControllerStatus,
    CostGrid,
    HeightGrid,
    LaserScan,
    Message,
    OccupancyGrid,
    Odometry,
    Path,
    PointCloud,
    Pose2D,
    Pose3D,
    PositionGoal,
)
from proto.robot import DIGIT, RobotSpec
from services.viz import events

JsonDict = dict[str, Any]
F64 = npt.NDArray[np.float64]

MAP_FRAME: Final = "map"
BASE_FRAME: Final = "base"
NS: Final = 1_000_000_000

# foxglove.NumericType and foxglove.LogLevel values.
UINT8: Final = 1
INT8: Final = 2
FLOAT32: Final = 7
LOG_LEVEL: Final[dict[events.Level, int]] = {"info": 2, "warn": 3, "error": 4}
LINE_STRIP: Final = 0  # foxglove.LineType

# Colours (RGBA, 0..1), the Rerun view's palette (services.viz.mapping).
RED: Final = (0.86, 0.12, 0.12, 0.9)
MARGIN_PURPLE: Final = (0.59, 0.24, 0.78, 0.35)
PATH_GREEN: Final = (0.08, 0.67, 0.24, 1.0)
ROBOT_BLUE: Final = (0.12, 0.43, 0.9, 0.6)
GOAL_ORANGE: Final = (1.0, 0.55, 0.0, 0.9)

OBSTACLE_HEIGHT_M: Final = 1.0  # circles are drawn as cylinders this tall


@dataclass(frozen=True)
class Out:
    """One Foxglove message to write: its channel topic, schema name and JSON-ready dict."""

    topic: str
    schema: str
    message: JsonDict


# --------------------------------------------------------------------------- primitives
def timestamp(stamp_ns: int) -> JsonDict:
    """ns on the stack clock -> foxglove `time` {sec, nsec}."""
    sec, nsec = divmod(int(stamp_ns), NS)
    return {"sec": sec, "nsec": nsec}


def vector3(x: float, y: float, z: float = 0.0) -> JsonDict:
    return {"x": float(x), "y": float(y), "z": float(z)}


def quaternion_rpy(roll: float, pitch: float, yaw: float) -> JsonDict:
    """Rotation Rz(yaw)·Ry(pitch)·Rx(roll) as a unit quaternion {x, y, z, w}."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return {
        "x": sr * cp * cy - cr * sp * sy,
        "y": cr * sp * cy + sr * cp * sy,
        "z": cr * cp * sy - sr * sp * cy,
        "w": cr * cp * cy + sr * sp * sy,
    }


def quaternion_yaw(yaw: float) -> JsonDict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def pose(x: float, y: float, z: float, orientation: JsonDict) -> JsonDict:
    return {"position": vector3(x, y, z), "orientation": orientation}


def pose_2d(p: Pose2D | Odometry) -> JsonDict:
    return pose(p.x, p.y, 0.0, quaternion_yaw(p.yaw))


IDENTITY_POSE: Final = pose(0.0, 0.0, 0.0, quaternion_yaw(0.0))


def color(rgba: tuple[float, float, float, float]) -> JsonDict:
    return {"r": rgba[0], "g": rgba[1], "b": rgba[2], "a": rgba[3]}


def _rotation(p: Pose3D) -> F64:
    cr, sr = math.cos(p.roll), math.sin(p.roll)
    cp, sp = math.cos(p.pitch), math.sin(p.pitch)
    cy, sy = math.cos(p.yaw), math.sin(p.yaw)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def mount(base: Odometry, sensor: Pose3D) -> tuple[JsonDict, JsonDict]:
    """(translation, rotation) of `sensor` (map pose) in the frame of the robot at `base`."""
    c, s = math.cos(base.yaw), math.sin(base.yaw)
    dx, dy = sensor.x - base.x, sensor.y - base.y
    translation = vector3(c * dx + s * dy, -s * dx + c * dy, sensor.z)
    r = _rotation(Pose3D(yaw=-base.yaw)) @ _rotation(sensor)
    # Back to roll, pitch, yaw (Rz·Ry·Rx); pitch stays inside ±90° for any real mount.
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    roll = math.atan2(r[2, 1], r[2, 2])
    yaw = math.atan2(r[1, 0], r[0, 0])
    return translation, quaternion_rpy(roll, pitch, yaw)


def frame_transform(
    stamp_ns: int, parent: str, child: str, translation: JsonDict, rotation: JsonDict
) -> JsonDict:
    return {
        "timestamp": timestamp(stamp_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": translation,
        "rotation": rotation,
    }


# --------------------------------------------------------------------------- messages
def base_transform(msg: Odometry) -> JsonDict:
    """foxglove.FrameTransform map -> base of one pose."""
    return frame_transform(
        msg.header.stamp_ns,
        MAP_FRAME,
        BASE_FRAME,
        vector3(msg.x, msg.y),
        quaternion_yaw(msg.yaw),
    )


def pose_in_frame(msg: Odometry) -> JsonDict:
    """foxglove.PoseInFrame: the robot in `map`."""
    return {
        "timestamp": timestamp(msg.header.stamp_ns),
        "frame_id": MAP_FRAME,
        "pose": pose_2d(msg),
    }


def poses_along(stamp_ns: int, xy: F64) -> JsonDict:
    """foxglove.PosesInFrame of points (N, 2), m, each heading towards the next one."""
    poses = []
    n = xy.shape[0]
    for i in range(n):
        j = min(i + 1, n - 1)
        k = j - 1 if j == i else i
        yaw = math.atan2(xy[j, 1] - xy[k, 1], xy[j, 0] - xy[k, 0]) if n > 1 else 0.0
        poses.append(pose(xy[i, 0], xy[i, 1], 0.0, quaternion_yaw(yaw)))
    return {"timestamp": timestamp(stamp_ns), "frame_id": MAP_FRAME, "poses": poses}


def grid(
    stamp_ns: int, origin: Pose2D, resolution_m: float, data: npt.NDArray[Any], field_name: str
) -> JsonDict:
    """foxglove.Grid of one 2-D array with one numeric field (row 0 = lowest y, unflipped)."""
    if data.ndim != 2:
        raise ValueError(f"grid data must be 2-D, got shape {data.shape}")
    numeric = {("i", 1): INT8, ("u", 1): UINT8, ("f", 4): FLOAT32}.get(
        (data.dtype.kind, data.dtype.itemsize)
    )
    if numeric is None:
        raise ValueError(f"no foxglove numeric type for grid dtype {data.dtype}")
    arr = np.ascontiguousarray(data, dtype=data.dtype.newbyteorder("<"))  # Foxglove: little-endian
    item = arr.dtype.itemsize
    return {
        "timestamp": timestamp(stamp_ns),
        "frame_id": MAP_FRAME,
        "pose": pose_2d(origin),
        "column_count": int(arr.shape[1]),
        "cell_size": {"x": float(resolution_m), "y": float(resolution_m)},
        "row_stride": int(arr.shape[1] * item),
        "cell_stride": int(item),
        "fields": [{"name": field_name, "offset": 0, "type": numeric}],
        "data": base64.b64encode(arr.tobytes()).decode("ascii"),
    }


def occupancy_grid(msg: OccupancyGrid) -> JsonDict:
    data = msg.data.to_numpy((None, None)).astype(np.int8, copy=False)
    return grid(msg.header.stamp_ns, msg.origin, msg.resolution_m, data, "occupancy")


def cost_grid(msg: CostGrid) -> JsonDict:
    data = msg.data.to_numpy((None, None)).astype(np.uint8, copy=False)
    return grid(msg.header.stamp_ns, msg.origin, msg.resolution_m, data, "cost")


def height_grid(msg: HeightGrid) -> JsonDict:
    return grid(msg.header.stamp_ns, msg.origin, msg.resolution_m, msg.heights_m(), "height_m")


def laser_scan(msg: LaserScan, frame_id: str) -> JsonDict:
    """foxglove.LaserScan in the sensor's frame; beams without a return carry range 0.

    JSON has no NaN or inf, and Foxglove has no range limits: a non-finite or below-minimum
    range becomes 0 (drawn at the sensor, so a viewer can tell it from a hit).
    """
    ranges = msg.ranges.to_numpy((None,)).astype(np.float64)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(ranges) | (ranges < msg.range_min_m)
    ranges[bad] = 0.0
    n = ranges.shape[0]
    return {
        "timestamp": timestamp(msg.header.stamp_ns),
        "frame_id": frame_id,
        "pose": IDENTITY_POSE,
        "start_angle": msg.angle_min_rad,
        "end_angle": msg.angle_min_rad + msg.angle_increment_rad * max(n - 1, 0),
        "ranges": ranges.tolist(),
        "intensities": [],
    }


def point_cloud(msg: PointCloud, frame_id: str) -> JsonDict:
    """foxglove.PointCloud of float32 x, y, z (12-byte points) in the sensor's frame."""
    pts = np.ascontiguousarray(msg.points.to_numpy((None, 3)), dtype="<f4")
    return {
        "timestamp": timestamp(msg.header.stamp_ns),
        "frame_id": frame_id,
        "pose": IDENTITY_POSE,
        "point_stride": 12,
        "fields": [
            {"name": axis, "offset": 4 * i, "type": FLOAT32} for i, axis in enumerate("xyz")
        ],
        "data": base64.b64encode(pts.tobytes()).decode("ascii"),
    }


def log(stamp_ns: int, level: events.Level, text: str, name: str) -> JsonDict:
    """foxglove.Log of one event."""
    return {
        "timestamp": timestamp(stamp_ns),
        "level": LOG_LEVEL[level],
        "message": text,
        "name": name,
        "file": "",
        "line": 0,
    }


def scene_entity(
    stamp_ns: int, entity_id: str, frame_id: str = MAP_FRAME, **prims: Any
) -> JsonDict:
    """foxglove.SceneEntity with every primitive list present (empty unless given)."""
    e: JsonDict = {
        "timestamp": timestamp(stamp_ns),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},  # until replaced
        "frame_locked": frame_id != MAP_FRAME,
        "metadata": [],
    }
    for kind in (
        "arrows",
        "cubes",
        "spheres",
        "cylinders",
        "lines",
        "triangles",
        "texts",
        "models",
    ):
        e[kind] = prims.get(kind, [])
    return e


def cylinder(x: float, y: float, z: float, diameter: float, height: float, rgba: Any) -> JsonDict:
    return {
        "pose": pose(x, y, z, quaternion_yaw(0.0)),
        "size": vector3(diameter, diameter, height),
        "bottom_scale": 1.0,
        "top_scale": 1.0,
        "color": color(rgba),
    }


def line(xyz: list[JsonDict], rgba: Any, thickness: float, kind: int = LINE_STRIP) -> JsonDict:
    return {
        "type": kind,
        "pose": IDENTITY_POSE,
        "thickness": thickness,
        "scale_invariant": False,
        "points": xyz,
        "color": color(rgba),
        "colors": [],
        "indices": [],
    }


def scene_update(*entities: JsonDict) -> JsonDict:
    return {"deletions": [], "entities": list(entities)}


def circles_entities(msg: CircleSet) -> tuple[JsonDict, JsonDict]:
    """The obstacles as red cylinders, and their margin (radius + margin) as flat purple discs.

    Discs rather than rings: one primitive per circle instead of a polyline, so a map of
    thousands of circles stays cheap to write and to draw.
    """
    centers = msg.centers.to_numpy((None, 2)).astype(np.float64)
    radii = msg.radii.to_numpy((centers.shape[0],)).astype(np.float64)
    t = msg.header.stamp_ns
    bodies, discs = [], []
    for (cx, cy), r in zip(centers.tolist(), radii.tolist(), strict=True):
        bodies.append(cylinder(cx, cy, OBSTACLE_HEIGHT_M / 2, 2 * r, OBSTACLE_HEIGHT_M, RED))
        discs.append(cylinder(cx, cy, 0.005, 2 * (r + msg.margin_m), 0.01, MARGIN_PURPLE))
    return (
        scene_entity(t, "circles", cylinders=bodies),
        scene_entity(t, "margins", cylinders=discs),
    )


def path_entity(msg: Path) -> JsonDict:
    wp = msg.waypoints.to_numpy((None, 2)).astype(np.float64)
    pts = [vector3(x, y, 0.02) for x, y in wp.tolist()]
    lines = [line(pts, PATH_GREEN, 0.05)] if len(pts) >= 2 else []
    return scene_entity(msg.header.stamp_ns, "path", lines=lines)


def goal_entity(msg: PositionGoal) -> JsonDict:
    tol = msg.position_tolerance_m
    return scene_entity(
        msg.header.stamp_ns,
        "goal",
        cylinders=[cylinder(msg.x, msg.y, 0.01, 2 * tol, 0.02, GOAL_ORANGE)],
    )


def footprint_entity(stamp_ns: int, radius_m: float, height_m: float) -> JsonDict:
    """The body's collision cylinder, locked to `base` so it follows the robot."""
    return scene_entity(
        stamp_ns,
        "footprint",
        BASE_FRAME,
        cylinders=[cylinder(0.0, 0.0, height_m / 2, 2 * radius_m, height_m, ROBOT_BLUE)],
    )


# --------------------------------------------------------------------------- mapper
SENSOR_FRAMES: Final[dict[tuple[str, str], str]] = {
    (keys.SCAN.producer, keys.SCAN.name): "lidar",
    (keys.CLOUD.producer, keys.CLOUD.name): "cloud",
    (keys.DEPTH.producer, keys.DEPTH.name): "depth",
}


@dataclass
class FoxgloveMapper:
    """Turns one robot's footpath messages into Foxglove records (see the module docstring)."""

    robot: str = keys.DEFAULT_ROBOT
    body: RobotSpec = DIGIT  # the footprint drawn: the robot's radius and height
    trajectory_step_m: float = 0.05
    trajectory_period_s: float = 1.0  # stack seconds between trajectory messages
    _pose: Odometry | None = None
    _trail: list[tuple[float, float, float]] = field(default_factory=list)
    _trail_sent_ns: int | None = None
    _footprint_sent: bool = False
    _circles_sig: tuple[Any, ...] | None = None
    _states: dict[str, str] = field(default_factory=dict)
    _routes: dict[str, Callable[[Any, str], list[Out]] | None] = field(default_factory=dict)

    def topic(self, name: str) -> str:
        return f"/{self.robot}/{name}"

    def handles(self, key: str) -> bool:
        return self._route(key) is not None

    def _route(self, key: str) -> Callable[[Any, str], list[Out]] | None:
        if key in self._routes:
            return self._routes[key]
        try:
            p = keys.parse(key)
        except keys.KeyExprError:
            self._routes[key] = None
            return None
        table: dict[tuple[str, str], Callable[[Any, str], list[Out]]] = {
            (keys.POSE.producer, keys.POSE.name): self._odometry,
            (keys.GRID.producer, keys.GRID.name): self._occupancy,
            (keys.COSTMAP.producer, keys.COSTMAP.name): self._costmap,
            (keys.HEIGHT.producer, keys.HEIGHT.name): self._height,
            (keys.CIRCLES.producer, keys.CIRCLES.name): self._circles,
            (keys.PATH.producer, keys.PATH.name): self._path,
            (keys.GOAL.producer, keys.GOAL.name): self._goal,
            (keys.GOTO.producer, keys.GOTO.name): self._goal,
            (keys.SCAN.producer, keys.SCAN.name): self._scan,
            (keys.CLOUD.producer, keys.CLOUD.name): self._cloud,
            (keys.DEPTH.producer, keys.DEPTH.name): self._cloud,
            (keys.CONTROLLER_STATUS.producer, keys.CONTROLLER_STATUS.name): self._status,
            (keys.GOTO_STATUS.producer, keys.GOTO_STATUS.name): self._status,
            (keys.CONTACT.producer, keys.CONTACT.name): self._contact,
        }
        handler = table.get((p.producer, p.name)) if p.robot == self.robot else None
        self._routes[key] = handler
        return handler

    def map(self, key: str, msg: Message) -> list[Out]:
        """The Foxglove records for `msg` received on `key` (empty: nothing to show)."""
        handler = self._route(key)
        if handler is None:
            return []
        p = keys.parse(key)
        return handler(msg, p.name)

    # ------------------------------------------------------------------ handlers
    def _tf(self, *transforms: JsonDict) -> Out:
        return Out(self.topic("tf"), "foxglove.FrameTransforms", {"transforms": list(transforms)})

    def _scene(self, *entities: JsonDict) -> Out:
        return Out(self.topic("scene"), "foxglove.SceneUpdate", scene_update(*entities))

    def _event(self, stamp_ns: int, ev: tuple[events.Level, str], name: str) -> Out:
        return Out(self.topic("events"), "foxglove.Log", log(stamp_ns, ev[0], ev[1], name))

    def _odometry(self, msg: Odometry, _name: str) -> list[Out]:
        self._pose = msg
        t = msg.header.stamp_ns
        out = [
            self._tf(base_transform(msg)),
            Out(self.topic("robot/pose"), "foxglove.PoseInFrame", pose_in_frame(msg)),
        ]
        if not self._footprint_sent:
            self._footprint_sent = True
            b = self.body
            out.append(self._scene(footprint_entity(t, b.footprint_radius_m, b.height_m)))
        last = self._trail[-1] if self._trail else None
        if last is None or math.hypot(msg.x - last[0], msg.y - last[1]) >= self.trajectory_step_m:
            self._trail.append((msg.x, msg.y, msg.yaw))
        period_ns = round(self.trajectory_period_s * NS)
        if self._trail_sent_ns is None or t - self._trail_sent_ns >= period_ns:
            self._trail_sent_ns = t
            out.append(self.trajectory(t))
        return out

    def trajectory(self, stamp_ns: int) -> Out:
        """The walked trajectory so far as one PosesInFrame record."""
        poses = [pose(x, y, 0.0, quaternion_yaw(yaw)) for x, y, yaw in self._trail]
        return Out(
            self.topic("robot/trajectory"),
            "foxglove.PosesInFrame",
            {"timestamp": timestamp(stamp_ns), "frame_id": MAP_FRAME, "poses": poses},
        )

    def _occupancy(self, msg: OccupancyGrid, _name: str) -> list[Out]:
        return [Out(self.topic("map/occupancy"), "foxglove.Grid", occupancy_grid(msg))]

    def _costmap(self, msg: CostGrid, _name: str) -> list[Out]:
        return [Out(self.topic("map/costmap"), "foxglove.Grid", cost_grid(msg))]

    def _height(self, msg: HeightGrid, _name: str) -> list[Out]:
        return [Out(self.topic("map/height"), "foxglove.Grid", height_grid(msg))]

    def _circles(self, msg: CircleSet, _name: str) -> list[Out]:
        sig = (msg.centers.data, msg.radii.data, msg.margin_m)
        if sig == self._circles_sig:
            return []  # the mapper republishes unchanged sets; the scene keeps the last one
        self._circles_sig = sig
        return [self._scene(*circles_entities(msg))]

    def _path(self, msg: Path, _name: str) -> list[Out]:
        wp = msg.waypoints.to_numpy((None, 2)).astype(np.float64)
        t = msg.header.stamp_ns
        ev = self._event(t, events.path_event(msg, wp.shape[0]), "planner")
        if msg.status != "ok":
            return [self._scene(scene_entity(t, "path")), ev]
        return [
            Out(self.topic("plan/path"), "foxglove.PosesInFrame", poses_along(t, wp)),
            self._scene(path_entity(msg)),
            ev,
        ]

    def _goal(self, msg: PositionGoal, _name: str) -> list[Out]:
        t = msg.header.stamp_ns
        return [self._scene(goal_entity(msg)), self._event(t, events.goal_event(msg), "goal")]

    def _sensor_tf(self, sensor_pose: Pose3D, frame: str, stamp_ns: int) -> list[Out]:
        if self._pose is None:
            return []  # no robot pose yet: the mount cannot be known
        translation, rotation = mount(self._pose, sensor_pose)
        return [self._tf(frame_transform(stamp_ns, BASE_FRAME, frame, translation, rotation))]

    def _scan(self, msg: LaserScan, name: str) -> list[Out]:
        frame = SENSOR_FRAMES[(keys.SCAN.producer, name)]
        return [
            *self._sensor_tf(msg.sensor_pose, frame, msg.header.stamp_ns),
            Out(self.topic("lidar/scan"), "foxglove.LaserScan", laser_scan(msg, frame)),
        ]

    def _cloud(self, msg: PointCloud, name: str) -> list[Out]:
        frame = SENSOR_FRAMES[(keys.CLOUD.producer, name)]
        topic = self.topic("depth/cloud" if frame == "depth" else "lidar/cloud")
        return [
            *self._sensor_tf(msg.sensor_pose, frame, msg.header.stamp_ns),
            Out(topic, "foxglove.PointCloud", point_cloud(msg, frame)),
        ]

    def _status(self, msg: ControllerStatus, _name: str) -> list[Out]:
        who = msg.controller or "controller"
        if self._states.get(who) == msg.state:
            return []
        self._states[who] = msg.state
        return [self._event(msg.header.stamp_ns, events.status_event(msg), who)]

    def _contact(self, msg: ContactEvent, _name: str) -> list[Out]:
        return [self._event(msg.header.stamp_ns, events.contact_event(msg), "sim")]


# --------------------------------------------------------------------------- schemas
def _obj(title: str, props: dict[str, JsonDict], required: list[str] | None = None) -> JsonDict:
    return {
        "title": title,
        "type": "object",
        "properties": props,
        "required": list(props) if required is None else required,
    }


_NUM: Final = {"type": "number"}
_INT: Final = {"type": "integer"}
_STR: Final = {"type": "string"}
_BOOL: Final = {"type": "boolean"}
_B64: Final = {"type": "string", "contentEncoding": "base64"}
_TIME: Final = _obj("time", {"sec": _INT, "nsec": _INT})
_DURATION: Final = _obj("duration", {"sec": _INT, "nsec": _INT})
_VEC3: Final = _obj("foxglove.Vector3", {"x": _NUM, "y": _NUM, "z": _NUM})
_QUAT: Final = _obj("foxglove.Quaternion", {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM})
_POSE: Final = _obj("foxglove.Pose", {"position": _VEC3, "orientation": _QUAT})
_COLOR: Final = _obj("foxglove.Color", {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM})
_FIELD: Final = _obj("foxglove.PackedElementField", {"name": _STR, "offset": _INT, "type": _INT})


def _array(items: JsonDict) -> JsonDict:
    return {"type": "array", "items": items}


_TRANSFORM: Final = _obj(
    "foxglove.FrameTransform",
    {
        "timestamp": _TIME,
        "parent_frame_id": _STR,
        "child_frame_id": _STR,
        "translation": _VEC3,
        "rotation": _QUAT,
    },
)
_CYLINDER: Final = _obj(
    "foxglove.CylinderPrimitive",
    {"pose": _POSE, "size": _VEC3, "bottom_scale": _NUM, "top_scale": _NUM, "color": _COLOR},
)
_LINE: Final = _obj(
    "foxglove.LinePrimitive",
    {
        "type": _INT,
        "pose": _POSE,
        "thickness": _NUM,
        "scale_invariant": _BOOL,
        "points": _array(_obj("foxglove.Point3", {"x": _NUM, "y": _NUM, "z": _NUM})),
        "color": _COLOR,
        "colors": _array(_COLOR),
        "indices": _array(_INT),
    },
)
_ANY_ARRAY: Final = {"type": "array"}
_ENTITY: Final = _obj(
    "foxglove.SceneEntity",
    {
        "timestamp": _TIME,
        "frame_id": _STR,
        "id": _STR,
        "lifetime": _DURATION,
        "frame_locked": _BOOL,
        "metadata": _array(_obj("foxglove.KeyValuePair", {"key": _STR, "value": _STR})),
        "arrows": _ANY_ARRAY,
        "cubes": _ANY_ARRAY,
        "spheres": _ANY_ARRAY,
        "cylinders": _array(_CYLINDER),
        "lines": _array(_LINE),
        "triangles": _ANY_ARRAY,
        "texts": _ANY_ARRAY,
        "models": _ANY_ARRAY,
    },
)

# The JSON schemas written into the MCAP schema records: Foxglove picks the renderer by the
# schema name and reads `contentEncoding: base64` to turn `data` strings back into bytes. They
# describe the fields this module writes; tests validate every message against Foxglove's own.
SCHEMAS: Final[dict[str, JsonDict]] = {
    "foxglove.FrameTransforms": _obj(
        "foxglove.FrameTransforms", {"transforms": _array(_TRANSFORM)}
    ),
    "foxglove.PoseInFrame": _obj(
        "foxglove.PoseInFrame", {"timestamp": _TIME, "frame_id": _STR, "pose": _POSE}
    ),
    "foxglove.PosesInFrame": _obj(
        "foxglove.PosesInFrame", {"timestamp": _TIME, "frame_id": _STR, "poses": _array(_POSE)}
    ),
    "foxglove.Grid": _obj(
        "foxglove.Grid",
        {
            "timestamp": _TIME,
            "frame_id": _STR,
            "pose": _POSE,
            "column_count": _INT,
            "cell_size": _obj("foxglove.Vector2", {"x": _NUM, "y": _NUM}),
            "row_stride": _INT,
            "cell_stride": _INT,
            "fields": _array(_FIELD),
            "data": _B64,
        },
    ),
    "foxglove.LaserScan": _obj(
        "foxglove.LaserScan",
        {
            "timestamp": _TIME,
            "frame_id": _STR,
            "pose": _POSE,
            "start_angle": _NUM,
            "end_angle": _NUM,
            "ranges": _array(_NUM),
            "intensities": _array(_NUM),
        },
    ),
    "foxglove.PointCloud": _obj(
        "foxglove.PointCloud",
        {
            "timestamp": _TIME,
            "frame_id": _STR,
            "pose": _POSE,
            "point_stride": _INT,
            "fields": _array(_FIELD),
            "data": _B64,
        },
    ),
    "foxglove.SceneUpdate": _obj(
        "foxglove.SceneUpdate",
        {
            "deletions": _array(
                _obj("foxglove.SceneEntityDeletion", {"timestamp": _TIME, "type": _INT, "id": _STR})
            ),
            "entities": _array(_ENTITY),
        },
    ),
    "foxglove.Log": _obj(
        "foxglove.Log",
        {
            "timestamp": _TIME,
            "level": _INT,
            "message": _STR,
            "name": _STR,
            "file": _STR,
            "line": _INT,
        },
    ),
}
