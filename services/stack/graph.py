"""`footpath graph`: the declared process graph (nodes, topics, QoS) as text, JSON or a picture.

    footpath graph                 # one line per topic: key, type, QoS, who publishes / reads
    footpath graph --json          # the whole graph as one JSON object
    footpath graph --dot           # Graphviz DOT on stdout
    footpath graph --png graph.png # or --svg graph.svg: rendered with Graphviz's `dot`

Everything comes from `proto.keys` (topics and their delivery) and `proto.graph` (nodes).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
from pathlib import Path
from typing import Any

from proto import graph


class GraphRenderError(RuntimeError):
    """The picture could not be rendered (no Graphviz, or `dot` failed)."""


def text() -> str:
    d = graph.describe()
    rows = []
    for t in d["topics"]:
        cc = t["congestion_control"]
        qos = ("latched " if t["latched"] else "") + (
            f"{cc['realtime']} in real time, else {cc['lockstep']}"
            if cc["realtime"] != cc["lockstep"]
            else cc["realtime"]
        )
        rows.append(
            f"{t['key']:<34} {t['type']:<17} {qos:<32} "
            f"{','.join(t['published_by']) or '-'} -> {','.join(t['read_by']) or '-'}"
            f"  (publish: {','.join(t['publish_roles'])})"
        )
    for s in d["services"]:
        rows.append(
            f"{s['key']:<34} {s['request'] + '->' + s['reply']:<50} "
            f"served by {','.join(s['served_by'])}"
        )
    steps = [
        f"{n['name']} ({n['lockstep_timeout_s']:g} s)"
        for n in d["nodes"]
        if n["lockstep_timeout_s"]
    ]
    rows.append(f"lockstep participants (timeout): {', '.join(steps)}")
    return "\n".join(rows) + "\n"


def render(fmt: str, out: Path) -> Path:
    """Render the graph to `out` in `fmt` ("png" or "svg") with Graphviz's `dot`."""
    dot = shutil.which("dot")
    if dot is None:
        raise GraphRenderError("Graphviz's `dot` is not installed (apt-get install graphviz)")
    proc = subprocess.run(
        [dot, f"-T{fmt}", "-o", str(out)],
        input=graph.to_dot(),
        text=True,
        capture_output=True,
        check=False,
        timeout=60,
    )
    if proc.returncode != 0:
        raise GraphRenderError(f"dot failed: {proc.stderr.strip()}")
    return out


def run(args: argparse.Namespace) -> int:
    if args.json:
        print(graph.to_json())
    elif args.dot:
        print(graph.to_dot(), end="")
    elif args.png or args.svg:
        fmt, out = ("png", args.png) if args.png else ("svg", args.svg)
        print(render(fmt, out))
    else:
        print(text(), end="")
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("graph", help="the declared process graph: nodes, topics, QoS")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--json", action="store_true", help="print the graph as one JSON object")
    g.add_argument("--dot", action="store_true", help="print Graphviz DOT")
    g.add_argument("--png", type=Path, help="render a PNG picture to this file")
    g.add_argument("--svg", type=Path, help="render an SVG picture to this file")
    p.set_defaults(run=run)
