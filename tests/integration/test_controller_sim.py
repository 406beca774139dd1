"""The controller process walking the simulator process (lockstep, office world) along a route.

Real processes on a real router: `python -m sim --mode lockstep`, `python -m services.controller`,
and this test publishing a path through the office's south-west room into the corridor. It
checks that the walk ends "reached" at the path's end, touches nothing (no ContactEvent), and
stays within the pursuit tracker's 15 cm cross-track bar on every pose the simulator reports.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Iterator

import numpy as np
import pytest

from proto import keys
from proto.arrays import Array
from proto.messages import ContactEvent, ControllerStatus, Header, Odometry, Path
from services.controller.geometry import Polyline
from services.runtime.config import RuntimeConfig
from services.runtime.node import Node
from tests.support import python_process, stop_process

try:
    _HAS_SIM = importlib.util.find_spec("sim.node") is not None
except ModuleNotFoundError:  # no `sim` package at all
    _HAS_SIM = False
if not _HAS_SIM:
    pytest.skip("the simulator process (sim/node.py) is not in this tree", allow_module_level=True)

# South-west room door, up into the corridor and east along it (office world, m).
ROUTE = [(2.0, 2.0), (3.2, 3.2), (3.2, 6.6), (3.6, 7.0), (8.0, 7.0)]


@pytest.fixture(scope="module")
def stack(router_endpoint: str) -> Iterator[None]:
    # The barrier waits for the controller alone: no mapper or planner runs here.
    sim = python_process(
        ["-m", "sim", "--connect", router_endpoint, "--mode", "lockstep", "--world", "office",
         "--set", 'lockstep_participants=["controller"]']
    )  # fmt: skip
    ctl = python_process(["-m", "services.controller", "--connect", router_endpoint])
    try:
        yield
    finally:
        codes = (stop_process(ctl), stop_process(sim))
        assert codes == (0, 0), f"exit codes controller/sim: {codes}"


def test_route_keeps_clearance_in_the_world() -> None:
    from sim.world import load_world

    world = load_world("office")
    line = Polyline(ROUTE)
    samples = np.array([line.point_at(s) for s in np.arange(0.0, line.length_m, 0.05)])
    # The route keeps the 0.35 m planning margin from every obstacle surface.
    assert world.distance_to_obstacles(samples).min() >= 0.35


def test_controller_walks_the_simulator_to_the_goal(stack: None, runtime: RuntimeConfig) -> None:
    poses: list[Odometry] = []
    contacts: list[ContactEvent] = []
    status: list[ControllerStatus] = []
    with Node("ctlsimtest", runtime) as node:
        node.subscribe(keys.POSE, lambda m, k: poses.append(m), mode="queue")
        node.subscribe(keys.CONTACT, lambda m, k: contacts.append(m), mode="queue")
        node.subscribe(keys.CONTROLLER_STATUS, lambda m, k: status.append(m), mode="queue")
        path_pub = node.publisher(keys.PATH, latched=True)
        assert node.spin(until=lambda: bool(poses), timeout_s=30.0), "no pose from the simulator"
        msg = Path(
            header=Header(stamp_ns=poses[-1].header.stamp_ns),
            goal_id="sim1",
            waypoints=Array.from_numpy(np.array(ROUTE), "<f8"),
        )

        def taken() -> bool:
            return any(s.goal_id == "sim1" for s in status)

        for _ in range(20):  # re-put until the controller shows it took the path
            path_pub.put(msg)
            if node.spin(until=taken, timeout_s=0.5):
                break
        assert taken(), "the controller never took the path"

        def done() -> bool:
            return bool(status) and status[-1].goal_id == "sim1" and status[-1].state == "reached"

        assert node.spin(until=done, timeout_s=90.0), f"not reached: last status {status[-1:]}"
    line = Polyline(ROUTE)
    walked = [p for p in poses if p.header.stamp_ns >= msg.header.stamp_ns]
    errors = [abs(line.project(p.x, p.y).cross_track_m) for p in walked]
    assert len(walked) > 100
    assert max(errors) <= 0.15, f"max cross-track {max(errors):.3f} m"
    assert not contacts, f"contacts: {contacts[:3]}"
    end = walked[-1]
    assert math.hypot(end.x - ROUTE[-1][0], end.y - ROUTE[-1][1]) <= 0.25
    assert {s.state for s in status} >= {"following", "reached"}
