"""Every message footpath sends between processes, as msgspec Structs.

Conventions (docs/design.md): SI units; frames `map` (world, x east, y north, yaw CCW from +x) and
`base` (robot body, x forward, y left). Grids are row-major with row 0 at the bottom (y up) and
`origin` the world pose of cell (0, 0)'s outer corner, like ROS `nav_msgs/OccupancyGrid`.
Occupancy values follow ROS (-1 unknown, 0..100); costs follow Nav2 (0 free .. 252 graded,
253 inscribed, 254 lethal, 255 unknown).

Every float field must be finite: `Message.__post_init__` rejects NaN and inf both when a
message is built in Python and when one is decoded from the wire (msgspec runs `__post_init__`
on decode and turns the error into a `ValidationError`). Sensor arrays (`LaserScan.ranges`) are
the one place where non-finite values are legal data; they live inside packed `Array`s.
"""

from __future__ import annotations

import math
from typing import Annotated, ClassVar, Final, Literal

import msgspec
import numpy as np
import numpy.typing as npt

from proto.arrays import Array

# Nav2 cost values (nav2_costmap_2d/cost_values.hpp).
FREE_SPACE = 0
MAX_GRADED_COST = 252
INSCRIBED_INFLATED_OBSTACLE = 253
LETHAL_OBSTACLE = 254
NO_INFORMATION = 255

# ROS occupancy values.
OCC_UNKNOWN = -1
OCC_FREE = 0
OCC_OCCUPIED = 100

NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]
Positive = Annotated[float, msgspec.Meta(gt=0.0)]
Count = Annotated[int, msgspec.Meta(ge=0)]


class NonFiniteError(ValueError):
    """A float field that must be finite holds NaN or inf."""


class Message(msgspec.Struct, kw_only=True, frozen=True, forbid_unknown_fields=True):
    """Base of every footpath message: all float fields are checked to be finite.

    Unknown fields are refused, so a sample of another type (or a made-up map) never decodes
    as a message full of defaults; fields a message needs to mean anything have no default.
    """

    def __post_init__(self) -> None:
        cls = type(self)
        names = _FLOAT_FIELDS.get(cls)
        if names is None:
            names = _FLOAT_FIELDS[cls] = _float_fields(cls)
        for name in names:
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise NonFiniteError(f"field {name!r} must be finite, got {value}")


# Per message type, the fields that hold a float (or an optional one): checked on every decode,
# so they are worked out once per type rather than by inspecting every field every time.
_FLOAT_FIELDS: dict[type, tuple[str, ...]] = {}


def _float_fields(cls: type) -> tuple[str, ...]:
    info = msgspec.inspect.type_info(cls)
    assert isinstance(info, msgspec.inspect.StructType)

    def is_float(t: msgspec.inspect.Type) -> bool:
        if isinstance(t, msgspec.inspect.UnionType):
            return any(is_float(x) for x in t.types)
        return isinstance(t, msgspec.inspect.FloatType)

    return tuple(f.name for f in info.fields if is_float(f.type))


class Header(Message, frozen=True, kw_only=True):
    """Who sent a message and when."""

    stamp_ns: Count = 0  # time on the stack's clock (simulation or wall), ns
    frame_id: str = "map"  # frame of the message's coordinates
    seq: Count = 0  # per-publisher sequence number, starts at 0


class Pose2D(Message, frozen=True, kw_only=True):
    """A planar pose in the `map` frame."""

    x: float = 0.0  # m
    y: float = 0.0  # m
    yaw: float = 0.0  # rad, CCW from +x


class Pose3D(Message, frozen=True, kw_only=True):
    """A sensor pose in the `map` frame (roll, pitch, yaw applied as Rz·Ry·Rx)."""

    x: float = 0.0  # m
    y: float = 0.0  # m
    z: float = 0.0  # m, above the floor
    roll: float = 0.0  # rad
    pitch: float = 0.0  # rad
    yaw: float = 0.0  # rad


class Odometry(Message, frozen=True, kw_only=True):
    """The robot's pose in `map` and its velocity in `base` (ground truth in simulation)."""

    header: Header = msgspec.field(default_factory=Header)
    x: float  # m, map frame
    y: float  # m, map frame
    yaw: float  # rad, map frame
    vx: float = 0.0  # m/s, base frame (forward)
    vy: float = 0.0  # m/s, base frame (left)
    wz: float = 0.0  # rad/s, yaw rate


class VelocityCommand(Message, frozen=True, kw_only=True):
    """A body-frame velocity command, like Digit's `action-move`."""

    header: Header = msgspec.field(default_factory=lambda: Header(frame_id="base"))
    vx: float = 0.0  # m/s forward
    vy: float = 0.0  # m/s left
    wz: float = 0.0  # rad/s, CCW


PlannerName = Literal[
    "astar",
    "astar_thesis",
    "rrt",
    "rrtstar",
    "rrtconnect",
    "informed_rrtstar",
    "bitstar",
    "prmstar",
]


class PositionGoal(Message, frozen=True, kw_only=True):
    """A target position, like Digit's `action-goto`: reach (x, y) and optionally a heading."""

    header: Header = msgspec.field(default_factory=Header)
    goal_id: str = ""  # chosen by the sender; echoed in paths and statuses
    x: float  # m, map frame
    y: float  # m, map frame
    yaw: float | None = None  # rad; None = any final heading
    position_tolerance_m: Positive = 0.25
    yaw_tolerance_rad: Positive = 0.25
    planner: PlannerName = "astar"


class LaserScan(Message, frozen=True, kw_only=True):
    """A planar scan; beam i points at `angle_min_rad + i*angle_increment_rad` in the sensor frame.

    `ranges` is float32 (N,), m. A value outside [range_min_m, range_max_m], NaN or inf means
    no valid return for that beam (a max-range reading, `range_max_m` or more, means no hit).
    """

    header: Header = msgspec.field(default_factory=Header)
    sensor_pose: Pose3D = msgspec.field(default_factory=Pose3D)  # map frame, at capture time
    angle_min_rad: float = 0.0
    angle_increment_rad: float = 0.0
    range_min_m: NonNegative = 0.0
    range_max_m: Positive = 20.0
    ranges: Array


class PointCloud(Message, frozen=True, kw_only=True):
    """A 3D point cloud, float32 (N, 3) in the sensor frame (x forward, y left, z up), m."""

    header: Header = msgspec.field(default_factory=Header)
    sensor_pose: Pose3D = msgspec.field(default_factory=Pose3D)  # map frame, at capture time
    points: Array


class OccupancyGrid(Message, frozen=True, kw_only=True):
    """Occupancy, int8 (height, width), row 0 at the bottom; -1 unknown, 0..100 probability."""

    header: Header = msgspec.field(default_factory=Header)
    resolution_m: Positive = 0.05  # cell edge, m
    origin: Pose2D = msgspec.field(default_factory=Pose2D)  # map pose of cell (0,0)'s corner
    data: Array


HEIGHT_UNIT_M: Final = 0.01  # HeightGrid cells count centimetres


class HeightGrid(Message, frozen=True, kw_only=True):
    """Obstacle heights, uint8 (height, width) in centimetres, same geometry as `OccupancyGrid`
    (and the same extent as the mapper's grid): the top (above the floor) of the highest
    occupied voxel of each cell's column within the obstacle band `[band_min_m, band_max_m]`;
    0 where the column holds no occupied voxel. Voxels are `voxel_m` tall, so a top is exact
    to a voxel; `heights_m()` and `encode_heights()` convert."""

    header: Header = msgspec.field(default_factory=Header)
    resolution_m: Positive = 0.05  # cell edge, m
    origin: Pose2D = msgspec.field(default_factory=Pose2D)  # map pose of cell (0,0)'s corner
    data: Array  # uint8, cm
    band_min_m: NonNegative = 0.0  # m above the floor: lowest voxel's bottom
    band_max_m: NonNegative = 0.0  # m above the floor: highest voxel's top
    voxel_m: Positive = 0.05  # voxel height, m
    source_stamp_ns: Count = 0  # stamp of the occupancy grid this column set projects to

    def heights_m(self) -> npt.NDArray[np.float32]:
        """The heights in metres, float32 (height, width)."""
        cm = self.data.to_numpy((None, None)).astype(np.float64)
        return (cm * HEIGHT_UNIT_M).astype(np.float32)

    @staticmethod
    def encode_heights(heights_m: npt.ArrayLike) -> Array:
        """Heights in metres (2-D) as the message's uint8 centimetres (rounded; at most 2.55 m)."""
        h = np.asarray(heights_m, dtype=np.float64)
        if h.ndim != 2:
            raise ValueError(f"heights must be 2-D, got shape {h.shape}")
        cm = np.rint(np.clip(h, 0.0, 255 * HEIGHT_UNIT_M) / HEIGHT_UNIT_M).astype(np.uint8)
        return Array.from_numpy(np.ascontiguousarray(cm), dtype="|u1")


class CostGrid(Message, frozen=True, kw_only=True):
    """Nav2 costs, uint8 (height, width), same geometry conventions as `OccupancyGrid`."""

    header: Header = msgspec.field(default_factory=Header)
    resolution_m: Positive = 0.05
    origin: Pose2D = msgspec.field(default_factory=Pose2D)
    data: Array
    source_stamp_ns: Count = 0  # stamp of the occupancy grid this was computed from
    method: str = "inflation"  # "inflation" (metric, Nav2) or "layers" (thesis boundary layers)


class CircleSet(Message, frozen=True, kw_only=True):
    """Obstacles as circles (the continuous C-space): centres float64 (N, 2), radii float64 (N,).

    A configuration is strictly safe when its distance to every circle edge is at least
    `margin_m`.
    """

    header: Header = msgspec.field(default_factory=Header)
    centers: Array  # m, map frame
    radii: Array  # m
    margin_m: NonNegative  # the robot's safety margin the mapper built this for
    source_stamp_ns: Count = 0
    method: str = "cover"  # "thesis" (Algorithm 1) or "cover"
    bounds: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # xmin, ymin, xmax, ymax, m


PathStatus = Literal[
    "ok",
    "no_path",
    "start_in_collision",
    "goal_in_collision",
    "timeout",
    "invalid_request",
    "no_footholds",  # the footstep planner found no admissible soles to the goal
]


class Path(Message, frozen=True, kw_only=True):
    """A planned path and how it was found; `waypoints` float64 (N, 2), m, map frame."""

    header: Header = msgspec.field(default_factory=Header)
    goal_id: str = ""
    status: PathStatus = "ok"
    message: str = ""  # human-readable reason when status != "ok"
    planner: str = ""
    waypoints: Array
    cost: NonNegative = 0.0  # planner's objective value
    length_m: NonNegative = 0.0
    planning_time_ms: NonNegative = 0.0
    iterations: Count = 0
    min_clearance_m: float = 0.0  # least distance from the path to an obstacle edge


GoalState = Literal["accepted", "refused", "blocked", "failed"]


class GoalStatus(Message, frozen=True, kw_only=True):
    """The planner's answer to a goal, as an action server answers: `accepted` (its plan is on
    the path key, being followed), `refused` (it cannot be planned: the goal is not taken up and
    the robot goes on with the plan it follows, if any; the path key is not touched),
    `blocked` (the goal being followed cannot be planned now, e.g. a person stands in the only
    way: the path key holds an explicit no-plan for it and the robot stops, and the planner
    keeps trying for its patience, `[planner] blocked_patience_s` of stack time, before it
    gives up) or `failed` (the goal cannot be planned any more, for good: the path key holds an
    explicit no-plan, the robot stops and the planner drops the goal). `status` is the
    planner's status ("ok" when accepted); the figures describe the accepted plan."""

    header: Header = msgspec.field(default_factory=Header)
    goal_id: str = ""
    state: GoalState = "accepted"
    status: PathStatus = "ok"
    message: str = ""  # human-readable reason when not accepted
    planner: str = ""
    length_m: NonNegative = 0.0
    planning_time_ms: NonNegative = 0.0
    waypoints: Count = 0
    min_clearance_m: float = 0.0


class PlanRequest(Message, frozen=True, kw_only=True):
    """Ask the planner's queryable for a path between two points (offline or for another client)."""

    header: Header = msgspec.field(default_factory=Header)
    request_id: str = ""
    start: Pose2D = msgspec.field(default_factory=Pose2D)
    goal: Pose2D = msgspec.field(default_factory=Pose2D)
    planner: PlannerName = "astar"
    margin_m: NonNegative | None = None  # None = the planner's configured margin
    seed: Count = 0
    time_limit_s: Positive = 1.0
    max_iterations: Count = 0  # 0 = no iteration budget (time only)


class PlanReply(Message, frozen=True, kw_only=True):
    """The planner's answer to a `PlanRequest`."""

    header: Header = msgspec.field(default_factory=Header)
    request_id: str = ""
    path: Path


ControllerState = Literal["idle", "following", "reached", "blocked", "stopped_by_gate"]


class ControllerStatus(Message, frozen=True, kw_only=True):
    """What a path follower (the controller, or the simulator's goto walker) is doing."""

    header: Header = msgspec.field(default_factory=Header)
    state: ControllerState = "idle"
    goal_id: str = ""
    controller: str = ""
    message: str = ""
    waypoint_index: Count = 0
    cross_track_m: float = 0.0  # signed distance from the path, m (left positive)
    heading_error_rad: float = 0.0
    distance_to_goal_m: NonNegative = 0.0


ClockMode = Literal["realtime", "speed", "lockstep", "wall"]


class Clock(Message, frozen=True, kw_only=True):
    """The stack's time, published by the simulator (`header.stamp_ns` is the current time)."""

    header: Header = msgspec.field(default_factory=Header)
    mode: ClockMode = "realtime"
    speed_factor: Positive = 1.0  # simulated seconds per wall second requested
    step: Count = 0  # control periods advanced so far


class LockstepStep(Message, frozen=True, kw_only=True):
    """The simulator's lockstep barrier: period `step` begins at `header.stamp_ns`.

    Every name in `participants` takes in exactly the samples `released` lists (per key, up
    to and including that sequence number: the simulator's own for this instant and what the
    participants published for the step before), runs its timers at this time, and answers
    with a `LockstepAck` of the same step; the simulator advances only when all have. Step -1
    is the join: nothing is released, every participant answers once it is subscribed.
    `services.runtime.lockstep` holds the rules."""

    header: Header = msgspec.field(default_factory=Header)
    step: Annotated[int, msgspec.Meta(ge=-1)] = 0
    period_ns: Count = 0
    participants: tuple[str, ...] = ()
    released: dict[str, Annotated[int, msgspec.Meta(ge=-1)]] = msgspec.field(
        default_factory=dict
    )  # key -> last sequence number to take in (-1: nothing published there yet)


class LockstepAck(Message, frozen=True, kw_only=True):
    """A participant has finished a lockstep step: what it published up to now, per key (the
    sequence number of its last sample, -1 for none), and whether it leaves the barrier."""

    header: Header = msgspec.field(default_factory=Header)
    step: Annotated[int, msgspec.Meta(ge=-1)] = 0
    participant: str = ""
    outputs: dict[str, Annotated[int, msgspec.Meta(ge=-1)]] = msgspec.field(default_factory=dict)
    leave: bool = False


class LockstepStatus(Message, frozen=True, kw_only=True):
    """The barrier's state as the simulator sees it, published when it changes: who it is
    waiting for, and which participants are past their timeout (a run with one failed)."""

    header: Header = msgspec.field(default_factory=Header)
    step: Annotated[int, msgspec.Meta(ge=-1)] = 0
    participants: tuple[str, ...] = ()
    waiting_for: tuple[str, ...] = ()
    failed: tuple[str, ...] = ()  # past their timeout, not back
    message: str = ""


class ContactEvent(Message, frozen=True, kw_only=True):
    """The robot's body touched an obstacle."""

    header: Header = msgspec.field(default_factory=Header)
    x: float = 0.0  # m, contact point, map frame
    y: float = 0.0
    other: str = ""  # name of the obstacle geom
    depth_m: float = 0.0  # penetration depth (positive = overlap)
    part: str = ""  # robot part: body (cylinder), pelvis, torso, {left,right}_{thigh,shin,foot}
    z: float = 0.0  # m, contact point height above the floor


FootSide = Literal["left", "right"]


class Footstep(Message, frozen=True, kw_only=True):
    """A sole's touchdown (stepping walker), map frame; the stamp is the touchdown time."""

    header: Header = msgspec.field(default_factory=Header)
    side: FootSide
    x: float  # m, sole centre
    y: float  # m
    yaw: float  # rad
    length_m: Positive = 0.2  # sole size along its heading
    width_m: Positive = 0.1


class FootstepPlan(Message, frozen=True, kw_only=True):
    """The footsteps planned along the path being followed (map frame), or why none could be
    (`status`, `message`): each sole's side (uint8 (N,): 0 left, 1 right), centre and heading
    (`poses`, float64 (N, 3): x, y in m, yaw in rad) and planned touchdown (`times_s`, float64
    (N,): s after the plan's start), in walking order."""

    header: Header = msgspec.field(default_factory=Header)
    goal_id: str = ""
    status: PathStatus = "ok"
    message: str = ""
    sides: Array
    poses: Array
    times_s: Array
    method: str = ""  # how it was found: follow, lattice or follow+lattice
    planning_time_ms: NonNegative = 0.0
    length_m: Positive = 0.2  # sole size along its heading
    width_m: Positive = 0.1


class PersonPose(Message, frozen=True, kw_only=True):
    """One person of the world: where their body stands (map frame)."""

    name: str
    x: float  # m, body centre
    y: float  # m
    yaw: float  # rad, walking direction
    radius_m: Positive


class PeopleState(Message, frozen=True, kw_only=True):
    """Where the world's people are (the simulator's ground truth, map frame)."""

    header: Header = msgspec.field(default_factory=Header)
    people: list[PersonPose]


WalkerKind = Literal["stepping", "cylinder"]  # the simulator's robot models (`sim.core`)


class WalkerState(Message, frozen=True, kw_only=True):
    """The gait now and what stopping would take (map frame, SI units)."""

    header: Header = msgspec.field(default_factory=Header)
    walker: WalkerKind
    mode: str  # stepping: standing | starting | walking; cylinder: standing | walking
    stance: Literal["left", "right", "double", "none"]
    capture_x: float  # m, instantaneous capture point CoM + v / omega
    capture_y: float  # m
    stop_distance_m: NonNegative  # farthest the pelvis gets if it stops now
    rest_x: float  # m, where it would come to rest
    rest_y: float  # m
    step_phase: NonNegative = 0.0  # 0..1 through the current step
    # The swing sole now (stance left or right; zeros otherwise): centre, height, yaw
    swing_x: float = 0.0  # m
    swing_y: float = 0.0  # m
    swing_z_m: NonNegative = 0.0  # sole's underside above the floor
    swing_yaw: float = 0.0  # rad
    # The footstep plan being walked (robots on footstep plans): none | executing | done |
    # aborted (a capture stop, or a plan the walker could not hold), and its touchdowns left.
    footstep_status: Literal["none", "executing", "done", "aborted"] = "none"
    steps_left: Count = 0


DiagnosticLevel = Literal["ok", "warn", "error"]


class Diagnostics(Message, frozen=True, kw_only=True):
    """Per-service health, published at 1 Hz: rates and counters per key expression."""

    header: Header = msgspec.field(default_factory=Header)
    service: str = ""
    level: DiagnosticLevel = "ok"
    message: str = ""
    uptime_s: NonNegative = 0.0
    rates_hz: dict[str, float] = msgspec.field(default_factory=dict)  # received + published
    received: dict[str, int] = msgspec.field(default_factory=dict)
    published: dict[str, int] = msgspec.field(default_factory=dict)
    decode_errors: dict[str, int] = msgspec.field(default_factory=dict)
    dropped: dict[str, int] = msgspec.field(default_factory=dict)  # overwritten in ring buffers
    values: dict[str, float] = msgspec.field(default_factory=dict)  # service-specific figures

    _finite_dicts: ClassVar[tuple[str, ...]] = ("rates_hz", "values")

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in self._finite_dicts:
            for key, value in getattr(self, name).items():
                if not math.isfinite(value):
                    raise NonFiniteError(f"{name}[{key!r}] must be finite, got {value}")


ALL_MESSAGES: tuple[type[Message], ...] = (
    Header,
    Pose2D,
    Pose3D,
    Odometry,
    VelocityCommand,
    PositionGoal,
    LaserScan,
    PointCloud,
    OccupancyGrid,
    CostGrid,
    CircleSet,
    Path,
    PlanRequest,
    PlanReply,
    ControllerStatus,
    Clock,
    LockstepStep,
    LockstepAck,
    LockstepStatus,
    ContactEvent,
    Diagnostics,
)
