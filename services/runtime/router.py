"""A Zenoh router in a Python process, so the stack needs no separate binary.

    python -m services.runtime.router [--listen tcp/127.0.0.1:7447] [--no-store]

Services connect to it as clients; it routes between them and exits 0 on SIGINT/SIGTERM.

It also keeps the latest sample of every latched topic (`STORED`, derived from the declared
graph in `proto`: maps, heights, cost grid, circles, goal, path, goto status, of any robot) and
answers queries for them, as a Zenoh storage would. A latched publisher answers such queries
itself, but only while it runs: with the store, a service that restarts after a crash (the
mapper, say) still finds the last map, goal and path on the bus, even when the process that
published them is the one that died. Where both answer, readers take the newer (`Node.fetch`).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType
from typing import Any

import zenoh

from proto import graph, keys
from services.runtime.config import REPO_ROOT

ROUTER_CONFIG = REPO_ROOT / "deploy" / "zenoh" / "router.json5"
STORED: tuple[keys.Topic, ...] = graph.stored_topics()  # every latched topic


class LatestStore:
    """The latest sample of each key under `key_exprs`, answering queries like a storage."""

    def __init__(self, session: zenoh.Session, key_exprs: Sequence[str]) -> None:
        # key -> (its KeyExpr, payload, encoding); the KeyExpr is built once per key, not per
        # query, as queries are answered on Zenoh's threads
        self._latest: dict[str, tuple[zenoh.KeyExpr, bytes, Any]] = {}
        self._lock = threading.Lock()
        self._decls: list[Any] = []
        for k in key_exprs:
            self._decls.append(session.declare_subscriber(k, self._on_sample))
            self._decls.append(session.declare_queryable(k, self._on_query))

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._latest.pop(key, None)
            else:
                self._latest[key] = (sample.key_expr, sample.payload.to_bytes(), sample.encoding)

    def _on_query(self, query: zenoh.Query) -> None:
        with self._lock:
            held = list(self._latest.items())
        for key, (key_expr, payload, encoding) in held:
            if query.key_expr.intersects(key_expr):
                query.reply(key, payload, encoding=encoding)

    def close(self) -> None:
        for d in self._decls:
            d.undeclare()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.runtime.router", description=__doc__)
    parser.add_argument("--config", default=str(ROUTER_CONFIG), help="router json5 config")
    parser.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="override listen endpoints"
    )
    parser.add_argument(
        "--no-store", action="store_true", help="do not keep the latest maps, goal and path"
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
        exprs = [f"{keys.ROOT}/*/{t.producer}/{t.name}" for t in STORED]  # every robot
        store = None if args.no_store else LatestStore(session, exprs)
        print(f"router {session.zid()} listening", file=sys.stderr, flush=True)
        while not stop.wait(0.2):
            pass
        if store is not None:
            store.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
