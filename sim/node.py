"""The simulator process: `python -m sim` runs a world and publishes the clock, pose and sensors.

    python -m sim [--world office|forest|maze|corridor|FILE.toml|MAP.yaml]
                  [--mode realtime|speed|lockstep] [--speed FACTOR]
                  [--config STACK.toml] [--set key=value ...] [--robot R] [--connect EP ...]

Publishes (keys in `proto.keys`): `CLOCK` every control period, `POSE` at `pose_rate_hz`
(Odometry, velocities in the body frame), `SCAN` at `scan_rate_hz`, `CLOUD` and `DEPTH` (the
depth camera's points in its own frame, with its pose) when enabled,
`CONTACT` (at most once per control period while a part of the robot touches an obstacle;
`other` is the obstacle's geom, the part is logged and counted in diagnostics as
`contacts_<part>`), `GOTO_STATUS`, and `PEOPLE` at `people_rate_hz` in worlds with people
(where each one is). With the stepping walker (`walker = "stepping"`, the default) every
touchdown is a `FOOTSTEP` (and one log line at debug level), the gait, capture point, stopping
distance and swing sole are `WALKER` at `walker_rate_hz` (and `capture_x`, `capture_y`,
`stop_distance_m` in diagnostics at 1 Hz of wall time), and the watchdog's capture stop is a
log line with its prediction. Listens to `CMD_VEL` (body-frame velocities; the
watchdog stops the robot 0.5 s of simulated time after the last one), or with
`command_from = "monitor"` to `MONITOR_CMD_VEL` (the same commands, gated by the collision
monitor: the stack runs it so), and `GOTO` (a straight-line walk by the built-in walker; a
non-zero command cancels it). A robot on footstep plans (`[robot] command_interface =
"footsteps"`) also listens to `FOOTSTEP_CMD`: the walker lands on each plan's soles (a plan it
cannot take -- malformed, or a first step out of reach of the feet -- is logged, counted as
`refused_plans` and leaves it on the plan it had); velocity commands then only say go
(non-zero) or stop (zero, or none for 0.5 s: a capture stop), and without a plan it stands.
In lockstep a plan, like a command, is applied when the step's acknowledgements release it.

Modes: `realtime` paces simulated time to the wall clock; `speed` runs `speed_factor` times
faster (a huge factor = as fast as the machine allows); `lockstep` advances one control period
only when every lockstep participant has acknowledged the last (the barrier of
`services.runtime.lockstep`: participants declared in `proto.graph`, or those named by
`lockstep_participants`). At each period start T the simulator publishes its samples for T,
then the `STEP` (resent every `lockstep_resend_s` until answered), and simulates
[T, T + period) with the controller's last command released by its acknowledgement. A
participant past its timeout (declared, or `lockstep_timeouts`; the join at start-up waits at
least `lockstep_join_timeout_s`) is named on `LOCKSTEP` and in a log line, and the world waits
for it; when it answers again it has rejoined. While a `goto` walk is active the walker drives
and the controller's commands are not applied. Simulated time starts at `start_time_s` (1 s).
"""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Sequence
from typing import Annotated, Any, Literal, TypeVar

import msgspec

from proto import graph, keys
from proto.arrays import Array
from proto.keys import Topic
from proto.messages import (
    Clock,
    ContactEvent,
    ControllerStatus,
    Footstep,
    FootstepPlan,
    Header,
    LaserScan,
    LockstepAck,
    Odometry,
    PeopleState,
    PersonPose,
    PointCloud,
    Pose3D,
    PositionGoal,
    VelocityCommand,
)
from proto.messages import WalkerState as WalkerStateMsg
from services.runtime.config import ConfigError
from services.runtime.lockstep import JOIN_STEP, NONE_YET, Barrier
from services.runtime.node import Node, Publisher
from services.runtime.service import load_all, standard_parser
from sim.core import NS_PER_S, SimConfig, SimConfigError, Simulator
from sim.walker import GotoTarget, GotoWalker, WalkerConfig
from sim.world import InvalidWorld, load_world

M = TypeVar("M", VelocityCommand, FootstepPlan)  # a command held for a lockstep release
log = logging.getLogger("footpath.sim")
Pos = Annotated[float, msgspec.Meta(gt=0.0)]
Mode = Literal["realtime", "speed", "lockstep"]


class SimNodeConfig(SimConfig, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The `[sim]` table: the core's settings plus world, mode and rates."""

    world: str = "office"  # a shipped world name, a world .toml, or a map file
    # Simulated time starts at 1 s, not 0: the stack reads a stamp of 0 as "unset" (a Publisher
    # fills it with its own clock), so a controller echoing the first Clock's stamp could send
    # a command stamped with wall time.
    start_time_s: Annotated[float, msgspec.Meta(ge=0.0)] = 1.0
    map_resolution_m: float | None = None  # cell size for image / .npy maps
    start: tuple[float, float, float] | None = None  # x (m), y (m), yaw (rad) override
    mode: Mode = "realtime"
    speed_factor: Pos = 1.0  # simulated seconds per wall second in "speed" mode
    pose_rate_hz: Pos = 100.0
    scan_rate_hz: Pos = 10.0
    cloud_enabled: bool = False
    cloud_rate_hz: Pos = 5.0
    depth_enabled: bool = False
    depth_rate_hz: Pos = 10.0
    # WalkerState: the gait, the stopping distance the controller's gate keeps free (its
    # prediction replays the gait model), and the swing sole (drawn 4 times per 0.4 s step)
    walker_rate_hz: Pos = 10.0
    people_rate_hz: Pos = 10.0  # PeopleState, in worlds with people
    # Lockstep: who the barrier waits for (None = every participant `proto.graph` declares),
    # per-participant timeouts in wall seconds overriding the declared ones, the least wait
    # for the join at start-up, and how often an unanswered step is sent again (wall s).
    lockstep_participants: tuple[str, ...] | None = None
    lockstep_timeouts: dict[str, Pos] = msgspec.field(default_factory=dict)
    lockstep_join_timeout_s: Pos = 60.0
    lockstep_resend_s: Pos = 0.25
    goto_speed_mps: Pos = 0.5
    goto_turn_rate_radps: Pos = 0.6
    # Whose velocity commands move the robot: the controller's own, or the collision
    # monitor's gated copies of them (the stack file's choice, where it runs the monitor).
    command_from: Literal["controller", "monitor"] = "controller"


def _hold(held: dict[int, M], msg: M, most: int) -> None:
    """Keep `msg` by its sequence number until a lockstep step's acknowledgement releases it,
    with the `most` latest only."""
    held[msg.header.seq] = msg
    while len(held) > most:
        held.pop(next(iter(held)))


def _period_ns(rate_hz: float, name: str, base_ns: int) -> int:
    period = round(NS_PER_S / rate_hz)
    if period % base_ns:
        raise SimConfigError(
            f"{name}={rate_hz} Hz gives a period of {period} ns, not a whole number of "
            f"{base_ns} ns steps"
        )
    return period


class SimNode:
    """Wires a `Simulator` to a `Node`: publishers, command handling, pacing and lockstep."""

    def __init__(self, node: Node, cfg: SimNodeConfig) -> None:
        self.node = node
        self.cfg = cfg
        world = load_world(cfg.world, cfg.map_resolution_m, cfg.start)
        self.world = world
        self.sim = Simulator(world, cfg, cfg.start)
        step = self.sim.step_ns
        self.pose_ns = _period_ns(cfg.pose_rate_hz, "pose_rate_hz", step)
        self.period_ns = self.sim.period_ns
        if self.period_ns % self.pose_ns:
            raise SimConfigError(
                f"control_period_s={cfg.control_period_s} must be a whole number of pose periods "
                f"({self.pose_ns} ns)"
            )
        self.scan_ns = _period_ns(cfg.scan_rate_hz, "scan_rate_hz", self.pose_ns)
        self.cloud_ns = _period_ns(cfg.cloud_rate_hz, "cloud_rate_hz", self.pose_ns)
        self.depth_ns = _period_ns(cfg.depth_rate_hz, "depth_rate_hz", self.pose_ns)
        self.walker_ns = _period_ns(cfg.walker_rate_hz, "walker_rate_hz", self.pose_ns)
        self.people_ns = _period_ns(cfg.people_rate_hz, "people_rate_hz", self.pose_ns)
        self.walker = GotoWalker(
            WalkerConfig(speed_mps=cfg.goto_speed_mps, turn_rate_radps=cfg.goto_turn_rate_radps)
        )

        # Express (unbatched) where a controller waits on each tick: lockstep and real time.
        # In speed mode the clock is a stream of thousands of ticks per wall second, and an
        # express put blocked for several times its CPU cost while the pose stream was being
        # sent: batched like the pose it stays in order with it, at a fraction.
        # In real time the world does not wait for the network, so the sensor streams drop
        # rather than block when a link backs up (sensor QoS, as ROS's SensorDataQoS): a
        # blocking put waits for room in a congested link's queue, and the simulation loop
        # with it. Lockstep and speed runs keep every sample (the controller and the
        # repeatability depend on it). Which topics are sensor streams, and latched, is
        # declared with the topics (`proto.keys`).
        def pub(topic: Topic, express: bool = False) -> Publisher[Any]:
            return node.publisher(topic, express=express, drop=topic.drops(cfg.mode))

        self.clock_pub = pub(keys.CLOCK, express=cfg.mode != "speed")
        self.pose_pub = pub(keys.POSE)
        self.scan_pub = pub(keys.SCAN)
        self.cloud_pub = pub(keys.CLOUD) if cfg.cloud_enabled else None
        self.depth_pub = pub(keys.DEPTH) if cfg.depth_enabled else None
        self.contact_pub = pub(keys.CONTACT)
        self.goto_pub = pub(keys.GOTO_STATUS)
        self.footstep_pub = pub(keys.FOOTSTEP)
        self.walker_pub = pub(keys.WALKER)
        self.people_pub = pub(keys.PEOPLE) if world.people else None
        self.last_cmd: VelocityCommand | None = None
        self.commands = 0
        self.barrier: Barrier | None = None
        self._cmds: dict[int, VelocityCommand] = {}  # lockstep: recent commands by seq
        self._plans: dict[int, FootstepPlan] = {}  # lockstep: recent footstep plans by seq
        self._plan_key = keys.FOOTSTEP_CMD.key(node.robot)
        self._plan_seen: int | None = NONE_YET  # lockstep: the last plan seq taken up
        self.refused_plans = 0
        cmd_topic = keys.MONITOR_CMD_VEL if cfg.command_from == "monitor" else keys.CMD_VEL
        self._cmd_key = cmd_topic.key(node.robot)
        self._prerun_cmd = NONE_YET  # lockstep: the last command released by the join
        self._foreign_cmd_logged = False
        if cfg.mode == "lockstep":
            self.barrier = Barrier(_participants(cfg), cfg.lockstep_join_timeout_s)
            self.step_pub = node.publisher(keys.STEP, express=True)
            self.lockstep_pub = node.publisher(keys.LOCKSTEP)
            for name in self.barrier.participants:
                node.subscribe(keys.ack(name), self._on_ack, mode="queue")
        self.contacts = 0
        self._contact_period = -1
        self._footsteps_seen = 0
        self._watchdog_stop_seen: object = None
        node.subscribe(
            cmd_topic, self._on_cmd, mode="queue" if self.barrier is not None else "latest"
        )
        node.subscribe(keys.GOTO, self._on_goto, mode="queue")
        if cfg.robot.command_interface == "footsteps":
            node.subscribe(keys.FOOTSTEP_CMD, self._on_plan, mode="queue")
        node.values.update(
            sim_time_s=0.0,
            real_time_factor=0.0,
            lockstep_failed=0.0,
            lockstep_wait_ms=0.0,
            contacts=0.0,
            commands=0.0,
            scan_ms=0.0,
            footsteps=0.0,
        )
        self._update_walker_values()
        node.status_message = (
            f"world {world.name} ({world.obstacle_count} obstacles), {cfg.mode}, {cfg.walker}"
        )
        log.info(
            "world %s: %d obstacles, start (%.2f, %.2f, %.2f), mode %s, walker %s",
            world.name,
            world.obstacle_count,
            *self.sim.pose()[:3],
            cfg.mode,
            cfg.walker,
        )

    # ------------------------------------------------------------------ inputs
    def _on_cmd(self, msg: VelocityCommand, key: str) -> None:
        self.last_cmd = msg
        self.commands += 1
        self.node.values["commands"] = float(self.commands)
        if self.barrier is None:
            self._use_command(msg)
        else:
            _hold(self._cmds, msg, 64)

    def _on_plan(self, msg: FootstepPlan, key: str) -> None:
        if self.barrier is None:
            self._use_plan(msg)
        else:
            _hold(self._plans, msg, 16)

    def _use_plan(self, msg: FootstepPlan) -> None:
        try:
            n = msg.sides.shape[0] if msg.sides.shape else 0
            sides = msg.sides.to_numpy((n,))
            poses = msg.poses.to_numpy((n, 3))
            steps = [
                ("left" if int(s) == 0 else "right", float(p[0]), float(p[1]), float(p[2]))
                for s, p in zip(sides, poses, strict=True)
            ]
            self.sim.follow_footsteps(steps)
        except ValueError as exc:
            self.refused_plans += 1
            self.node.values["refused_plans"] = float(self.refused_plans)
            log.warning("refusing footstep plan %r: %s", msg.goal_id, exc)
            return
        self.node.values["footstep_plans"] = self.node.values.get("footstep_plans", 0.0) + 1

    def _take_plan(self, step: int, want: int | None) -> None:
        """Take up the footstep plan the step's answers release (seq `want`), if new."""
        if want is None or want == NONE_YET:
            return
        if step == JOIN_STEP:
            self._plan_seen = want  # sent before the run (none is, but never replay one)
            return
        if want == self._plan_seen:
            return
        self._plan_seen = want
        node = self.node
        deadline = time.monotonic() + 2.0
        while want not in self._plans and time.monotonic() < deadline and not node.stopping:
            node.spin_once(0.01)
        plan = self._plans.get(want)
        if plan is None:
            if not node.stopping:
                log.warning("lockstep: footstep plan %d was released but never came", want)
            return
        self._use_plan(plan)

    def _use_command(self, msg: VelocityCommand) -> None:
        moving = abs(msg.vx) + abs(msg.vy) + abs(msg.wz) > 1e-6
        if moving and self.walker.active:
            self.walker.cancel("cancelled by a cmd_vel")
            self._publish_goto()
        if not self.walker.active:
            self.sim.set_command(msg.vx, msg.vy, msg.wz)

    def _on_ack(self, msg: LockstepAck, key: str) -> None:
        b = self.barrier
        if b is not None and b.ack(msg) == "rejoined":
            why = f"lockstep participant {msg.participant!r} is back at step {msg.step}"
            log.warning("%s", why)
            self.lockstep_pub.put(b.status(self.sim.time_ns, why))

    def _on_goto(self, msg: PositionGoal, key: str) -> None:
        self.walker.start(
            GotoTarget(
                goal_id=msg.goal_id,
                x=msg.x,
                y=msg.y,
                yaw=msg.yaw,
                position_tolerance_m=msg.position_tolerance_m,
                yaw_tolerance_rad=msg.yaw_tolerance_rad,
            )
        )
        log.info("goto %s: (%.2f, %.2f)", msg.goal_id or "-", msg.x, msg.y)
        self._publish_goto()

    # ------------------------------------------------------------------ outputs
    def _header(self, frame: str = "map") -> Header:
        return Header(stamp_ns=self.sim.time_ns, frame_id=frame)

    def _publish_clock(self) -> None:
        self.clock_pub.put(
            Clock(
                header=self._header(),
                mode=self.cfg.mode,
                speed_factor=self.cfg.speed_factor if self.cfg.mode == "speed" else 1.0,
                step=(self.sim.time_ns - self.sim.start_ns) // self.period_ns,
            )
        )

    def _publish_pose(self) -> None:
        p = self.sim.pose()
        self.pose_pub.put(
            Odometry(header=self._header(), x=p.x, y=p.y, yaw=p.yaw, vx=p.vx, vy=p.vy, wz=p.wz)
        )

    def _publish_scan(self) -> None:
        t0 = time.perf_counter()
        ranges = self.sim.scan()
        self.node.values["scan_ms"] = (time.perf_counter() - t0) * 1e3
        x, y, z, yaw = self.sim.lidar_pose()
        c = self.cfg
        self.scan_pub.put(
            LaserScan(
                header=self._header("lidar"),
                sensor_pose=Pose3D(x=x, y=y, z=z, yaw=yaw),
                angle_min_rad=float(self.sim.scan_angles[0]),
                angle_increment_rad=2 * math.pi / c.lidar_beams,
                range_min_m=c.lidar_range_min_m,
                range_max_m=c.lidar_range_max_m,
                ranges=Array.from_numpy(ranges, "<f4"),
            )
        )

    def _publish_cloud(self) -> None:
        if self.cloud_pub is None:
            return
        pts = self.sim.cloud()
        x, y, z, yaw = self.sim.cloud_pose()
        self.cloud_pub.put(
            PointCloud(
                header=self._header("lidar3d"),
                sensor_pose=Pose3D(x=x, y=y, z=z, yaw=yaw),
                points=Array.from_numpy(pts, "<f4"),
            )
        )

    def _publish_depth(self) -> None:
        if self.depth_pub is None:
            return
        pts = self.sim.depth()
        x, y, z, roll, pitch, yaw = self.sim.depth_pose()
        self.depth_pub.put(
            PointCloud(
                header=self._header("depth"),
                sensor_pose=Pose3D(x=x, y=y, z=z, roll=roll, pitch=pitch, yaw=yaw),
                points=Array.from_numpy(pts, "<f4"),
            )
        )

    def _check_contacts(self) -> None:
        found = self.sim.contacts()
        if not found:
            return
        period = (self.sim.time_ns - self.sim.start_ns) // self.period_ns
        if period == self._contact_period:
            return
        self._contact_period = period
        deepest = max(found, key=lambda c: c.depth_m)
        self.contacts += 1
        values = self.node.values
        values["contacts"] = float(self.contacts)
        key = f"contacts_{deepest.part}"
        values[key] = values.get(key, 0.0) + 1.0
        log.warning(
            "contact: %s touched %s at (%.2f, %.2f, %.2f), %.1f mm deep",
            deepest.part,
            deepest.other,
            deepest.x,
            deepest.y,
            deepest.z,
            deepest.depth_m * 1e3,
        )
        self.contact_pub.put(
            ContactEvent(
                header=self._header(),
                x=deepest.x,
                y=deepest.y,
                other=deepest.other,
                depth_m=deepest.depth_m,
                part=deepest.part,
                z=deepest.z,
            )
        )

    def _check_gait(self) -> None:
        """Stepping walker: count and log touchdowns and the watchdog's capture stop."""
        sim = self.sim
        steps = sim.footsteps
        sole = self.cfg.robot.envelope
        for f in steps[self._footsteps_seen :]:
            log.debug("footstep %s at (%.3f, %.3f, %.3f)", f.side, f.x, f.y, f.yaw)
            self.footstep_pub.put(
                Footstep(
                    header=Header(stamp_ns=f.stamp_ns, frame_id="map"),
                    side=f.side,
                    x=f.x,
                    y=f.y,
                    yaw=f.yaw,
                    length_m=sole.sole_length_m,
                    width_m=sole.sole_width_m,
                )
            )
        self._footsteps_seen = len(steps)
        self.node.values["footsteps"] = float(len(steps))
        stop = sim.watchdog_stop
        if stop is not None and stop is not self._watchdog_stop_seen:
            self._watchdog_stop_seen = stop
            t_ns, pred = stop
            log.warning(
                "watchdog: capture stop at t=%.3f s, to rest at (%.2f, %.2f) within %.2f m "
                "after %d steps",
                t_ns / NS_PER_S,
                pred.rest_x,
                pred.rest_y,
                pred.distance_m,
                pred.steps,
            )

    def _publish_walker(self) -> None:
        st = self.sim.walker_state()
        self.walker_pub.put(
            WalkerStateMsg(
                header=self._header(),
                walker=st.walker,
                mode=st.mode,
                stance=st.stance,  # type: ignore[arg-type]
                capture_x=st.capture_x,
                capture_y=st.capture_y,
                stop_distance_m=max(0.0, st.stop_distance_m),
                rest_x=st.rest_x,
                rest_y=st.rest_y,
                step_phase=min(max(st.step_phase, 0.0), 1.0),
                swing_x=st.swing_x,
                swing_y=st.swing_y,
                swing_z_m=max(0.0, st.swing_z),
                swing_yaw=st.swing_yaw,
                footstep_status=st.footstep_status,  # type: ignore[arg-type]
                steps_left=st.steps_left,
            )
        )

    def _publish_people(self) -> None:
        if self.people_pub is None:
            return
        self.people_pub.put(
            PeopleState(
                header=self._header(),
                people=[
                    PersonPose(name=n, x=x, y=y, yaw=yaw, radius_m=r)
                    for n, x, y, yaw, r in self.sim.people()
                ],
            )
        )

    def _update_walker_values(self) -> None:
        st = self.sim.walker_state()
        self.node.values.update(
            capture_x=st.capture_x, capture_y=st.capture_y, stop_distance_m=st.stop_distance_m
        )

    def _publish_goto(self) -> None:
        w = self.walker
        if w.target is None:
            return
        self.goto_pub.put(
            ControllerStatus(
                header=self._header(),
                state=w.state,
                goal_id=w.target.goal_id,
                controller="sim_goto",
                message=w.message,
                cross_track_m=w.cross_track_m,
                heading_error_rad=w.heading_error_rad,
                distance_to_goal_m=w.distance_m,
            )
        )

    # ------------------------------------------------------------------ loop
    def _drive_walker(self) -> None:
        if not self.walker.active:
            return
        cmd = self.walker.update(self.sim.pose(), self.sim.time_ns)
        if cmd is not None:
            self.sim.set_command(*cmd)
        if not self.walker.active:
            log.info("goto %s: %s", self.walker.state, self.walker.message)
            self._publish_goto()

    def _own_released(self) -> dict[str, int]:
        """Per key of the simulator's samples (the barrier's own aside), its last seq."""
        skip = {keys.STEP.key(self.node.robot), keys.LOCKSTEP.key(self.node.robot)}
        return {k: v for k, v in self.node.outputs().items() if k not in skip}

    def _lockstep(self, step: int) -> None:
        """Run one step of the barrier: send it, wait for every answer, take the command."""
        b, node = self.barrier, self.node
        assert b is not None
        t0 = now = time.monotonic()
        b.begin(step, now)
        msg = b.message(self.sim.time_ns, self.period_ns, self._own_released())
        self.step_pub.put(msg)
        if step == JOIN_STEP:
            self.lockstep_pub.put(b.status(self.sim.time_ns, "joining"))
            log.info("lockstep: waiting for %s to join", ", ".join(b.participants))
        resend = now + self.cfg.lockstep_resend_s
        while not b.complete() and not node.stopping:
            node.spin_once(max(0.0, min(0.05, resend - now)))
            now = time.monotonic()
            for name in b.poll(now):
                why = b.describe_failure(name, now)
                log.error("%s", why)
                node.values["lockstep_failed"] = float(len(b.failed()))
                self.lockstep_pub.put(b.status(self.sim.time_ns, why))
            if now >= resend and not b.complete():
                self.step_pub.put(msg)  # lost while a subscription was still coming up
                resend = now + self.cfg.lockstep_resend_s
        if node.stopping:
            return
        if step == JOIN_STEP:
            log.info("lockstep: %s joined", ", ".join(b.participants))
            self.lockstep_pub.put(b.status(self.sim.time_ns, "running"))
        node.values["lockstep_failed"] = float(len(b.failed()))
        self._take_plan(step, b.released.get(self._plan_key))
        self._take_command(step, b.released.get(self._cmd_key))
        node.values["lockstep_wait_ms"] = (time.monotonic() - t0) * 1e3

    def _take_command(self, step: int, want: int | None) -> None:
        """Apply the controller's last command that the step's answers release (seq `want`)."""
        node, t = self.node, self.sim.time_ns
        if want is None:  # no participant publishes commands: the last one that came
            if self.last_cmd is not None:
                self._use_command(self.last_cmd)
            return
        if step == JOIN_STEP:
            # What the controller sent before it joined (idle commands on its own clock) went
            # out before this subscription, perhaps, and is not of the run: not waited for.
            self._prerun_cmd = want
            return
        if want == self._prerun_cmd:
            return  # nothing sent since the join
        self._prerun_cmd = NONE_YET  # a command of the run (or one numbered anew, a restart)
        if want == NONE_YET:
            return
        deadline = time.monotonic() + 2.0
        while want not in self._cmds and time.monotonic() < deadline and not node.stopping:
            node.spin_once(0.01)  # released, so on its way: acknowledged after it was sent
        cmd = self._cmds.get(want)
        if cmd is None:
            if not node.stopping:  # (a stop may come while a command is on its way)
                log.warning("lockstep: command %d was released but never came", want)
            return
        if cmd.header.stamp_ns > t:
            # Stamped on a clock that is not the simulator's (sent before it followed it).
            if not self._foreign_cmd_logged:
                self._foreign_cmd_logged = True
                log.info("lockstep: ignoring a command stamped ahead of the clock")
            return
        self._use_command(cmd)

    def run(self) -> None:
        node, sim, cfg = self.node, self.sim, self.cfg
        lockstep = self.barrier is not None
        factor = cfg.speed_factor if cfg.mode == "speed" else 1.0
        node.clock.update(sim.time_ns)
        if lockstep:
            # Nothing of the run before every participant is up and subscribed.
            self._lockstep(JOIN_STEP)
            if node.stopping:
                return
        self._publish_clock()
        self._publish_pose()
        self._publish_scan()
        self._publish_cloud()
        self._publish_depth()
        wall0, sim0 = time.monotonic(), sim.time_ns
        rate_wall, rate_sim = wall0, sim0
        behind_logged = False
        t_start = sim.start_ns
        while not node.stopping:
            t = sim.time_ns
            if lockstep and (t - t_start) % self.period_ns == 0:
                self._lockstep((t - t_start) // self.period_ns)
                if node.stopping:
                    break
            self._drive_walker()
            sim.advance(self.pose_ns)
            t = sim.time_ns
            rel = t - t_start
            node.clock.update(t)
            self._check_contacts()
            if sim.stepping:
                self._check_gait()
            if rel % self.period_ns == 0:
                self._publish_clock()  # before the pose: a controller stamps with this clock
                if self.walker.active:
                    self._publish_goto()
            self._publish_pose()
            if rel % self.scan_ns == 0:
                self._publish_scan()
            if rel % self.cloud_ns == 0:
                self._publish_cloud()
            if rel % self.depth_ns == 0:
                self._publish_depth()
            if rel % self.walker_ns == 0:
                self._publish_walker()
            if rel % self.people_ns == 0:
                self._publish_people()
            now = time.monotonic()
            if now - rate_wall >= 1.0:
                node.values["sim_time_s"] = t / NS_PER_S
                node.values["real_time_factor"] = (t - rate_sim) / NS_PER_S / (now - rate_wall)
                self._update_walker_values()
                rate_wall, rate_sim = now, t
            if lockstep:
                node.spin_once(0.0)
                continue
            target = wall0 + (t - sim0) / NS_PER_S / factor
            if now - target > 0.5:  # far behind: re-anchor instead of racing to catch up
                if not behind_logged and factor < 1e3:
                    log.warning("cannot keep %gx real time; running as fast as possible", factor)
                    behind_logged = True
                wall0, sim0 = now, t
                target = now
            if target > time.monotonic():
                while (left := target - time.monotonic()) > 0 and not node.stopping:
                    node.spin_once(left)
            elif rel % self.period_ns == 0:  # behind the pace: take input once per period
                node.spin_once(0.0)


def _participants(cfg: SimNodeConfig) -> dict[str, float]:
    """Participant -> timeout (wall s) of the lockstep barrier, from the graph and `cfg`."""
    names = cfg.lockstep_participants
    if names is None:
        names = graph.lockstep_participants()
    out = {}
    for name in names:
        timeout = cfg.lockstep_timeouts.get(name) or graph.lockstep_timeout_s(name)
        if not timeout > 0.0:
            raise SimConfigError(
                f"lockstep participant {name!r} is not declared in proto/graph.py and has no "
                f"timeout in lockstep_timeouts"
            )
        out[name] = timeout
    unknown = set(cfg.lockstep_timeouts) - set(out)
    if unknown:
        raise SimConfigError(f"lockstep_timeouts names non-participants: {sorted(unknown)}")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = standard_parser("sim", __doc__ or "")
    parser.add_argument("--world", help="world name, world .toml, or map file")
    parser.add_argument("--mode", choices=["realtime", "speed", "lockstep"])
    parser.add_argument("--speed", type=float, help="speed factor (implies --mode speed)")
    args = parser.parse_args(argv)
    if args.world:
        args.overrides.append(f"world={msgspec.json.encode(args.world).decode()}")
    if args.speed is not None:
        args.overrides.append(f"speed_factor={args.speed!r}")
        args.overrides.append('mode="speed"')
    if args.mode:
        args.overrides.append(f'mode="{args.mode}"')
    try:
        cfg, rt = load_all("sim", SimNodeConfig, args)
        with Node("sim", rt, own_clock=True) as node:
            SimNode(node, cfg).run()
    except (ConfigError, InvalidWorld, SimConfigError) as exc:
        print(f"sim: error: {exc}", file=sys.stderr)
        return 2
    return 0
