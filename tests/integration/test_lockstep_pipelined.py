"""A pipelined lockstep participant answers a step before it takes in what the step releases.

Two real nodes on a real router, driven by a hand-made barrier (the simulator's part): one
named `mapper` (declared pipelined in `proto.graph`) turns every scan into a grid, one named
`planner` (not pipelined) turns every pose into a path. At step 0, which releases one scan and
one pose, the planner's answer already lists the path it made of the pose; the mapper's lists
nothing, and its grid is listed by its answer to step 1, so the simulator releases it at
step 2 instead of step 1. Both answers are of the same samples in every run.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from proto import graph, keys
from proto.arrays import Array
from proto.messages import (
    Header,
    LaserScan,
    LockstepAck,
    LockstepStep,
    OccupancyGrid,
    Odometry,
    Path,
)
from services.runtime.lockstep import JOIN_STEP, NONE_YET
from services.runtime.node import Node
from tests.support import runtime_for

ROBOT = "pipe"
PERIOD_NS = 50_000_000


@contextmanager
def spinning(node: Node) -> Iterator[Node]:
    """Run `node`'s loop in a thread for the block's duration."""
    done = threading.Event()
    thread = threading.Thread(target=lambda: node.spin(until=done.is_set), daemon=True)
    thread.start()
    try:
        yield node
    finally:
        done.set()
        thread.join(timeout=5)


def _wire(mapper: Node, planner: Node) -> None:
    """The mapper makes a grid of every scan, the planner a path of every pose."""
    grid, path = mapper.publisher(keys.GRID), planner.publisher(keys.PATH)
    mapper.subscribe(
        keys.SCAN,
        lambda m, k: grid.put(OccupancyGrid(data=Array.from_numpy(np.zeros((2, 2), np.int8)))),
        mode="queue",
    )
    planner.subscribe(
        keys.POSE,
        lambda m, k: path.put(Path(waypoints=Array.from_numpy(np.zeros((1, 2))))),
        mode="queue",
    )


def test_the_pipelined_mapper_lists_its_outputs_one_step_later(router_endpoint: str) -> None:
    assert graph.lockstep_pipelined("mapper") and not graph.lockstep_pipelined("planner")
    rt = runtime_for(router_endpoint, robot=ROBOT)
    acks: dict[tuple[str, int], LockstepAck] = {}

    def on_ack(m: LockstepAck, key: str) -> None:
        acks.setdefault((m.participant, m.step), m)

    with Node("probe", rt) as drv:
        for name in ("mapper", "planner"):
            drv.subscribe(keys.ack(name), on_ack, mode="queue")
        step_pub = drv.publisher(keys.STEP)
        scan_pub, pose_pub = drv.publisher(keys.SCAN), drv.publisher(keys.POSE)
        with Node("mapper", rt) as mapper, Node("planner", rt) as planner:
            _wire(mapper, planner)
            with spinning(mapper), spinning(planner):

                def run_step(step: int, released: dict[str, int]) -> None:
                    msg = LockstepStep(
                        header=Header(stamp_ns=(step + 1) * PERIOD_NS),
                        step=step,
                        period_ns=PERIOD_NS,
                        participants=("mapper", "planner"),
                        released=released,
                    )
                    # Resent until answered, as the simulator does: the nodes' subscriptions
                    # may still be on their way through the router.
                    for _ in range(20):
                        step_pub.put(msg)
                        if drv.spin(
                            until=lambda: all((n, step) in acks for n in ("mapper", "planner")),
                            timeout_s=0.25,
                        ):
                            return
                    raise AssertionError(f"step {step} not answered by both: {sorted(acks)}")

                scan_key, pose_key = keys.SCAN.key(ROBOT), keys.POSE.key(ROBOT)
                grid_key, path_key = keys.GRID.key(ROBOT), keys.PATH.key(ROBOT)
                # The join lists the driver's keys with nothing yet, as the simulator's does:
                # then step 0 waits for their first samples.
                run_step(JOIN_STEP, {scan_key: NONE_YET, pose_key: NONE_YET})
                scan_pub.put(LaserScan(ranges=Array.from_numpy(np.ones(4, np.float32))))
                pose_pub.put(Odometry(x=0.0, y=0.0, yaw=0.0))
                run_step(0, {scan_key: 0, pose_key: 0})
                own = {scan_key: 0, pose_key: 0}
                run_step(1, {**own, **acks["mapper", 0].outputs, **acks["planner", 0].outputs})
    # The planner answered step 0 with the path it made of step 0's pose ...
    assert acks["planner", 0].outputs[path_key] == 0
    # ... the mapper answered step 0 first, then made its grid of the scan: listed at step 1.
    assert acks["mapper", 0].outputs[grid_key] == -1
    assert acks["mapper", 1].outputs[grid_key] == 0
    assert acks["planner", 1].outputs[path_key] == 0  # nothing new released at step 1
