"""Shared test support: real Zenoh routers and service processes on free loopback ports."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.runtime.config import RuntimeConfig

# The tests find ports and stop their processes as the stack does.
from services.stack.supervise import free_port, stop_process
from sim.world import World, parse_world

__all__ = [
    "ROOT",
    "SHARED_DATA",
    "JsonLines",
    "free_port",
    "open_field",
    "pid_stopped",
    "python_process",
    "router",
    "runtime_for",
    "stop_process",
    "wait_for",
]

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"

# A world with nothing near the robot (one far cylinder: a world needs an obstacle).
OPEN_FIELD = """
[robot]
x = 0.0
y = 0.0
[[cylinder]]
center = [100.0, 100.0]
radius = 0.1
"""


def open_field() -> World:
    return parse_world(OPEN_FIELD, "open.toml")


def wait_for(pred: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.02) -> None:
    """Poll `pred` until true; fail the test with `what` after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def python_process(args: Sequence[str], **kw: object) -> subprocess.Popen[bytes]:
    """Start `python <args>` from the repo root with unbuffered output."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        **kw,
    )  # type: ignore[call-overload]


@contextmanager
def router() -> Iterator[str]:
    """A real footpath router process on a free port; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = python_process(["-m", "services.runtime.router", "--listen", endpoint])
    try:
        port = int(endpoint.rsplit(":", 1)[1])

        def listening() -> bool:
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", port)) == 0

        wait_for(listening, 10, f"router on {endpoint}")
        yield endpoint
    finally:
        stop_process(proc)


def runtime_for(endpoint: str, robot: str = "digit") -> RuntimeConfig:
    return RuntimeConfig(robot=robot, connect=(endpoint,), diagnostics_period_s=0.5)


@dataclass
class JsonLines:
    """A process that prints JSON event lines (`{"t": ..., "event": ...}`), read as they come."""

    proc: subprocess.Popen[str]
    events: list[dict[str, Any]] = field(default_factory=list)
    other: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.startswith("{"):
                self.events.append(json.loads(line))
            else:
                self.other.append(line.rstrip())

    def times(self, event: str, after: float = 0.0) -> list[float]:
        return [e["t"] for e in list(self.events) if e["event"] == event and e["t"] > after]

    def first(self, event: str, after: float) -> float | None:
        ts = self.times(event, after)
        return ts[0] if ts else None

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def pid_stopped(pid: int) -> bool:
    """Whether process `pid` is gone; a zombie (dead, not yet reaped by init) counts as gone."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


class _KeepNothing:
    def put(self, msg: Any) -> Any:
        return msg


class _ClockAtOne:
    def now_ns(self) -> int:
        return 1


class NodeStandIn:
    """The part of `services.runtime.node.Node` a service's handlers use (diagnostics values, a
    clock, publishers that keep nothing): node logic tested without the bus."""

    def __init__(self) -> None:
        self.values: dict[str, float] = {}
        self.clock = _ClockAtOne()

    def publisher(self, topic: Any, latched: bool = False) -> _KeepNothing:
        return _KeepNothing()
