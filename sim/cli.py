"""`footpath worlds`: list the simulator's worlds and check world files.

    footpath worlds                      # every shipped world: obstacles, start, goal, bounds
    footpath worlds my_world.toml maze   # these only (a name, a world file or a map file)
    footpath worlds --check --json

A world that does not load prints its error (`file:line: problem`); `--check` also verifies
that the default goal can be reached keeping `--margin` from every obstacle. The exit code is
1 if any world failed, else 0.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from services.runtime.config import stack_robot
from sim.world import InvalidWorld, available_worlds, load_world


def describe(name: str, check: bool, margin_m: float, resolution_m: float | None) -> dict[str, Any]:
    """One world's summary; `error` is set when it does not load or fails the check."""
    try:
        w = load_world(name, resolution_m)
    except InvalidWorld as exc:
        return {"world": name, "error": str(exc)}
    out: dict[str, Any] = {
        "world": w.name,
        "source": w.source,
        "boxes": len(w.boxes),
        "cylinders": len(w.cylinders),
        "start": list(w.start),
        "goal": list(w.goal) if w.goal else None,
        "bounds": list(w.bounds()),
    }
    if check and w.goal is not None:
        ok = w.reachable(w.start[:2], w.goal, margin_m)
        out["goal_reachable"] = ok
        if not ok:
            out["error"] = (
                f"{w.source}: the default goal cannot be reached with {margin_m} m margin"
            )
    return out


def run(args: argparse.Namespace) -> int:
    names = args.worlds or available_worlds()
    margin = stack_robot().safety_margin_m if args.margin is None else args.margin
    rows = [describe(n, args.check, margin, args.resolution) for n in names]
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            if "boxes" in r:
                goal = "none" if r["goal"] is None else f"({r['goal'][0]:g}, {r['goal'][1]:g})"
                ok = r.get("goal_reachable")
                reach = "" if ok is None else ", goal reachable" if ok else ", GOAL UNREACHABLE"
                print(
                    f"{r['world']}: {r['boxes']} boxes, {r['cylinders']} cylinders, start "
                    f"({r['start'][0]:g}, {r['start'][1]:g}), goal {goal}{reach}"
                )
            if "error" in r and "boxes" not in r:
                print(r["error"], file=sys.stderr)
    return 1 if any("error" in r for r in rows) else 0


def register(sub: Any) -> None:
    p = sub.add_parser("worlds", help="list the simulator's worlds, check world files")
    p.add_argument("worlds", nargs="*", help="world names, world files or map files")
    p.add_argument("--check", action="store_true", help="check the default goal is reachable")
    p.add_argument(
        "--margin", type=float, help="clearance for --check, m (default: the [robot] table's)"
    )
    p.add_argument("--resolution", type=float, help="cell size for image / .npy maps, m")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(run=run)
