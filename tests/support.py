"""Shared test support: real Zenoh routers and service processes on free loopback ports."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from services.runtime.config import RuntimeConfig

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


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


def stop_process(proc: subprocess.Popen[bytes], timeout_s: float = 5.0) -> int:
    """SIGTERM, then SIGKILL if it does not exit in time; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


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
