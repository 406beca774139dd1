"""The runtime across real processes: typed exchange, liveliness, bad input, clean shutdown."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import msgspec
import pytest

from proto import codec, keys
from proto.messages import Diagnostics, Path, PositionGoal
from services.runtime.config import RuntimeConfig
from services.runtime.node import Node, Publisher, open_session
from tests import support


@pytest.fixture
def echo(router_endpoint: str) -> Iterator[subprocess.Popen[bytes]]:
    proc = support.python_process(
        [
            "-m",
            "services.runtime.echo",
            "--connect",
            router_endpoint,
            "--set",
            "runtime.diagnostics_period_s=0.2",
        ]
    )
    yield proc
    support.stop_process(proc)


def wait_alive(node: Node, service: str, timeout_s: float = 10.0) -> None:
    def alive() -> bool:
        return any(
            r.ok is not None
            for r in node.session.liveliness().get(keys.alive_key(node.robot, service), timeout=0.5)
        )

    support.wait_for(alive, timeout_s, f"liveliness of {service}")


def round_trip(node: Node, goals: Publisher[PositionGoal], paths: list[Path]) -> int:
    """Send a goal until the echo's answer comes back, and return how many were sent: until
    the router has told the echo of this node's path subscription, its answers go nowhere
    (the goal's way there is known open, from the publisher's matching status)."""
    sent = 0
    while not any(p.goal_id == "warm" for p in paths):
        assert sent < 50, "the echo never answered a goal"
        goals.put(PositionGoal(goal_id="warm", x=1.0, y=0.0))
        sent += 1
        node.spin(until=lambda: any(p.goal_id == "warm" for p in paths), timeout_s=0.2)
    return sent


def test_two_processes_exchange_typed_messages(
    runtime: RuntimeConfig, echo: subprocess.Popen[bytes]
) -> None:
    paths: list[Path] = []
    with Node("tester", runtime) as node:
        node.subscribe(keys.PATH, lambda m, k: paths.append(m), mode="queue")
        goals = node.publisher(keys.GOAL)
        wait_alive(node, "echo")
        # the token can be up before the echo's subscription has reached the router
        support.wait_for(lambda: goals.has_subscribers, 10, "echo's goal subscription")
        round_trip(node, goals, paths)
        for i in range(3):
            goals.put(PositionGoal(goal_id=f"g{i}", x=float(i), y=2.0))

        def answers() -> list[Path]:
            return [p for p in paths if p.goal_id != "warm"]

        assert node.spin(until=lambda: len(answers()) == 3, timeout_s=10)
    paths = answers()
    assert [p.goal_id for p in paths] == ["g0", "g1", "g2"]
    assert paths[2].waypoints.to_numpy((1, 2)).tolist() == [[2.0, 2.0]]
    assert all(isinstance(p, Path) for p in paths)


def test_liveliness_token_appears_and_disappears_within_a_second_of_kill_9(
    runtime: RuntimeConfig, router_endpoint: str
) -> None:
    events: list[tuple[str, str, float]] = []
    with open_session(runtime) as session:
        sub = session.liveliness().declare_subscriber(
            keys.alive_pattern(runtime.robot),
            lambda s: events.append((str(s.key_expr), str(s.kind), time.monotonic())),
            history=True,
        )
        proc = support.python_process(["-m", "services.runtime.echo", "--connect", router_endpoint])
        try:
            key = keys.alive_key(runtime.robot, "echo")
            support.wait_for(
                lambda: any(e[0] == key and e[1].endswith("PUT") for e in events),
                15,
                "echo's token",
            )
            t_kill = time.monotonic()
            proc.send_signal(signal.SIGKILL)
            support.wait_for(
                lambda: any(e[0] == key and e[1].endswith("DELETE") for e in events),
                5,
                "token removal",
            )
            t_gone = next(e[2] for e in events if e[0] == key and e[1].endswith("DELETE"))
            assert t_gone - t_kill < 1.0
        finally:
            proc.wait(5)
            sub.undeclare()


def test_bad_samples_are_counted_and_the_node_keeps_handling_good_ones(
    runtime: RuntimeConfig, echo: subprocess.Popen[bytes]
) -> None:
    goal_key = keys.GOAL.key(runtime.robot)
    bad = [
        b"\x00garbage\xff",
        codec.encode(PositionGoal(x=1.0, y=0.0))[:-2],
        msgspec.msgpack.encode({"x": "north"}),
        msgspec.msgpack.encode({"x": float("nan")}),
        msgspec.msgpack.encode({"position_tolerance_m": -1.0}),
        b"",
    ]
    diags: list[Diagnostics] = []
    paths: list[Path] = []
    with Node("tester", runtime) as node:
        node.subscribe(keys.diagnostics("echo"), lambda m, k: diags.append(m), mode="queue")
        node.subscribe(keys.PATH, lambda m, k: paths.append(m), mode="queue")
        goals = node.publisher(keys.GOAL)
        wait_alive(node, "echo")
        support.wait_for(lambda: goals.has_subscribers, 10, "echo's goal subscription")
        warm = round_trip(node, goals, paths)
        for payload in bad:
            node.session.put(goal_key, payload)
        goals.put(PositionGoal(goal_id="after", x=7.0, y=0.0))
        assert node.spin(until=lambda: any(p.goal_id == "after" for p in paths), timeout_s=10)

        def counted() -> bool:
            return (
                bool(diags)
                and diags[-1].decode_errors.get(goal_key, 0) == len(bad)
                # the good ones only (a warm-up goal sent while the routes settle may be
                # lost on its way)
                and 2.0 <= diags[-1].values.get("goals", 0.0) <= warm + 1.0
            )

        assert node.spin(until=counted, timeout_s=10), diags[-1:] or "no diagnostics"
    assert echo.poll() is None, "the node died on bad input"
    assert diags[-1].level == "warn"
    assert diags[-1].values["last_goal_x"] == 7.0


def test_sigterm_exits_zero_within_two_seconds(router_endpoint: str) -> None:
    proc = support.python_process(["-m", "services.runtime.echo", "--connect", router_endpoint])
    with open_session(support.runtime_for(router_endpoint)) as session:
        key = keys.alive_key("digit", "echo")
        support.wait_for(
            lambda: any(r.ok for r in session.liveliness().get(key, timeout=0.5)), 15, "echo alive"
        )
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    code = proc.wait(5)
    elapsed = time.monotonic() - t0
    out = proc.stdout.read().decode() if proc.stdout else ""
    assert code == 0, out
    assert elapsed < 2.0
    assert "Traceback" not in out


def test_closing_a_node_leaves_no_thread_behind(runtime: RuntimeConfig) -> None:
    before = {t.ident for t in threading.enumerate()}
    with Node("tester", runtime) as node:
        node.subscribe(keys.POSE, lambda m, k: None)
        node.publisher(keys.GOAL, latched=True).put(PositionGoal(x=0.0, y=0.0))
        node.spin(timeout_s=0.3)
    support.wait_for(
        lambda: {t.ident for t in threading.enumerate() if not t.daemon} <= before,
        5,
        "zenoh threads to end",
    )


def test_bad_service_arguments_print_one_line_and_exit_2(router_endpoint: str) -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.runtime.echo",
            "--connect",
            router_endpoint,
            "--set",
            "runtime.clock=sundial",
        ],
        cwd=support.ROOT,
        capture_output=True,
        timeout=60,
        check=False,
    )
    err = proc.stderr.decode().strip()
    assert proc.returncode == 2
    assert len(err.splitlines()) == 1 and "clock" in err


def test_status_command_lists_alive_services(
    router_endpoint: str, echo: subprocess.Popen[bytes]
) -> None:
    def report() -> dict[str, object]:
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "services",
                "status",
                "--connect",
                router_endpoint,
                "--json",
                "--wait",
                "1",
            ],
            cwd=support.ROOT,
            capture_output=True,
            timeout=60,
            check=False,
        )
        return json.loads(out.stdout) if out.stdout else {}

    got: dict[str, object] = {}

    def has_echo() -> bool:
        got.update(report())
        return "echo" in got.get("alive", [])  # type: ignore[operator]

    support.wait_for(has_echo, 30, "status to list echo", poll_s=0.5)
    assert "echo" in got["diagnostics"]  # type: ignore[operator]
