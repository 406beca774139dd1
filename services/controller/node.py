"""The controller process: follows planned paths and publishes gated velocity commands.

    python -m services.controller [--config STACK.toml] [--set controller=heading_pd] ...

Subscribes the planner's path (only status "ok" paths are followed; a new path replaces the
old, any other status stops the robot), the simulator's pose, the mapper's cost grid and the
navigation goals (for the final heading and tolerances of the goal a path belongs to), and
the walker's state (its stopping distance, which the gate keeps free ahead).
Publishes a body-frame `VelocityCommand` on every tick of `rate_hz` on the stack clock, even
when idle (zero), stamped with the stack clock, and a `ControllerStatus` with it.

A robot on footstep plans (`RobotSpec.command_interface = "footsteps"`) walks on the soles the
planner lays along the path, not on velocities: the controller streams every footstep plan of
the path it follows to the walker (keys.FOOTSTEP_CMD, the planner's latest, planned from where
the feet stand) and holds while it has none for that path or the latest is a failure (no
footholds: the walker stops rather than step where no sole was checked). It watches the
touchdowns (keys.FOOTSTEP) against the plans it streamed (the last `WATCHED_PLANS`: the
walker may have refused the newest and walk on along the one before): one off every planned
sole of its side by more than `DEVIATION_M` is counted (`footstep_deviations`) and logged, and the
planner's next plan starts from where the feet are (it plans from the touchdowns). Its velocity
commands still go out, gated as ever, and say go or stop: the walker executes the plan while
they are non-zero and makes a capture stop on a zero one (from here, the safety gate or the
collision monitor) as on a stale one.

On the simulator's clock, when a tick fires before the pose of the same period has arrived,
the tick is held until that pose arrives (or `max_defer_s` of wall time passes), so the
command answers the current pose instead of one period ago.

In lockstep the controller is a participant of the simulator's barrier
(`services.runtime.lockstep`, run by its `Node`): each step releases the pose of that instant
and what the planner and mapper had published by the step before, and the tick's command is
its answer. Nothing here depends on it: the same code runs in real time.
"""

from __future__ import annotations

import functools
import logging
import time
from collections import deque
from collections.abc import Sequence

import msgspec
import numpy as np
import numpy.typing as npt
import zenoh

from proto import keys
from proto.messages import (
    ControllerStatus,
    CostGrid,
    Footstep,
    FootstepPlan,
    GoalStatus,
    Header,
    Odometry,
    Path,
    PositionGoal,
    VelocityCommand,
)
from proto.robot import RobotSpec
from services.controller.follower import ControllerName, Decision, Follower, FollowerConfig
from services.controller.gate import CostLookup, GateConfig
from services.controller.geometry import PathError, Pose
from services.controller.goal import GoalConfig
from services.controller.heading_pd import HeadingPDConfig
from services.controller.pursuit import PursuitConfig
from services.runtime.node import Node
from services.runtime.service import service_main

log = logging.getLogger("footpath.controller")

# A touchdown farther than this (m) from every planned sole of its side is off the plan; the
# walker lands exactly on a plan it executes, so this only allows for float round-off.
DEVIATION_M = 1e-3
WATCHED_PLANS = 4


class ControllerConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`[controller]` table of the stack config."""

    controller: ControllerName = "pursuit"  # or "heading_pd" (the thesis controller)
    rate_hz: float = 20.0  # command rate on the stack clock
    max_defer_s: float = 0.02  # wall time a tick may wait for the pose of its own period
    heading_pd: HeadingPDConfig = msgspec.field(default_factory=HeadingPDConfig)
    pursuit: PursuitConfig = msgspec.field(default_factory=PursuitConfig)
    goal: GoalConfig = msgspec.field(default_factory=GoalConfig)
    gate: GateConfig = msgspec.field(default_factory=GateConfig)
    robot: RobotSpec = msgspec.field(default_factory=RobotSpec)  # the `[robot]` table
    # Services whose liveliness token must be up for the robot to move (e.g. the live mapper:
    # without it the map stops following the world). While one is down the robot stops and
    # keeps its path; it walks on when the token is back.
    hold_without: tuple[str, ...] = ()
    # Stop (keeping the path) while the cost grid's content is older than this, in stack
    # seconds from its stamp (the newest sensor data in it) to now: a mapper that has died or
    # fallen behind its sensors must not let the robot walk on an old map. 0 = off (static
    # maps never change, so their age says nothing).
    max_map_age_s: float = 0.0

    def __post_init__(self) -> None:
        if not self.rate_hz > 0.0:
            raise ValueError(f"controller.rate_hz must be positive, got {self.rate_hz}")

    def follower(self) -> FollowerConfig:
        return FollowerConfig(
            controller=self.controller,
            heading_pd=self.heading_pd,
            pursuit=self.pursuit,
            goal=self.goal,
            gate=self.gate,
            robot=self.robot,
        )


class ControllerNode:
    """Wires a `Follower` to the bus."""

    def __init__(self, node: Node, cfg: ControllerConfig) -> None:
        self.node = node
        self.cfg = cfg
        self.follower = Follower(cfg.follower())
        self.pose: Odometry | None = None
        self.goals: dict[str, PositionGoal] = {}
        self._path_id: tuple[int, int, str] | None = None
        self._pending_ns: int | None = None  # tick waiting for the pose of its period
        self._pending_wall = 0.0
        self._period_ns = round(1e9 / cfg.rate_hz)
        self._pose_interval_ns = 0  # stamp spacing of the last two poses
        self.cmd_pub = node.publisher(keys.CMD_VEL, express=True)
        self.status_pub = node.publisher(keys.CONTROLLER_STATUS)
        node.subscribe(keys.POSE, self.on_pose, mode="latest")
        node.subscribe(keys.PATH, self.on_path, mode="queue", depth=16, fetch_latest=True)
        node.subscribe(keys.COSTMAP, self.on_costmap, mode="latest", fetch_latest=True)
        node.subscribe(keys.GOAL, self.on_goal, mode="queue", depth=16)
        node.subscribe(keys.GOAL_STATUS, self.on_goal_status, mode="queue", depth=16)
        node.subscribe(
            keys.WALKER,
            lambda m, k: self.follower.set_stop_distance(m.stop_distance_m),
            mode="latest",
        )
        # Footstep plans: the planner's latest (any goal), and the stamp of the last streamed.
        self.footsteps = cfg.robot.command_interface == "footsteps"
        self.plan: FootstepPlan | None = None
        self._streamed: tuple[int, int] | None = None
        # The soles (sides, poses) of the plans streamed last, that touchdowns are checked on.
        self._watched: deque[tuple[npt.NDArray[np.uint8], npt.NDArray[np.float64]]] = deque(
            maxlen=WATCHED_PLANS
        )
        if self.footsteps:
            self.steps_pub = node.publisher(keys.FOOTSTEP_CMD)
            node.subscribe(keys.FOOTSTEP, self.on_touchdown, mode="queue", depth=64)
            node.subscribe(
                keys.FOOTSTEP_PLAN, self.on_footstep_plan, mode="queue", depth=16,
                fetch_latest=True,
            )  # fmt: skip
        self._map_stamp_ns = 0  # stamp of the latest cost grid
        self._last_state = "idle"
        self._refused_costmap = False
        node.every(1.0 / cfg.rate_hz, self.on_tick)
        node.every(0.005, self.on_wall, wall=True)
        self._alive = dict.fromkeys(cfg.hold_without, False)  # written on Zenoh threads
        self._token_subs = [
            node.session.liveliness().declare_subscriber(
                keys.alive_key(node.robot, name), functools.partial(self._on_token, name),
                history=True,
            )
            for name in cfg.hold_without
        ]  # fmt: skip

    def _on_token(self, name: str, sample: zenoh.Sample) -> None:
        self._alive[name] = sample.kind == zenoh.SampleKind.PUT

    # ------------------------------------------------------------------ inputs
    def on_pose(self, msg: Odometry, key: str) -> None:
        prev = self.pose
        if prev is not None and msg.header.stamp_ns > prev.header.stamp_ns:
            self._pose_interval_ns = msg.header.stamp_ns - prev.header.stamp_ns
        self.pose = msg
        self._answer_pending()

    def on_goal(self, msg: PositionGoal, key: str) -> None:
        self.goals[msg.goal_id] = msg
        while len(self.goals) > 64:
            self.goals.pop(next(iter(self.goals)))
        if msg.goal_id == self.follower.goal_id and self.follower.path is not None:
            self.follower.set_goal_heading(msg.yaw, msg.position_tolerance_m, msg.yaw_tolerance_rad)

    def on_goal_status(self, msg: GoalStatus, key: str) -> None:
        # A refused goal never reaches the path key, and the robot goes on with its plan.
        if msg.state == "refused":
            log.info("goal %r refused: %s", msg.goal_id, msg.message or msg.status)

    def on_path(self, msg: Path, key: str) -> None:
        ident = (msg.header.stamp_ns, msg.header.seq, msg.goal_id)
        if ident == self._path_id:
            return  # the same path again (a latched re-delivery)
        self._path_id = ident
        self._take_path(msg)

    def on_footstep_plan(self, msg: FootstepPlan, key: str) -> None:
        n = msg.sides.shape[0] if msg.sides.shape else 0
        if msg.status == "ok" and (msg.poses.shape != (n, 3) or msg.times_s.shape != (n,)):
            self._refuse_plan(f"footstep plan of shapes {msg.sides.shape}, {msg.poses.shape}")
            return
        self.plan = msg
        self._stream()

    def on_touchdown(self, msg: Footstep, key: str) -> None:
        if not self._watched or self.follower.path is None:
            return
        side = 0 if msg.side == "left" else 1
        mine = np.concatenate([poses[sides == side] for sides, poses in self._watched])
        off = float(np.min(np.hypot(mine[:, 0] - msg.x, mine[:, 1] - msg.y))) if len(mine) else 0.0
        if not len(mine) or off > DEVIATION_M:
            v = self.node.values
            v["footstep_deviations"] = v.get("footstep_deviations", 0.0) + 1
            log.warning(
                "the %s sole touched down at (%.3f, %.3f), %.3f m from every planned one",
                msg.side, msg.x, msg.y, off,
            )  # fmt: skip

    def _refuse_plan(self, why: str) -> None:
        self.node.values["refused_inputs"] = self.node.values.get("refused_inputs", 0.0) + 1
        log.warning("ignoring %s", why)

    def _stream(self) -> None:
        """Send the walker the latest footstep plan if it walks the path being followed and
        has not been sent yet."""
        plan = self.plan
        if (
            plan is None
            or plan.status != "ok"
            or self.follower.path is None
            or plan.goal_id != self.follower.goal_id
        ):
            return
        ident = (plan.header.stamp_ns, plan.header.seq)
        if ident == self._streamed:
            return
        self._streamed = ident
        n = plan.sides.shape[0]
        self._watched.append((plan.sides.to_numpy((n,)), plan.poses.to_numpy((n, 3))))
        now = self.node.clock.now_ns()
        self.steps_pub.put(msgspec.structs.replace(plan, header=Header(stamp_ns=now)))
        self.node.values["footstep_plans"] = self.node.values.get("footstep_plans", 0.0) + 1

    def _answer_pending(self) -> None:
        """Answer the pending tick once the pose of its period has come."""
        pose, pending = self.pose, self._pending_ns
        if pending is not None and pose is not None and pose.header.stamp_ns >= pending:
            self._control()

    def _take_path(self, msg: Path) -> None:
        if msg.status != "ok":
            # A refused new goal leaves the current path alone; a failed replan of the goal
            # being followed (or a failure while idle) stops the robot.
            underway = self.follower.path is not None and self._last_state != "reached"
            if not underway or msg.goal_id == self.follower.goal_id:
                self.follower.clear_path(f"planner: {msg.status}: {msg.message}".rstrip(": "))
            return
        try:
            pts = msg.waypoints.to_numpy((None, 2))
            if len(pts) == 0:
                raise PathError("path has no waypoints")
            goal = self.goals.get(msg.goal_id)
            self.follower.set_path(
                pts,
                msg.header.stamp_ns,
                msg.goal_id,
                goal.yaw if goal is not None else None,
                goal.position_tolerance_m if goal is not None else None,
                goal.yaw_tolerance_rad if goal is not None else None,
            )
        except (PathError, ValueError) as exc:
            log.warning("ignoring path %s: %s", msg.goal_id or "(no goal id)", exc)
            self.follower.clear_path(f"bad path: {exc}")
            return
        log.info("following path %r: %d waypoints, %.2f m", msg.goal_id, len(pts), msg.length_m)
        if self.footsteps:
            self._stream()

    def on_costmap(self, msg: CostGrid, key: str) -> None:
        try:
            grid = msg.data.to_numpy((None, None))
            self.follower.set_costs(
                CostLookup(grid, msg.resolution_m, msg.origin.x, msg.origin.y, msg.origin.yaw)
            )
            # The stamp of the grid in use (not the largest ever seen: one stamped on another
            # clock would then mask every later grid's age).
            self._map_stamp_ns = msg.header.stamp_ns
        except ValueError as exc:
            self.node.values["refused_inputs"] = self.node.values.get("refused_inputs", 0.0) + 1
            if not self._refused_costmap:  # a flood of bad grids must not flood the log
                self._refused_costmap = True
                log.warning("ignoring cost grid: %s (further ones are only counted)", exc)

    # ------------------------------------------------------------------ ticks
    def on_tick(self, now_ns: int) -> None:
        pose = self.pose
        # Wait for this period's pose only when poses come at least once per period (else
        # the one for this very instant may never be published).
        if (
            self.node.clock.is_sim
            and not self.node.in_lockstep  # a step has released every pose of its instant
            and pose is not None
            and pose.header.stamp_ns < now_ns
            and self.cfg.max_defer_s > 0.0
            and 0 < self._pose_interval_ns <= self._period_ns
        ):
            self._pending_ns, self._pending_wall = now_ns, time.monotonic()
            return
        self._control()

    def on_wall(self, now_ns: int) -> None:
        if self._pending_ns is not None and (
            time.monotonic() - self._pending_wall >= self.cfg.max_defer_s
        ):
            self._control()

    def _control(self) -> None:
        self._pending_ns = None
        now = self.node.clock.now_ns()
        self.follower.hold(self._hold_reason(now))
        pose = self.pose
        if pose is None:
            d = self.follower.step(None, 0, now)
        else:
            d = self.follower.step(Pose(pose.x, pose.y, pose.yaw), pose.header.stamp_ns, now)
        self.publish(d, now)

    def _hold_reason(self, now_ns: int) -> str:
        down = [name for name, up in self._alive.items() if not up]
        if down:
            return f"waiting for {', '.join(down)}: not running"
        if self.footsteps and self.follower.path is not None:
            plan = self.plan
            if plan is None or plan.goal_id != self.follower.goal_id:
                return "waiting for footsteps"
            if plan.status != "ok":
                return f"no footsteps: {plan.status}: {plan.message}".rstrip(": ")
        max_age = self.cfg.max_map_age_s
        if max_age > 0.0:
            if self._map_stamp_ns == 0:
                return "waiting for a cost grid"
            age_s = (now_ns - self._map_stamp_ns) * 1e-9
            if age_s > max_age:
                return f"waiting for the map: it is {age_s:.1f} s old"
            if age_s < -max_age:
                # Stamped on another clock (a mapper that published before it followed the
                # simulator's): its age is unknown, so it cannot vouch for the way ahead.
                return f"waiting for the map: it is stamped {-age_s:.1f} s ahead of the clock"
        return ""

    def publish(self, d: Decision, now_ns: int) -> None:
        self.cmd_pub.put(
            VelocityCommand(
                header=Header(stamp_ns=now_ns, frame_id="base"),
                vx=float(d.twist.vx),  # plain floats: numpy scalars do not encode
                vy=float(d.twist.vy),
                wz=float(d.twist.wz),
            )
        )
        self._last_state = d.state
        self.status_pub.put(
            ControllerStatus(
                header=Header(stamp_ns=now_ns),
                state=d.state,
                goal_id=self.follower.goal_id,
                controller=self.follower.controller_name,
                message=d.message,
                waypoint_index=d.waypoint_index,
                cross_track_m=float(d.cross_track_m),
                heading_error_rad=float(d.heading_error_rad),
                distance_to_goal_m=float(d.distance_to_goal_m),
            )
        )
        v = self.node.values
        v["cross_track_m"] = d.cross_track_m
        v["heading_error_rad"] = d.heading_error_rad
        v["distance_to_goal_m"] = d.distance_to_goal_m
        v["cmd_vx_mps"], v["cmd_vy_mps"], v["cmd_wz_radps"] = (float(a) for a in d.twist)
        msg = f"{d.state}: {d.message}" if d.message else d.state
        self.node.status_message = f"{self.follower.controller_name} {msg}"


def setup(node: Node, cfg: ControllerConfig) -> None:
    ControllerNode(node, cfg)


def main(argv: Sequence[str] | None = None) -> int:
    return service_main("controller", ControllerConfig, setup, argv, description=__doc__)
