"""The common `main(argv)` of every service: parse the standard CLI, load config, run a Node.

    python -m services.<name> [--config STACK.toml] [--set key=value ...]
                              [--robot R] [--connect EP ...] [--listen EP ...]

The service's settings come from the `[<name>]` table of the config file, shared node settings
from `[runtime]`, the robot's body and limits from `[robot]` (for a service whose config has a
`robot` field); `--set` overrides the service table, `--set runtime.x=...` the runtime one and
`--set robot.x=...` the robot.
A bad file or value prints one line and exits 2; SIGINT/SIGTERM end the loop and exit 0.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from typing import NoReturn, TypeVar

from services.runtime.config import ConfigError, RuntimeConfig, load_config, load_robot
from services.runtime.node import Node

C = TypeVar("C")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, no usage dump
        self.exit(2, f"{self.prog}: error: {message}\n")


def standard_parser(name: str, description: str) -> argparse.ArgumentParser:
    p = _Parser(
        prog=f"python -m services.{name}" if name != "sim" else "python -m sim",
        description=description,
    )
    p.add_argument("--config", help=f"stack TOML file ([runtime] and [{name}] tables)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a setting (repeatable); runtime.KEY for node settings, robot.KEY for "
        "the robot's body and limits",
    )
    p.add_argument("--robot", help="robot id (key chunk)")
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to (repeatable)",
    )
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="zenoh endpoint to listen on (repeatable)",
    )
    return p


def load_all(name: str, tp: type[C], args: argparse.Namespace) -> tuple[C, RuntimeConfig]:
    """The service config and the runtime config from parsed standard arguments."""
    runtime_over = [o.removeprefix("runtime.") for o in args.overrides if o.startswith("runtime.")]
    robot_over = [o.removeprefix("robot.") for o in args.overrides if o.startswith("robot.")]
    own_over = [o for o in args.overrides if not o.startswith(("runtime.", "robot."))]
    if args.robot:
        runtime_over.append(f"robot={json.dumps(args.robot)}")
    if args.connect:
        runtime_over.append(f"connect={json.dumps(args.connect)}")
    if args.listen:
        runtime_over.append(f"listen={json.dumps(args.listen)}")
    rt = load_config(RuntimeConfig, args.config, runtime_over, table="runtime")
    robot = load_robot(args.config, robot_over)
    cfg = load_config(tp, args.config, own_over, table=name, robot=robot)
    return cfg, rt


def service_main(
    name: str,
    tp: type[C],
    setup: Callable[[Node, C], None],
    argv: Sequence[str] | None = None,
    description: str = "",
    own_clock: bool = False,
) -> int:
    """Parse arguments, build the Node, let `setup` wire it, and spin until stopped."""
    args = standard_parser(name, description).parse_args(argv)
    try:
        cfg, rt = load_all(name, tp, args)
        with Node(name, rt, own_clock=own_clock) as node:
            setup(node, cfg)
            node.spin()
    except ConfigError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    return 0
