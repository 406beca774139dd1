"""The router keeps the latest latched samples: a restarted service finds them on the bus.

A real router process and real Zenoh sessions on loopback. A goal and a path published by a
node that has since exited are still fetched by a new node; with both a live latched publisher
and the store answering, readers take the newer message, also through `fetch_latest`; and a
router started with `--no-store` forgets them with their publisher.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from proto import keys
from proto.arrays import Array
from proto.messages import Header, PositionGoal
from proto.messages import Path as PathMsg
from services.runtime.node import Node
from tests.support import free_port, python_process, runtime_for, stop_process, wait_for


@contextmanager
def _router(*extra: str) -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = python_process(["-m", "services.runtime.router", "--listen", endpoint, *extra])
    port = int(endpoint.rsplit(":", 1)[1])

    def listening() -> bool:
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0

    try:
        wait_for(listening, 10, f"router on {endpoint}")
        yield endpoint
    finally:
        stop_process(proc)


def _path(goal_id: str) -> PathMsg:
    return PathMsg(goal_id=goal_id, waypoints=Array.from_numpy(np.array([[0.0, 0.0], [1.0, 2.0]])))


def _publish_and_leave(endpoint: str, goal_id: str, store: bool = True) -> None:
    """A short-lived node that publishes a goal and a path (latched), then exits."""
    with Node("store_probe", runtime_for(endpoint)) as node:
        goal = node.publisher(keys.GOAL, latched=True)
        path = node.publisher(keys.PATH, latched=True)
        # the router's store is a subscriber: wait until the session knows of it
        if store:
            wait_for(lambda: goal.has_subscribers and path.has_subscribers, 5, "the store")
        else:
            time.sleep(0.5)
        goal.put(PositionGoal(goal_id=goal_id, x=3.0, y=4.0))
        path.put(_path(goal_id))
        time.sleep(0.3)  # let the samples reach the router before the session closes


def test_latest_goal_and_path_outlive_their_publisher() -> None:
    with _router() as endpoint:
        _publish_and_leave(endpoint, "g-old")
        with Node("store_reader", runtime_for(endpoint)) as node:
            goal = node.fetch(keys.GOAL, timeout_s=2.0)
            path = node.fetch(keys.PATH, timeout_s=2.0)
        assert isinstance(goal, PositionGoal) and (goal.goal_id, goal.x, goal.y) == ("g-old", 3, 4)
        assert isinstance(path, PathMsg) and path.goal_id == "g-old"
        assert path.waypoints.to_numpy((None, 2)).tolist() == [[0.0, 0.0], [1.0, 2.0]]


def test_the_newer_of_publisher_and_store_wins() -> None:
    with _router() as endpoint:
        with Node("store_probe", runtime_for(endpoint)) as pub_node:
            goal = pub_node.publisher(keys.GOAL, latched=True)
            goal.put(PositionGoal(header=Header(stamp_ns=10), goal_id="first", x=1.0, y=1.0))
            time.sleep(0.3)
            # The store holds "second" too; the publisher answers with it as well. Then a
            # reply claiming an older stamp must not win over it:
            goal.put(PositionGoal(header=Header(stamp_ns=20), goal_id="second", x=2.0, y=2.0))
            time.sleep(0.3)
            with Node("store_reader", runtime_for(endpoint)) as node:
                got = node.fetch(keys.GOAL, timeout_s=2.0)
                seen: list[str] = []
                node.subscribe(
                    keys.GOAL, lambda m, k: seen.append(m.goal_id), mode="queue",
                    fetch_latest=True,
                )  # fmt: skip
                node.spin(until=lambda: bool(seen), timeout_s=5.0)
                node.spin(timeout_s=0.5)  # a second copy would arrive by now
        assert isinstance(got, PositionGoal) and got.goal_id == "second"
        assert seen == ["second"], seen


def test_without_the_store_the_latest_goes_with_its_publisher() -> None:
    with _router("--no-store") as endpoint:
        _publish_and_leave(endpoint, "g-gone", store=False)
        with Node("store_reader", runtime_for(endpoint)) as node:
            assert node.fetch(keys.GOAL, timeout_s=1.0) is None
