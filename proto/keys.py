"""The one place that spells key expressions: `footpath/<robot>/<producer>/<topic>`.

Every chunk is a single `[a-z0-9_]+` word. A `Topic` binds a producer and a topic name to the
message type carried there, so a subscriber (or the recorder) can decode any key strictly into
its registered type, and declares how it is delivered: latched or not (the last sample kept on
the bus for late joiners, by its publisher and by the router's store), `reliable` (Zenoh's
BLOCK congestion control: a slow link slows the publisher, nothing is dropped) or `sensor`
(DROP in real time, like ROS's sensor QoS, BLOCK in lockstep and speed runs), its priority,
recorded or not,
and which security roles may publish it (none named = any member). Which node publishes and
subscribes to what is declared in `proto.graph`. Diagnostics use the topic name `diagnostics`
under any producer, lockstep acknowledgements `ack` under each participant, and liveliness
tokens use `alive`; all three are spelled here too.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Final, Literal

from proto.messages import (
    CircleSet,
    Clock,
    ContactEvent,
    ControllerStatus,
    CostGrid,
    Diagnostics,
    Footstep,
    FootstepPlan,
    GoalStatus,
    HeightGrid,
    LaserScan,
    LockstepAck,
    LockstepStatus,
    LockstepStep,
    Message,
    OccupancyGrid,
    Odometry,
    Path,
    PeopleState,
    PlanReply,
    PlanRequest,
    PointCloud,
    PositionGoal,
    VelocityCommand,
    WalkerState,
)

ROOT: Final = "footpath"
DEFAULT_ROBOT: Final = "digit"
_CHUNK = re.compile(r"^[a-z0-9_]+$")


class KeyExprError(ValueError):
    """A key expression or one of its chunks is not of footpath's form."""


def check_chunk(chunk: str, what: str = "chunk") -> str:
    """Return `chunk` if it is a valid single key chunk, else raise `KeyExprError`."""
    if not _CHUNK.match(chunk):
        raise KeyExprError(f"{what} {chunk!r} must be one or more of [a-z0-9_]")
    return chunk


Delivery = Literal["reliable", "sensor"]
# Zenoh priority: each level has its own transmission queue, so bulk samples (point clouds)
# queued on a busy link never crowd out the clock and pose, which a drop would lose.
Priority = Literal["data_high", "data", "data_low"]
ClockMode = Literal["realtime", "speed", "lockstep"]


@dataclass(frozen=True)
class Topic:
    """A producer/topic pair, the message type its samples carry, and its delivery."""

    producer: str
    name: str
    type: type[Message]
    latched: bool = False  # last sample kept for late joiners (publisher and router store)
    delivery: Delivery = "reliable"
    recorded: bool = True  # the recorder writes it to MCAP
    publishers: tuple[str, ...] = ()  # security roles allowed to publish; () = any member
    priority: Priority = "data"

    def key(self, robot: str = DEFAULT_ROBOT) -> str:
        return f"{ROOT}/{check_chunk(robot, 'robot')}/{self.producer}/{self.name}"

    def drops(self, clock_mode: ClockMode) -> bool:
        """Whether samples are dropped rather than block the publisher under congestion."""
        return self.delivery == "sensor" and clock_mode == "realtime"

    def pattern(self) -> str:
        """Key expression of this topic for every robot."""
        return f"{ROOT}/*/{self.producer}/{self.name}"


@dataclass(frozen=True)
class Service:
    """A queryable: requests of `request` type answered with `reply` type."""

    producer: str
    name: str
    request: type[Message]
    reply: type[Message]

    def key(self, robot: str = DEFAULT_ROBOT) -> str:
        return f"{ROOT}/{check_chunk(robot, 'robot')}/{self.producer}/{self.name}"


# Simulator
CLOCK = Topic("sim", "clock", Clock, delivery="sensor", priority="data_high")
POSE = Topic("sim", "pose", Odometry, delivery="sensor", priority="data_high")
SCAN = Topic("sim", "scan", LaserScan, delivery="sensor")
CLOUD = Topic("sim", "cloud", PointCloud, delivery="sensor", priority="data_low")
# forward-down depth camera
DEPTH = Topic("sim", "depth", PointCloud, delivery="sensor", priority="data_low")
CONTACT = Topic("sim", "contact", ContactEvent, delivery="sensor")
GOTO_STATUS = Topic("sim", "goto_status", ControllerStatus, latched=True, delivery="sensor")
FOOTSTEP = Topic("sim", "footstep", Footstep, delivery="sensor")  # every touchdown
WALKER = Topic("sim", "walker", WalkerState, delivery="sensor")  # gait, capture point, stop
PEOPLE = Topic("sim", "people", PeopleState, delivery="sensor")  # worlds with people only
# Lockstep barrier (`services.runtime.lockstep`): the step every participant takes, and the
# barrier's state (who it waits for, who is past its timeout), latched for late readers.
STEP = Topic("sim", "step", LockstepStep, priority="data_high")
LOCKSTEP = Topic("sim", "lockstep", LockstepStatus, latched=True)
# Mapper
GRID = Topic("mapper", "grid", OccupancyGrid, latched=True)
COSTMAP = Topic("mapper", "costmap", CostGrid, latched=True)
CIRCLES = Topic("mapper", "circles", CircleSet, latched=True)
HEIGHT = Topic("mapper", "height", HeightGrid, latched=True)
# Planner
PATH = Topic("planner", "path", Path, latched=True, publishers=("cli", "planner"))
# Goal answers (accepted, refused, failed): never on the path key, which holds only the plan
# being followed. Latched, so a late reader learns how its goal was answered.
GOAL_STATUS = Topic("planner", "goal_status", GoalStatus, latched=True, publishers=("planner",))
PLAN = Service("planner", "plan", PlanRequest, PlanReply)
# The soles planned along the path (latched beside it), from the feet where they stand.
FOOTSTEP_PLAN = Topic("planner", "footsteps", FootstepPlan, latched=True, publishers=("planner",))
# Controller
CMD_VEL = Topic("controller", "cmd_vel", VelocityCommand, publishers=("controller",))
CONTROLLER_STATUS = Topic("controller", "status", ControllerStatus)
# The footstep plan the walker executes (robots on footstep plans, `command_interface`): the
# planner's, streamed by the controller; its velocity commands then only say go or stop.
FOOTSTEP_CMD = Topic("controller", "footsteps", FootstepPlan, publishers=("controller",))
# Collision monitor: the controller's commands, gated by the raw scan (what the walker obeys)
MONITOR_CMD_VEL = Topic("monitor", "cmd_vel", VelocityCommand, publishers=("monitor",))
# Navigation requests from users (CLI, mission runner)
GOAL = Topic("nav", "goal", PositionGoal, latched=True, publishers=("cli", "planner"))
# Straight-line walk executed by the simulator: it moves the robot, so it is guarded as goals are.
GOTO = Topic("nav", "goto", PositionGoal, publishers=("cli", "planner"))

TOPICS: Final[tuple[Topic, ...]] = (
    CLOCK,
    POSE,
    SCAN,
    CLOUD,
    DEPTH,
    CONTACT,
    GOTO_STATUS,
    FOOTSTEP,
    WALKER,
    PEOPLE,
    STEP,
    LOCKSTEP,
    GRID,
    COSTMAP,
    CIRCLES,
    HEIGHT,
    PATH,
    GOAL_STATUS,
    FOOTSTEP_PLAN,
    CMD_VEL,
    CONTROLLER_STATUS,
    FOOTSTEP_CMD,
    MONITOR_CMD_VEL,
    GOAL,
    GOTO,
)
SERVICES: Final[tuple[Service, ...]] = (PLAN,)

DIAGNOSTICS_NAME: Final = "diagnostics"
ACK_NAME: Final = "ack"
ALIVE_NAME: Final = "alive"
_BY_SUFFIX: Final[dict[tuple[str, str], type[Message]]] = {
    (t.producer, t.name): t.type for t in TOPICS
}


def diagnostics(producer: str) -> Topic:
    """The diagnostics topic of one service (1 Hz; dropped rather than block, in any mode)."""
    return Topic(check_chunk(producer, "service"), DIAGNOSTICS_NAME, Diagnostics, delivery="sensor")


def ack(producer: str) -> Topic:
    """The lockstep acknowledgements of one participant (every one kept, in any mode)."""
    return Topic(check_chunk(producer, "service"), ACK_NAME, LockstepAck, priority="data_high")


def ack_pattern(robot: str = DEFAULT_ROBOT) -> str:
    """Key expression of every participant's acknowledgements."""
    return f"{ROOT}/{check_chunk(robot, 'robot')}/*/{ACK_NAME}"


def alive_key(robot: str, service: str) -> str:
    """The liveliness token key of one running service."""
    return f"{ROOT}/{check_chunk(robot, 'robot')}/{check_chunk(service, 'service')}/{ALIVE_NAME}"


def alive_pattern(robot: str = "*") -> str:
    """Liveliness key expression matching every service of `robot` (`*` = every robot)."""
    return f"{ROOT}/{robot}/*/{ALIVE_NAME}"


def everything(robot: str = "*") -> str:
    """Key expression matching every footpath sample of `robot` (`*` = all robots)."""
    return f"{ROOT}/{robot}/**" if robot != "*" else f"{ROOT}/**"


@dataclass(frozen=True)
class ParsedKey:
    robot: str
    producer: str
    name: str


def parse(key: str) -> ParsedKey:
    """Split a concrete key into robot, producer and topic; raise `KeyExprError` if malformed."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != ROOT:
        raise KeyExprError(f"key {key!r} is not of the form {ROOT}/<robot>/<producer>/<topic>")
    for part, what in zip(parts[1:], ("robot", "producer", "topic"), strict=True):
        check_chunk(part, what)
    return ParsedKey(parts[1], parts[2], parts[3])


def type_for_key(key: str) -> type[Message]:
    """The message type registered for a concrete key; raise `KeyExprError` if none is."""
    p = parse(key)
    if p.name == DIAGNOSTICS_NAME:
        return Diagnostics
    if p.name == ACK_NAME:
        return LockstepAck
    try:
        return _BY_SUFFIX[(p.producer, p.name)]
    except KeyError:
        raise KeyExprError(f"no message type is registered for key {key!r}") from None


def remap_robot(key: str, robot: str) -> str:
    """The same key for another robot id (used by replay's --robot)."""
    p = parse(key)
    return f"{ROOT}/{check_chunk(robot, 'robot')}/{p.producer}/{p.name}"
