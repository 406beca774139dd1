"""The `footpath` command: one entry point, one subcommand per capability.

Each subcommand lives beside the service it belongs to, in a module with
`register(subparsers)` that adds its parser and sets `run=fn(args) -> int`. A bad argument or
a failing command prints one line naming the problem and exits non-zero; set FOOTPATH_DEBUG=1
to see the traceback instead.
"""

from __future__ import annotations

import argparse
import faulthandler
import importlib
import os
import signal
import sys
from collections.abc import Sequence
from typing import NoReturn

# Modules that provide subcommands, in help order.
COMMAND_MODULES: tuple[str, ...] = (
    "services.runtime.status",
    "services.stack.goal",
    "services.stack.mission",
    "services.stack.graph",
    "services.replay.cli",
    "services.export.cli",
    "services.mapper.cli",
    "services.planner.cli",
    "sim.cli",
)


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a bad argument in one line instead of a usage dump."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="footpath", description="Safe navigation for a bipedal robot.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        code: int = args.run(args)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:
        if os.environ.get("FOOTPATH_DEBUG"):
            raise
        print(f"footpath {args.command}: error: {exc}", file=sys.stderr)
        return 1
    return code


def entry() -> None:
    # `kill -USR1 <pid>` prints every thread's stack to stderr: what a stuck command waits on.
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    sys.exit(main())


if __name__ == "__main__":
    entry()
