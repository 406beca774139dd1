"""`make up` from the checkout reaches the office world's default goal; `make down` stops it."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from tests.support import ROOT

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def test_make_up_walks_to_the_default_goal_and_make_down_stops_it() -> None:
    up = subprocess.Popen(
        ["make", "up"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    lines: list[str] = []
    reached = stopped = False
    try:
        assert up.stdout is not None
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            raw = up.stdout.readline()
            if not raw:
                break
            line = raw.decode(errors="replace").rstrip()
            lines.append(line)
            if "controller reached" in line:
                reached = True
                break
        assert reached, "\n".join(lines[-30:])
        assert any(re.match(r"footpath: path ok by astar", ln) for ln in lines)
        down = subprocess.run(
            ["make", "down"], cwd=ROOT, capture_output=True, text=True, timeout=60, check=False
        )
        stopped = down.returncode == 0
        assert stopped, down.stdout + down.stderr
        rest = up.communicate(timeout=60)[0].decode(errors="replace")
        assert up.returncode == 0, rest
        run_dir = Path(next(ln.split("run folder ", 1)[1] for ln in lines if "run folder " in ln))
        assert (run_dir / "recording.mcap").stat().st_size > 0
    finally:
        if not stopped:
            # The stack's supervisor runs in its own session: killing `make up` leaves it (and
            # the router on the stack's port) running for whatever comes next. Take it down.
            subprocess.run(["make", "down"], cwd=ROOT, capture_output=True, timeout=60, check=False)
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)
            up.wait()
