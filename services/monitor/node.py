"""The collision monitor's node: gates every raw velocity command against the latest scan.

    python -m services.monitor [--config STACK.toml] [--set zones.KEY=value] [--connect EP]

Subscribes the simulator's 2-D scan (turned into `base` points as it arrives, REP 117 ranges
filtered and counted), the walker's state (its stopping distance now) and the raw body-frame
commands; publishes, for each raw command, the gated command with the raw command's stamp
(`services.monitor.core.gate_latest`: stop, slowdown or approach by time to collision, and a
stop while the scan or the walker's state is missing or stale, or the scan is blind). What it
did is in its `Diagnostics` values (action, scale, time to collision, clearance, counts) and
logged when the action changes.

The topics come in a `MonitorTopics`; the process (`main`) sits between the controller
(`CMD_VEL`) and the simulator (`MONITOR_CMD_VEL`, which the stack's simulator obeys), as the
graph declares.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import msgspec

from proto import keys
from proto.keys import Topic
from proto.messages import Header, LaserScan, VelocityCommand, WalkerState
from proto.robot import RobotSpec
from services.monitor.core import (
    Action,
    Check,
    MonitorConfig,
    ScanPoints,
    gate_latest,
    scan_points,
    warm_up,
)
from services.runtime.node import Node
from services.runtime.service import service_main

log = logging.getLogger("footpath.monitor")

# The action as a number for the diagnostics' values (floats only).
ACTION_CODE: Final[dict[Action, float]] = {
    "none": 0.0,
    "slowdown": 1.0,
    "approach": 2.0,
    "stop": 3.0,
}


class MonitorNodeConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`[monitor]` table of the stack config: the zones and the robot (the `[robot]` table)."""

    zones: MonitorConfig = msgspec.field(default_factory=MonitorConfig)
    robot: RobotSpec = msgspec.field(default_factory=RobotSpec)


@dataclass(frozen=True)
class MonitorTopics:
    """Where the monitor reads and writes."""

    scan: Topic  # LaserScan, the 2-D lidar
    walker: Topic  # WalkerState, for its stopping distance
    cmd_in: Topic  # VelocityCommand, the raw command
    cmd_out: Topic  # VelocityCommand, the gated command


class MonitorNode:
    """Wires `gate_latest` to the bus."""

    def __init__(self, node: Node, cfg: MonitorNodeConfig, topics: MonitorTopics) -> None:
        self.node = node
        self.cfg = cfg
        warm_up()  # before subscribing: the first scan must not wait on numba
        self.scan: ScanPoints | None = None  # the latest scan's base points
        self.scan_stamp_ns = 0
        self.stop_distance_m: float | None = None
        self.walker_stamp_ns = 0
        self._last_action: Action | None = None
        self._last_reason = ""
        self.cmd_pub = node.publisher(topics.cmd_out, express=True)
        node.subscribe(topics.scan, self.on_scan, mode="latest")
        node.subscribe(topics.walker, self.on_walker, mode="latest")
        node.subscribe(topics.cmd_in, self.on_cmd, mode="queue", depth=64)
        for name in ("invalid_beams", "no_return_beams", "stops", "slowdowns", "approaches"):
            node.values[name] = 0.0

    def on_scan(self, msg: LaserScan, key: str) -> None:
        sp = scan_points(msg, self.cfg.robot.mounts.lidar)
        self.scan = sp
        self.scan_stamp_ns = msg.header.stamp_ns
        v = self.node.values
        v["invalid_beams"] += sp.invalid
        v["no_return_beams"] += sp.no_return
        v["scan_points"] = float(len(sp.points))

    def on_walker(self, msg: WalkerState, key: str) -> None:
        self.stop_distance_m = msg.stop_distance_m
        self.walker_stamp_ns = msg.header.stamp_ns

    def on_cmd(self, msg: VelocityCommand, key: str) -> None:
        c = gate_latest(
            self.scan,
            self.scan_stamp_ns,
            self.stop_distance_m,
            self.walker_stamp_ns,
            self.node.clock.now_ns(),
            msg.vx,
            msg.vy,
            msg.wz,
            self.cfg.robot,
            self.cfg.zones,
        )
        self.cmd_pub.put(
            VelocityCommand(
                header=Header(stamp_ns=msg.header.stamp_ns, frame_id="base"),
                vx=float(c.vx),
                vy=float(c.vy),
                wz=float(c.wz),
            )
        )
        self._report(c)

    def _report(self, c: Check) -> None:
        v = self.node.values
        v["action"] = ACTION_CODE[c.action]
        v["scale"] = c.scale
        v["time_to_collision_s"] = min(c.time_to_collision_s, 1e9)  # diagnostics: finite
        v["clearance_m"] = min(c.clearance_m, 1e9)
        if c.action not in (self._last_action, "none"):  # count episodes, not checks
            v[{"stop": "stops", "slowdown": "slowdowns", "approach": "approaches"}[c.action]] += 1
        if c.action != self._last_action or c.reason != self._last_reason:
            log.info(
                "%s%s (scale %.2f, time to collision %.2f s, clearance %.2f m)",
                c.action,
                f": {c.reason}" if c.reason else "",
                c.scale,
                c.time_to_collision_s,
                c.clearance_m,
            )
        self._last_action, self._last_reason = c.action, c.reason
        self.node.status_message = c.action + (f": {c.reason}" if c.reason else "")


def setup(node: Node, cfg: MonitorNodeConfig) -> None:
    MonitorNode(
        node, cfg, MonitorTopics(keys.SCAN, keys.WALKER, keys.CMD_VEL, keys.MONITOR_CMD_VEL)
    )


def main(argv: Sequence[str] | None = None) -> int:
    return service_main("monitor", MonitorNodeConfig, setup, argv, description=__doc__)
