"""`python -m services.stack up|down`: what `make up` and `make down` run.

`up` starts the stack of `deploy/stack.toml` under supervisord, waits until every service is
alive, sends the world's default goal, and then reports progress until Ctrl-C (or `make down`
from another shell), when it stops every process cleanly. Each run gets its own folder under
`runs/` (recording, .rrd, logs); `runs/latest` points at it.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

from proto import keys
from proto.messages import ControllerStatus, GoalStatus
from proto.messages import Path as PathMsg
from services.runtime.config import ConfigError
from services.runtime.node import Node
from services.stack import launch
from services.stack.stackfile import DEFAULT_STACK, load_stack
from services.stack.supervise import Stack, StackError

PID_FILE = "stack.pid"


def up(args: argparse.Namespace) -> int:
    stack = load_stack(args.stack)
    run_dir = launch.new_run_dir(stack, "up")
    world = args.world or stack.stack.world
    the_world = launch.load_world(world)
    overrides = launch.overrides_for(
        stack,
        run_dir,
        world=world,
        the_world=the_world,
        map_mode=args.map,
        lockstep=False,
        viz=True,
    )

    def on_signal(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt  # while starting; once running, the node's handlers take over

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    pid_file = run_dir.parent / PID_FILE
    pid_file.write_text(str(os.getpid()))
    print(f"footpath: starting the stack on world {world!r}; run folder {run_dir}", flush=True)
    try:
        with Stack(stack, run_dir, overrides) as running:
            running.wait_ready(stack.stack.ready_timeout_s)
            print(
                f"footpath: all services alive: {', '.join(sorted(running.services))}", flush=True
            )
            with Node("cli", running.runtime()) as node:
                last: dict[str, str] = {}

                def on_path(p: PathMsg, key: str) -> None:
                    stats = f"{p.length_m:.1f} m, {p.planning_time_ms:.1f} ms"
                    print(
                        f"footpath: path {p.status} by {p.planner}: {stats} {p.message}", flush=True
                    )

                def on_status(s: ControllerStatus, key: str) -> None:
                    if last.get("state") != s.state:
                        last["state"] = s.state
                        print(f"footpath: controller {s.state} {s.message}".rstrip(), flush=True)

                def on_goal_status(g: GoalStatus, key: str) -> None:
                    if g.state != "accepted":  # plans show on the path key
                        print(f"footpath: goal {g.goal_id} {g.state}: {g.message}", flush=True)

                node.subscribe(keys.PATH, on_path, mode="queue")
                node.subscribe(keys.GOAL_STATUS, on_goal_status, mode="queue")
                node.subscribe(keys.CONTROLLER_STATUS, on_status, mode="queue")
                if stack.stack.send_default_goal:
                    goal = launch.default_goal(the_world, goal_id="default")
                    launch.publish_goal_when_ready(node, goal)
                    print(
                        f"footpath: sent the default goal ({goal.x:.2f}, {goal.y:.2f})", flush=True
                    )
                print(
                    f"footpath: recording to {run_dir}; Ctrl-C or `make down` stops the stack",
                    flush=True,
                )
                node.spin()  # the node's own SIGINT/SIGTERM handlers end this
    except (StackError, ConfigError) as exc:
        print(f"footpath: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        pass
    finally:
        pid_file.unlink(missing_ok=True)
    print(f"footpath: stopped; recording in {run_dir}", flush=True)
    return 0


def down(args: argparse.Namespace) -> int:
    stack = load_stack(args.stack)
    pid_file = stack.run_dir() / PID_FILE
    try:
        pid = int(pid_file.read_text())
    except (OSError, ValueError):
        print("footpath: no stack is running (no runs/stack.pid)")
        return 0
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        pid_file.unlink(missing_ok=True)
        print("footpath: the stack was not running")
        return 0
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            print("footpath: stack stopped")
            return 0
        time.sleep(0.1)
    print("footpath: the stack did not stop within 30 s", file=sys.stderr)
    return 1


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.stack", description=__doc__)
    parser.add_argument("--stack", type=Path, default=DEFAULT_STACK, help="stack file")
    sub = parser.add_subparsers(dest="cmd", required=True)
    p_up = sub.add_parser("up", help="run the stack in the foreground")
    p_up.add_argument("--world", help="world name or file (default: the stack file's)")
    p_up.add_argument("--map", choices=("live", "static"), default="live", help="mapper mode")
    p_up.set_defaults(run=up)
    p_down = sub.add_parser("down", help="stop a stack started with `up`")
    p_down.set_defaults(run=down)
    args = parser.parse_args(argv)
    try:
        code: int = args.run(args)
    except ConfigError as exc:
        print(f"footpath: error: {exc}", file=sys.stderr)
        return 2
    return code


if __name__ == "__main__":
    sys.exit(main())
