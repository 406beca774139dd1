"""`footpath mission`: run the whole stack headless to one goal and report how it went.

The stack runs under supervisord on a free loopback port (so a mission never collides with a
stack started by `make up`), records everything to MCAP, and this process watches the bus as
one more client: the walked trajectory (pose), contacts, footsteps, the planner's path and the
controller's status. It ends when the controller reports `reached` for the goal, when the
planner reports a failure (goal in collision, no path...), or at the timeout. The report gives
success, reason, times, path length, the least clearance of the walked trajectory to any
obstacle surface (and of the soles at touchdown, on the stepping walker), contacts,
cross-track error, planning time, and the MCAP and .rrd paths; the exit code is 0 only on
success.

A contact is a collision, and a mission with a collision failed, whatever else happened: its
report says `success: false`, reason `collision`, and lists the contacts (obstacle geom,
simulated time, place, depth). The clearance is proved against the world's true geometry
(`World.distance_to_obstacles`: every box and cylinder of the world file, however low), not
against the map the robot built, and names the obstacle it was least from.
"""

from __future__ import annotations

import argparse
import json
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, get_args

import numpy as np

from proto import keys
from proto.messages import (
    ContactEvent,
    ControllerStatus,
    Footstep,
    GoalStatus,
    LockstepStatus,
    Odometry,
    PeopleState,
    PositionGoal,
    WalkerKind,
    WalkerState,
)
from proto.messages import Path as PathMsg
from proto.robot import CommandInterface
from services.runtime.config import stack_robot
from services.runtime.node import Node
from services.stack import launch
from services.stack.goal import PLANNERS, finite
from services.stack.stackfile import DEFAULT_STACK, load_stack
from services.stack.supervise import Stack
from sim.world import sole_outline

MAX_LISTED_COLLISIONS = 50  # contact events listed in the report (all are counted)
# Below this planar speed (m/s, between two poses) the robot counts as stopped: a standing
# biped's centre sways by millimetres, a walking one's moves at tenths of a metre a second.
STOPPED_MPS = 0.05


@dataclass
class MissionReport:
    success: bool
    reason: str
    world: str
    planner: str
    controller: str
    goal: tuple[float, float]
    walker: str = ""  # the robot the simulator ran, from its walker state
    # How the walker was driven (`RobotSpec.command_interface`): "" = the stack's.
    command_interface: str = ""
    time_s: float = 0.0  # simulated seconds from goal to arrival (or to the end)
    wall_time_s: float = 0.0
    path_length_m: float = 0.0  # planned path
    walked_length_m: float = 0.0
    # Least distance (m) from the walked trajectory (robot centre) to the world's true
    # obstacle surfaces, and where it happened; on footstep plans, to those taller than the
    # step-over height (the body passes over what the soles step over).
    min_clearance_m: float = math.inf
    min_clearance_at: tuple[float, float] | None = None  # m, map frame
    min_clearance_to: str = ""  # the nearest obstacle's name there
    # Stepping walker: least distance (m) from a sole's outline at touchdown to the true
    # obstacle surfaces, and the obstacle; +inf (null in JSON) for the cylinder, which has no
    # feet.
    min_feet_clearance_m: float = math.inf
    min_feet_clearance_to: str = ""
    footsteps: int = 0  # touchdowns during the mission
    # Least distance (m) from the robot's centre to a person's body (where the simulator's
    # people states had them, at each state's time), and who; +inf (null) without people.
    min_person_distance_m: float = math.inf
    min_person_distance_to: str = ""
    contacts: int = 0  # contact events (at most one per control period)
    # The first MAX_LISTED: time, place (x, y, z), the robot's part and the obstacle, depth
    collisions: list[dict[str, Any]] = field(default_factory=list)
    cross_track_mean_m: float = 0.0
    cross_track_max_m: float = 0.0
    planning_time_ms: float = 0.0
    replans: int = 0
    # The planner found no way for the followed goal this often, and the robot waited (stopped)
    # this long in all, for the way to clear (s of simulated time).
    blocked: int = 0
    blocked_s: float = 0.0
    # Simulated seconds between the goal and the end that the robot's centre moved slower
    # than STOPPED_MPS: stopped or yielding, whatever for (a social-navigation metric).
    stopped_s: float = 0.0
    final_distance_m: float = math.inf
    mcap: str = ""
    rrd: str = ""
    run_dir: str = ""
    notes: list[str] = field(default_factory=list)

    def json(self) -> str:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None
        return json.dumps(d)


@dataclass
class _Watch:
    goal_id: str
    stop_on_collision: bool = False
    poses: list[tuple[int, float, float]] = field(default_factory=list)
    contacts: list[ContactEvent] = field(default_factory=list)
    footsteps: list[Footstep] = field(default_factory=list)
    walker: str = ""
    paths: list[PathMsg] = field(default_factory=list)
    cross_track: list[float] = field(default_factory=list)
    outcome: tuple[bool, str] | None = None
    t_goal_ns: int = 0
    goal_sent: bool = False
    t_end_ns: int = 0
    blocked_times: int = 0  # how often the planner reported the goal blocked
    blocked_since_ns: int | None = None
    blocked_ns: int = 0  # stack time spent blocked, closed intervals
    # The simulator's people states: stamp, then each person's name, x, y (m) and radius (m).
    people: list[tuple[int, list[tuple[str, float, float, float]]]] = field(default_factory=list)

    def on_pose(self, m: Odometry, key: str) -> None:
        self.poses.append((m.header.stamp_ns, m.x, m.y))
        if self.t_goal_ns == 0 and self.goal_sent:
            self.t_goal_ns = m.header.stamp_ns

    def on_contact(self, m: ContactEvent, key: str) -> None:
        self.contacts.append(m)
        if self.stop_on_collision and self.outcome is None:
            self.outcome = (False, "collision")
            self.t_end_ns = m.header.stamp_ns

    def on_footstep(self, m: Footstep, key: str) -> None:
        self.footsteps.append(m)

    def on_walker(self, m: WalkerState, key: str) -> None:
        self.walker = m.walker

    def on_people(self, m: PeopleState, key: str) -> None:
        self.people.append((m.header.stamp_ns, [(p.name, p.x, p.y, p.radius_m) for p in m.people]))

    def on_path(self, m: PathMsg, key: str) -> None:
        # A no-plan stops the robot; whether the mission has failed is the goal status's say
        # (a blocked goal may be planned again).
        if m.goal_id == self.goal_id:
            self.paths.append(m)

    def on_goal_status(self, m: GoalStatus, key: str) -> None:
        if m.goal_id != self.goal_id:
            return
        t = m.header.stamp_ns
        if m.state == "blocked":
            self.blocked_times += 1
            if self.blocked_since_ns is None:
                self.blocked_since_ns = t
            return
        if self.blocked_since_ns is not None:
            self.blocked_ns += t - self.blocked_since_ns
            self.blocked_since_ns = None
        if m.state != "accepted" and self.outcome is None:
            self.outcome = (False, f"planner: {m.status}: {m.message}".rstrip(": "))
            self.t_end_ns = t

    def on_lockstep(self, m: LockstepStatus, key: str) -> None:
        if m.failed and self.outcome is None:
            self.outcome = (False, f"lockstep: {m.message}")
            self.t_end_ns = m.header.stamp_ns

    def on_status(self, m: ControllerStatus, key: str) -> None:
        if m.goal_id != self.goal_id:
            return
        if m.state in ("following", "stopped_by_gate"):
            self.cross_track.append(abs(m.cross_track_m))
        if m.state == "reached" and self.outcome is None:
            self.outcome = (True, "reached")
            self.t_end_ns = m.header.stamp_ns


def run_mission(
    world: str,
    goal_xy: tuple[float, float] | None,
    start: tuple[float, float, float] | None = None,
    planner: str = "astar",
    controller: str | None = None,
    lockstep: bool = False,
    timeout_s: float = 120.0,
    map_mode: str = "live",
    stack_path: Path = DEFAULT_STACK,
    run_dir: Path | None = None,
    convert_rrd: bool = True,
    during: Callable[[Stack], object] | None = None,
    stop_on_collision: bool = False,
    settings: Mapping[str, Sequence[str]] | None = None,
    walker: WalkerKind | None = None,
    command_interface: CommandInterface | None = None,
) -> MissionReport:
    """Run one mission and return its report (never raises for a failed mission).

    `stop_on_collision` ends the mission at its first contact (it has failed by then) instead
    of watching on to the goal or the timeout.

    `during(stack)`, if given, runs in a thread from the moment the goal is sent (fault
    injection in tests); the mission waits for it before stopping the stack. `settings` adds
    `--set` values per process (`{"sim": ["lockstep_timeouts={planner = 2.0}"]}`); `walker`
    picks the simulated robot (None: the stack's, by default the stepping biped);
    `command_interface` how every process drives it (None: the stack's `[robot]` table).
    """
    stack = load_stack(stack_path)
    stack = launch.on_free_port(stack)
    run_dir = run_dir or launch.new_run_dir(stack, "mission")
    the_world = launch.load_world(world)
    goal_xy = goal_xy if goal_xy is not None else launch.world_goal(the_world)
    overrides = launch.overrides_for(
        stack,
        run_dir,
        world=world,
        the_world=the_world,
        map_mode=map_mode,
        lockstep=lockstep,
        viz=False,
        start=start,
        controller=controller,
        # In lockstep the mission joins the barrier until its goal is out, so the goal is
        # taken in at the first period of every run.
        joining=("mission",),
    )
    for name, values in (settings or {}).items():
        overrides.setdefault(name, []).extend(values)
    if walker is not None:
        overrides.setdefault("sim", []).append(f'walker="{walker}"')
    if command_interface is not None:
        for proc in (p for p in stack.processes if p.service):  # one robot table for all
            overrides.setdefault(proc.name, []).append(
                f'robot.command_interface="{command_interface}"'
            )
    report = MissionReport(
        success=False,
        reason="",
        world=world,
        planner=planner,
        controller=controller or "default",
        goal=goal_xy,
        command_interface=command_interface or stack_robot(stack_path).command_interface,
    )
    report.run_dir = str(run_dir)
    report.mcap = str(launch.mcap_path(run_dir))
    watch = _Watch(goal_id=f"mission-{time.time_ns()}", stop_on_collision=stop_on_collision)
    t_wall0 = time.monotonic()
    # Missions are headless: the recording is converted to .rrd afterwards instead of live.
    with Stack(stack, run_dir, overrides, skip=("viz",)) as running:
        running.wait_ready(stack.stack.ready_timeout_s)
        with Node("mission", running.runtime()) as node:
            node.lockstep_hold(True)
            node.subscribe(keys.LOCKSTEP, watch.on_lockstep, mode="queue")
            node.subscribe(keys.POSE, watch.on_pose, mode="queue")
            node.subscribe(keys.CONTACT, watch.on_contact, mode="queue")
            node.subscribe(keys.FOOTSTEP, watch.on_footstep, mode="queue")
            node.subscribe(keys.WALKER, watch.on_walker, mode="latest")
            node.subscribe(keys.PEOPLE, watch.on_people, mode="queue")
            node.subscribe(keys.PATH, watch.on_path, mode="queue")
            node.subscribe(keys.GOAL_STATUS, watch.on_goal_status, mode="queue")
            node.subscribe(keys.CONTROLLER_STATUS, watch.on_status, mode="queue")
            goal = PositionGoal(goal_id=watch.goal_id, x=goal_xy[0], y=goal_xy[1], planner=planner)  # type: ignore[arg-type]
            if lockstep:
                _send_goal_in_lockstep(node, goal, timeout_s)
            else:
                launch.publish_goal_when_ready(node, goal)
            watch.goal_sent = True
            # Simulated time of the goal: the latest pose's stamp (the node's own clock may not
            # have seen a Clock message yet, and then reads wall time).
            # With no pose yet, the first pose to come stamps it (the node's clock could still
            # read wall time, which would make the mission's simulated time meaningless).
            watch.t_goal_ns = watch.poses[-1][0] if watch.poses else 0
            t_goal_wall = time.monotonic()
            side = threading.Thread(target=during, args=(running,), daemon=True) if during else None
            if side is not None:
                side.start()
            node.spin(until=lambda: watch.outcome is not None, timeout_s=timeout_s)
            if watch.outcome is None:
                watch.outcome = (False, f"timeout: goal not reached within {timeout_s:.0f} s")
                watch.t_end_ns = node.clock.now_ns()
            node.spin(timeout_s=0.3)  # collect the last poses and contacts
            report.wall_time_s = time.monotonic() - t_goal_wall
            if side is not None:
                side.join(timeout_s)
    step_over = stack_robot(stack_path).stepping.step_over_height_m
    _fill(report, watch, the_world, step_over if report.command_interface == "footsteps" else None)
    if convert_rrd:
        report.rrd = launch.convert_to_rrd(Path(report.mcap), report.notes)
    report.notes.append(f"stack wall time {time.monotonic() - t_wall0:.1f} s")
    return report


def _send_goal_in_lockstep(node: Node, goal: PositionGoal, timeout_s: float) -> None:
    """Join the barrier, send the goal once period 0 has begun (every participant has joined,
    so is subscribed and holding what it receives), and leave with the answer to period 0:
    the goal is released at period 1, and the planner takes it in then in every run
    (`services.runtime.lockstep`)."""
    pub = node.publisher(keys.GOAL)  # declared before the join: its key is in the table
    node.lockstep_hold(False)
    node.spin(until=lambda: node.lockstep_step is not None, timeout_s=timeout_s)
    node.lockstep_hold(True)  # our answer to step 0 waits for the goal
    node.spin(until=lambda: node.lockstep_pending == 0, timeout_s=timeout_s)
    pub.put(goal)
    node.lockstep_leave()
    node.lockstep_hold(False)


def _fill(
    report: MissionReport, watch: _Watch, world: Any, passes_over_m: float | None = None
) -> None:
    assert watch.outcome is not None
    report.success, report.reason = watch.outcome
    report.walker = watch.walker
    report.contacts = len(watch.contacts)
    report.collisions = [
        {
            "t_s": c.header.stamp_ns / 1e9,
            "x": c.x,
            "y": c.y,
            "z": c.z,
            "part": c.part,
            "other": c.other,
            "depth_m": c.depth_m,
        }
        for c in watch.contacts[:MAX_LISTED_COLLISIONS]
    ]
    if watch.contacts:
        first = watch.contacts[0]
        names = sorted({c.other for c in watch.contacts})
        if report.reason != "collision":  # what the mission would have ended with
            before = "goal reached" if report.success else report.reason
            report.notes.append(f"without the collision: {before}")
        report.success = False
        report.reason = (
            f"collision: {len(watch.contacts)} contact events with {', '.join(names)}, the first "
            f"at t={first.header.stamp_ns / 1e9:.2f} s, ({first.x:.2f}, {first.y:.2f})"
        )
    report.time_s = max(0.0, (watch.t_end_ns - watch.t_goal_ns) / 1e9)
    report.blocked = watch.blocked_times
    still = watch.t_end_ns - watch.blocked_since_ns if watch.blocked_since_ns is not None else 0
    report.blocked_s = (watch.blocked_ns + max(0, still)) / 1e9
    ok_paths = [p for p in watch.paths if p.status == "ok"]
    if ok_paths:
        report.path_length_m = ok_paths[0].length_m
        report.planning_time_ms = ok_paths[0].planning_time_ms
        report.replans = len(ok_paths) - 1
    if watch.cross_track:
        report.cross_track_mean_m = float(np.mean(watch.cross_track))
        report.cross_track_max_m = float(np.max(watch.cross_track))
    report.stopped_s = _stopped_s(watch.poses, watch.t_goal_ns, watch.t_end_ns)
    # Up to the end: the poses collected after it (the watch spins on a moment of wall time)
    # would make the figures depend on the machine's load.
    poses = [p for p in watch.poses if watch.t_end_ns <= 0 or p[0] <= watch.t_end_ns]
    if poses:
        xy = np.array([(x, y) for _, x, y in poses])
        report.walked_length_m = (
            float(np.sum(np.hypot(*np.diff(xy, axis=0).T))) if len(xy) > 1 else 0.0
        )
        d = world.distance_to_obstacles(xy, passes_over_m)
        i = int(np.argmin(d))
        report.min_clearance_m = float(d[i])
        report.min_clearance_at = (float(xy[i, 0]), float(xy[i, 1]))
        report.min_clearance_to = world.nearest_obstacle(xy[i], passes_over_m)
        report.final_distance_m = float(
            math.hypot(xy[-1, 0] - report.goal[0], xy[-1, 1] - report.goal[1])
        )
    # People who give way to the robot keep their own time, so where they were comes from the
    # simulator's states, each paired with the pose of the same stamp (poses come at a
    # multiple of the states' rate).
    pose_at = {t: (x, y) for t, x, y in poses}
    for stamp, persons in watch.people:
        at = pose_at.get(stamp)
        if at is None:
            continue
        for name, px, py, radius_m in persons:
            d = math.hypot(px - at[0], py - at[1]) - radius_m
            if d < report.min_person_distance_m:
                report.min_person_distance_m, report.min_person_distance_to = d, name
    report.footsteps = len(watch.footsteps)
    if watch.footsteps:
        pts = np.concatenate(
            [sole_outline(f.x, f.y, f.yaw, f.length_m, f.width_m) for f in watch.footsteps]
        )
        d = world.distance_to_obstacles(pts)
        i = int(np.argmin(d))
        report.min_feet_clearance_m = float(d[i])
        report.min_feet_clearance_to = world.nearest_obstacle(pts[i])


def _stopped_s(poses: Sequence[tuple[int, float, float]], t0_ns: int, t1_ns: int) -> float:
    """Seconds within [t0, t1] (ns) spent between consecutive poses (stamp, x, y) that the
    centre moved slower than STOPPED_MPS."""
    p = np.array([(t, x, y) for t, x, y in poses if t0_ns <= t <= t1_ns], dtype=np.float64)
    if len(p) < 2:
        return 0.0
    dt = np.diff(p[:, 0]) / 1e9
    dist = np.hypot(np.diff(p[:, 1]), np.diff(p[:, 2]))
    ok = dt > 0
    slow = ok & (dist < STOPPED_MPS * np.where(ok, dt, 1.0))
    return float(dt[slow].sum())


def _pair(text: str) -> tuple[float, float]:
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"{text!r} must be X,Y")
    return finite(parts[0]), finite(parts[1])


def _pose(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{text!r} must be X,Y,YAW")
    return finite(parts[0]), finite(parts[1]), finite(parts[2])


def run(args: argparse.Namespace) -> int:
    launch.load_world(args.world)  # a bad world name or file fails here, in one line
    if args.compare_interfaces:
        return _compare(args)
    report = _run_one(args, args.command_interface)
    if args.json:
        print(report.json())
    else:
        _print(report)
    return 0 if report.success else 1


COMPARED: tuple[CommandInterface, ...] = get_args(CommandInterface)


def _compare(args: argparse.Namespace) -> int:
    """The same mission driven by velocity commands and by footstep plans, side by side."""
    reports = [_run_one(args, ci) for ci in COMPARED]
    if args.json:
        print(json.dumps([json.loads(r.json()) for r in reports]))
        return 0 if all(r.success for r in reports) else 1
    rows = [
        ("outcome", lambda r: "reached" if r.success else f"failed: {r.reason}"[:60]),
        ("path planned (m)", lambda r: f"{r.path_length_m:.2f}"),
        ("walked (m)", lambda r: f"{r.walked_length_m:.2f}"),
        ("time (s simulated)", lambda r: f"{r.time_s:.1f}"),
        ("contacts", lambda r: str(r.contacts)),
        ("least sole clearance (m)", lambda r: f"{r.min_feet_clearance_m:.3f}"),
        ("footsteps", lambda r: str(r.footsteps)),
    ]
    print(f"{args.world}: {' | '.join(COMPARED)}")
    for name, cell in rows:
        print(f"  {name:26s} " + " | ".join(cell(r) for r in reports))
    return 0 if all(r.success for r in reports) else 1


def _run_one(args: argparse.Namespace, command_interface: CommandInterface | None) -> MissionReport:
    return run_mission(
        args.world,
        args.goal,
        start=args.start,
        planner=args.planner,
        controller=args.controller,
        lockstep=args.lockstep,
        timeout_s=args.timeout,
        map_mode=args.map,
        stack_path=args.stack,
        convert_rrd=not args.no_rrd,
        stop_on_collision=args.stop_on_collision,
        walker=args.walker,
        command_interface=command_interface,
    )


def _print(report: MissionReport) -> None:
    verdict = "SUCCESS" if report.success else "FAILURE"
    r = report
    print(f"{verdict}: {r.reason}")
    print(
        f"  world {r.world}, goal {r.goal}, planner {r.planner}, controller {r.controller}, "
        f"walker {r.walker or '-'} on {r.command_interface or '-'} commands"
    )
    print(f"  time {r.time_s:.1f} s simulated ({r.wall_time_s:.1f} s wall)")
    print(f"  path {r.path_length_m:.2f} m in {r.planning_time_ms:.1f} ms, {r.replans} replans")
    print(
        f"  walked {r.walked_length_m:.2f} m, min clearance {r.min_clearance_m:.3f} m "
        f"(true geometry; to {r.min_clearance_to or '-'})"
    )
    print(f"  contacts {r.contacts}, stopped {r.stopped_s:.1f} s, blocked {r.blocked_s:.1f} s")
    if r.footsteps:
        print(
            f"  {r.footsteps} footsteps, least sole clearance {r.min_feet_clearance_m:.3f} m "
            f"(to {r.min_feet_clearance_to or '-'})"
        )
    for c in r.collisions[:10]:
        print(
            f"    t={c['t_s']:.2f} s at ({c['x']:.2f}, {c['y']:.2f}, {c['z']:.2f}): "
            f"{c['part']} touched {c['other']}, "
            f"depth {c['depth_m'] * 1e3:.1f} mm"
        )
    print(f"  cross-track mean {r.cross_track_mean_m:.3f} m, max {r.cross_track_max_m:.3f} m")
    print(f"  mcap {report.mcap}")
    print(f"  rrd  {report.rrd or '(not converted)'}")
    for note in report.notes:
        print(f"  note: {note}")


def register(sub: Any) -> None:
    p = sub.add_parser("mission", help="run the whole stack headless to one goal and report")
    p.add_argument("--world", default="office", help="world name (sim/worlds) or world/map file")
    p.add_argument("--goal", type=_pair, default=None, help="X,Y in m (default: the world's goal)")
    p.add_argument(
        "--start", type=_pose, default=None, help="X,Y,YAW start pose (default: the world's)"
    )
    p.add_argument("--planner", choices=PLANNERS, default="astar")
    p.add_argument("--controller", default=None, help="controller name (default: the stack's)")
    p.add_argument(
        "--walker",
        choices=get_args(WalkerKind),
        default=None,
        help="simulated robot (default: the stack's, the stepping biped unless it says else)",
    )
    p.add_argument(
        "--lockstep", action="store_true", help="simulator waits for every control command"
    )
    p.add_argument("--timeout", type=float, default=180.0, help="wall seconds before giving up")
    p.add_argument("--map", choices=("live", "static"), default="live", help="mapper mode")
    p.add_argument("--stack", type=Path, default=DEFAULT_STACK, help="stack file")
    p.add_argument("--no-rrd", action="store_true", help="skip converting the MCAP to .rrd")
    p.add_argument(
        "--stop-on-collision",
        action="store_true",
        help="end the mission at its first contact (a contact fails it in any case)",
    )
    p.add_argument(
        "--command-interface",
        choices=COMPARED,
        default=None,
        help="drive the walker by velocity commands or footstep plans (default: the stack's)",
    )
    p.add_argument(
        "--compare-interfaces",
        action="store_true",
        help="run the mission both ways (velocity, footsteps) and show them side by side",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (a list with --compare-interfaces)",
    )
    p.set_defaults(run=run)
