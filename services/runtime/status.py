"""`footpath status`: which services are alive (liveliness) and their latest diagnostics."""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import msgspec

from proto import codec, keys
from proto.messages import Diagnostics
from services.runtime.config import RuntimeConfig
from services.runtime.node import open_session


def collect(rt: RuntimeConfig, wait_s: float) -> dict[str, Any]:
    """Alive services of `rt.robot` and the diagnostics each publishes within `wait_s`."""
    diags: dict[str, Diagnostics] = {}
    with open_session(rt) as session:
        alive = sorted(
            keys.parse(str(r.ok.key_expr)).producer
            for r in session.liveliness().get(keys.alive_pattern(rt.robot), timeout=wait_s)
            if r.ok is not None
        )

        def on_diag(sample: Any) -> None:
            try:
                d = codec.decode_as(Diagnostics, sample.payload.to_bytes(), str(sample.key_expr))
            except codec.ProtoDecodeError:
                return
            diags[d.service] = d

        sub = session.declare_subscriber(
            f"{keys.ROOT}/{rt.robot}/*/{keys.DIAGNOSTICS_NAME}", on_diag
        )
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and not set(alive) <= set(diags):
            time.sleep(0.05)
        sub.undeclare()
    return {
        "robot": rt.robot,
        "alive": alive,
        "diagnostics": {k: msgspec.to_builtins(v) for k, v in diags.items()},
    }


def run(args: argparse.Namespace) -> int:
    connect = tuple(args.connect) if args.connect else RuntimeConfig().connect
    rt = RuntimeConfig(robot=args.robot, connect=connect)
    report = collect(rt, args.wait)
    if args.json:
        print(json.dumps(report))
        return 0 if report["alive"] else 1
    if not report["alive"]:
        print(f"no footpath service of robot {args.robot!r} is alive at {', '.join(rt.connect)}")
        return 1
    print(f"robot {args.robot}: {len(report['alive'])} services alive")
    for name in report["alive"]:
        d = report["diagnostics"].get(name)
        if d is None:
            print(f"  {name:<12} alive (no diagnostics yet)")
            continue
        rates = ", ".join(
            f"{k.split('/', 2)[-1]} {v:.1f} Hz" for k, v in sorted(d["rates_hz"].items()) if v > 0
        )
        errs = sum(d["decode_errors"].values())
        print(
            f"  {name:<12} {d['level']:<5} up {d['uptime_s']:.0f} s  decode errors {errs}  {rates}"
        )
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("status", help="show which services are alive, their rates and errors")
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT")
    p.add_argument("--wait", type=float, default=1.5, help="seconds to wait for diagnostics")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)
