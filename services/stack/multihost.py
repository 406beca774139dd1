"""The whole stack over the three hosts of `deploy/multihost/netns.sh`, and a mission watcher.

    python -m services.stack.multihost up [--world office] [--map live|static]
    python -m services.stack.multihost watch --connect tcp/10.77.0.1:7447 [--goal X,Y]
    python -m services.stack.multihost down

`up` makes the hosts (sim 10.77.0.1, nav 10.77.0.2, rec 10.77.0.3, each with its own router)
and starts every service of `deploy/stack.toml` on its host with `run_stack.sh`: the simulator
on sim; mapper, planner and controller on nav; the recorder on rec (`PLACEMENT`). Each service
gets the same per-launch overrides `make up` gives it (world, live-map bounds or static map),
writes its log to the run folder, and prints nothing here; `up` prints the run folder, the
recording's path and the services' pids. `down` stops everything on the hosts and removes them
(`netns.sh down`: SIGTERM first, so the recorder finishes its file).

`watch` is a mission client for any host: it publishes a goal (default: the world's own) once
the planner listens and a costmap exists, then prints one JSON line per event, stamped with
`time.monotonic()` (one clock for every namespace of the machine): `goal`, every `pose`
(simulated stamp, x, y, forward speed vx), every `cmd_vel` that reaches its host, `contact`,
and each change of the controller's `status` for its goal. It exits once the goal is reached.
Run on host sim it keeps seeing the robot while sim's cable is cut, which is how
`tests/system/test_multihost_mission.py` times the stop.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from proto import keys
from proto.messages import ContactEvent, ControllerStatus, Odometry, PositionGoal, VelocityCommand
from services.runtime.config import REPO_ROOT, ConfigError, RuntimeConfig
from services.runtime.netns import HOSTS, Hosts, JsonPrinter, NetnsError
from services.runtime.node import Node
from services.stack import launch
from services.stack.stackfile import DEFAULT_STACK, load_stack

RUN_STACK = REPO_ROOT / "deploy" / "multihost" / "run_stack.sh"
# Which host runs which service of the stack file (the router of each host is netns.sh's).
PLACEMENT: tuple[tuple[str, str], ...] = (
    ("sim", "sim"),
    ("sim", "monitor"),  # the last gate before the motors sits with them
    ("nav", "mapper"),
    ("nav", "planner"),
    ("nav", "controller"),
    ("rec", "recorder"),
)


def start_services(
    hosts: Hosts,
    run_dir: Path,
    *,
    world: str = "office",
    map_mode: str = "live",
    stack_path: Path = DEFAULT_STACK,
) -> dict[str, int]:
    """Start the stack's services on their hosts (`PLACEMENT`); returns {service: pid}."""
    stack = load_stack(stack_path)
    the_world = launch.load_world(world)
    over = launch.overrides_for(
        stack, run_dir, world=world, the_world=the_world, map_mode=map_mode,
        lockstep=False, viz=False,
    )  # fmt: skip
    env = dict(hosts.env, FOOTPATH_RUN_DIR=str(run_dir))
    pids: dict[str, int] = {}
    for host, name in PLACEMENT:
        sets = [a for s in over.get(name, []) for a in ("--set", s)]
        cmd = [str(RUN_STACK), "--bg", host, stack.process(name).module,
               "--config", str(stack_path), *sets]  # fmt: skip
        done = subprocess.run(cmd, check=False, env=env, capture_output=True, text=True, timeout=30)
        if done.returncode != 0:
            raise NetnsError(f"starting {name} on {host} failed: {done.stderr.strip()}")
        pids[name] = int(done.stdout.strip())
    return pids


def watch(rt: RuntimeConfig, goal_xy: tuple[float, float] | None, world: str) -> bool:
    """Send a goal and print the mission's events until it is reached (True) or stopped."""
    emit = JsonPrinter()
    goal_id = f"multihost-{time.time_ns()}"
    done = {"reached": False}
    last_state = {"state": ""}

    def on_pose(m: Odometry, key: str) -> None:
        emit("pose", stamp_ns=m.header.stamp_ns, x=m.x, y=m.y, vx=m.vx)

    def on_cmd(m: VelocityCommand, key: str) -> None:
        emit("cmd_vel", seq=m.header.seq, vx=m.vx, wz=m.wz)

    def on_contact(m: ContactEvent, key: str) -> None:
        emit("contact", stamp_ns=m.header.stamp_ns)

    def on_status(m: ControllerStatus, key: str) -> None:
        if m.goal_id == goal_id and m.state != last_state["state"]:
            last_state["state"] = m.state
            emit("status", state=m.state, distance_to_goal_m=m.distance_to_goal_m)
            done["reached"] = done["reached"] or m.state == "reached"

    with Node("watch", rt) as node:
        node.subscribe(keys.POSE, on_pose, mode="queue")
        node.subscribe(keys.CMD_VEL, on_cmd, mode="queue")
        node.subscribe(keys.CONTACT, on_contact, mode="queue")
        node.subscribe(keys.CONTROLLER_STATUS, on_status, mode="queue")
        emit("ready")
        if goal_xy is None:
            goal_xy = launch.world_goal(launch.load_world(world))
        goal = PositionGoal(goal_id=goal_id, x=goal_xy[0], y=goal_xy[1])
        launch.publish_goal_when_ready(node, goal, timeout_s=120.0)
        emit("goal", goal_id=goal_id, x=goal.x, y=goal.y)
        node.spin(until=lambda: done["reached"])
        node.spin(timeout_s=0.5)  # the last poses after arrival
    return done["reached"]


def _pair(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y in metres, got {text!r}") from None
    return x, y


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.stack.multihost", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    sub = p.add_subparsers(dest="cmd", required=True)
    up = sub.add_parser("up", help="make the three hosts and start the stack on them")
    up.add_argument("--world", default="office")
    up.add_argument("--map", choices=("live", "static"), default="live")
    up.add_argument("--run-dir", type=Path, default=None, help="default: runs/multihost-<stamp>")
    sub.add_parser("down", help="stop everything on the hosts and remove them")
    w = sub.add_parser("watch", help="send a goal and print the mission's events (JSON lines)")
    w.add_argument("--connect", action="append", required=True, metavar="ENDPOINT")
    w.add_argument("--goal", type=_pair, default=None, metavar="X,Y")
    w.add_argument("--world", default="office", help="whose default goal to send")
    w.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    args = p.parse_args(argv)
    prefix = os.environ.get("FOOTPATH_NETNS_PREFIX", "fp")
    try:
        if args.cmd == "up":
            run_dir = args.run_dir or launch.new_run_dir(load_stack(), "multihost")
            run_dir.mkdir(parents=True, exist_ok=True)
            hosts = Hosts(prefix)
            hosts.up()
            pids = start_services(hosts, run_dir.resolve(), world=args.world, map_mode=args.map)
            print(f"stack up on hosts {', '.join(HOSTS)} (prefix {prefix}); run {run_dir}")
            print(f"recording: {launch.mcap_path(run_dir)}")
            for name, pid in pids.items():
                print(f"  {name}: pid {pid}")
        elif args.cmd == "down":
            Hosts(prefix).down()
            print(f"hosts down (prefix {prefix})")
        else:
            rt = RuntimeConfig(robot=args.robot, connect=tuple(args.connect))
            return 0 if watch(rt, args.goal, args.world) else 1
    except (NetnsError, ConfigError, ValueError) as exc:
        print(f"multihost: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

__all__ = ["PLACEMENT", "start_services", "watch"]
