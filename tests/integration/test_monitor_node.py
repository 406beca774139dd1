"""The collision monitor process on a real router: raw commands in, gated commands out.

A stand-in plays the controller (raw commands) and the simulator (scans and walker states,
stamped on the wall clock, which the monitor follows without a simulator clock). Each raw
command must come back gated, with its own stamp: stopped before the first scan, passed
unchanged in the open, stopped with a wall just ahead, stopped on a stale scan, and the
monitor still running after a malformed sample.
"""

from __future__ import annotations

import math
import subprocess
import time
from collections.abc import Iterator

import numpy as np
import pytest

from proto import keys
from proto.arrays import Array
from proto.messages import Header, LaserScan, VelocityCommand, WalkerState
from services.runtime.config import RuntimeConfig
from services.runtime.node import Node
from tests import support

BEAMS = 360
MAX_AGE_S = 5.0  # the monitor's input age limits in this test (s)


@pytest.fixture
def monitor(router_endpoint: str) -> Iterator[subprocess.Popen[bytes]]:
    # Inputs may age a while on a loaded machine between the stand-in's scan and its command.
    ages = [f"zones.max_scan_age_s={MAX_AGE_S}", f"zones.max_walker_age_s={MAX_AGE_S}"]
    proc = support.python_process(
        ["-m", "services.monitor", "--connect", router_endpoint]
        + [a for s in ages for a in ("--set", s)]
    )
    yield proc
    assert support.stop_process(proc) == 0


def _scan(stamp_ns: int, ranges_m: float) -> LaserScan:
    return LaserScan(
        header=Header(stamp_ns=stamp_ns, frame_id="lidar"),
        angle_min_rad=-math.pi,
        angle_increment_rad=2 * math.pi / BEAMS,
        range_min_m=0.1,
        range_max_m=20.0,
        ranges=Array.from_numpy(np.full(BEAMS, ranges_m, np.float32), "<f4"),
    )


def _walker(stamp_ns: int) -> WalkerState:
    return WalkerState(
        header=Header(stamp_ns=stamp_ns),
        walker="stepping",
        mode="walking",
        stance="left",
        capture_x=0.0,
        capture_y=0.0,
        stop_distance_m=0.3,
        rest_x=0.0,
        rest_y=0.0,
    )


def test_the_monitor_gates_every_command_by_the_latest_scan(
    runtime: RuntimeConfig, monitor: subprocess.Popen[bytes]
) -> None:
    gated: list[VelocityCommand] = []
    with Node("tester", runtime) as node:
        node.subscribe(keys.MONITOR_CMD_VEL, lambda m, k: gated.append(m), mode="queue")
        cmd = node.publisher(keys.CMD_VEL)
        scan = node.publisher(keys.SCAN)
        walker = node.publisher(keys.WALKER)
        support.wait_for(
            lambda: cmd.has_subscribers and scan.has_subscribers and walker.has_subscribers,
            30,
            "the monitor's subscriptions",
        )

        def gate(vx: float) -> VelocityCommand:
            """Send a raw command; the gated command with its stamp."""
            stamp = time.time_ns()
            n = len(gated)
            cmd.put(VelocityCommand(header=Header(stamp_ns=stamp, frame_id="base"), vx=vx))
            assert node.spin(
                until=lambda: any(g.header.stamp_ns == stamp for g in gated[n:]), timeout_s=10
            ), "no gated command"
            return next(g for g in gated[n:] if g.header.stamp_ns == stamp)

        def sense(ranges_m: float, age_s: float = 0.0) -> None:
            """A scan and a walker state, then time for the monitor to take them in."""
            now = time.time_ns() - round(age_s * 1e9)
            scan.put(_scan(now, ranges_m))
            walker.put(_walker(time.time_ns()))
            node.spin(timeout_s=0.3)

        assert gate(0.5).vx == 0.0  # no scan yet: it cannot vouch for the way
        sense(math.inf)  # nothing within range
        assert gate(0.5).vx == pytest.approx(0.5)
        sense(0.5)  # a wall all round, 0.5 m from the lidar: 0.25 m from the body
        assert gate(0.5).vx == 0.0
        assert gate(0.0).vx == 0.0  # a zero command stays zero
        sense(math.inf, age_s=2 * MAX_AGE_S)  # the latest scan is too old
        assert gate(0.5).vx == 0.0
        # A malformed sample on its input is counted, not fatal.
        node.session.put(keys.SCAN.key(node.robot), b"\x00not msgpack")
        sense(math.inf)
        assert gate(0.5).vx == pytest.approx(0.5)
    assert monitor.poll() is None
