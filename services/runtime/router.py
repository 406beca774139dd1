"""A Zenoh router in a Python process, so the stack needs no separate binary.

    python -m services.runtime.router [--listen tcp/127.0.0.1:7447]

Services run as peers and connect to it; it routes between them and exits 0 on SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType

import zenoh

from services.runtime.config import REPO_ROOT

ROUTER_CONFIG = REPO_ROOT / "deploy" / "zenoh" / "router.json5"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.runtime.router", description=__doc__)
    parser.add_argument("--config", default=str(ROUTER_CONFIG), help="router json5 config")
    parser.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="override listen endpoints"
    )
    args = parser.parse_args(argv)
    conf = zenoh.Config.from_file(args.config)
    if args.listen:
        conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    with zenoh.open(conf) as session:
        print(f"router {session.zid()} listening", file=sys.stderr, flush=True)
        while not stop.wait(0.2):
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
