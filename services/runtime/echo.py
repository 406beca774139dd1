"""A minimal service used by the runtime's own tests: counts goals and echoes them as a path.

    python -m services.runtime.echo --connect tcp/127.0.0.1:7447

It subscribes `nav/goal` (queue mode) and, for each goal, publishes a one-waypoint `Path` on
`planner/path` with the goal's id, so a test can see typed messages cross two real processes,
and count through diagnostics that bad samples were dropped while good ones kept flowing.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import msgspec
import numpy as np

from proto import keys
from proto.arrays import Array
from proto.messages import Path, PositionGoal
from services.runtime.node import Node
from services.runtime.service import service_main


class EchoConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """No settings beyond the runtime's."""


def setup(node: Node, cfg: EchoConfig) -> None:
    path_pub = node.publisher(keys.PATH)
    node.values["goals"] = 0.0

    def on_goal(goal: PositionGoal, key: str) -> None:
        node.values["goals"] += 1
        node.values["last_goal_x"] = goal.x
        path_pub.put(
            Path(
                goal_id=goal.goal_id,
                planner="echo",
                waypoints=Array.from_numpy(np.array([[goal.x, goal.y]]), "<f8"),
            )
        )

    node.subscribe(keys.GOAL, on_goal, mode="queue")


def main(argv: Sequence[str] | None = None) -> int:
    return service_main("echo", EchoConfig, setup, argv, description=__doc__)


if __name__ == "__main__":
    sys.exit(main())
