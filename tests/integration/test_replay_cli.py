"""`footpath replay` and `footpath info` as real processes against a real router.

A recording with irregular gaps (0–25 ms, a 1 MB grid, a quarantined sample) is written with
the recorder's writer; a subscriber in the test process takes what replay publishes and checks
order, content, key remapping, filters, windows, looping, truncated files, and, at speed 1,
that every inter-message gap is within 5 ms of the recorded one.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from proto import codec, keys
from proto.arrays import Array
from proto.messages import Header, Message, OccupancyGrid, Odometry, VelocityCommand
from services.recorder.writer import RunWriter
from services.runtime.config import RuntimeConfig
from services.runtime.node import open_session
from tests import support

T0_NS = 1_700_000_000_000_000_000


def _recording(
    path: Path, n: int = 240, seed: int = 1, grids: bool = True
) -> list[tuple[str, Message, int]]:
    """Write a recording; returns its (key, message, log time) in order."""
    rng = np.random.default_rng(seed)
    gaps_ms = rng.choice([0.0, 1.0, 2.5, 7.0, 12.0, 25.0], size=n)
    t = T0_NS
    out: list[tuple[str, Message, int]] = []
    for i in range(n):
        t += int(gaps_ms[i] * 1e6)
        msg: Message
        if i % 3 == 0:
            key, msg = keys.CMD_VEL.key(), VelocityCommand(header=Header(stamp_ns=t, seq=i), vx=i)
        elif grids and i in (50, 151):
            cells = rng.integers(-1, 101, size=(1000, 1000), dtype=np.int8)
            key = keys.GRID.key()
            msg = OccupancyGrid(header=Header(stamp_ns=t, seq=i), data=Array.from_numpy(cells))
        else:
            key, msg = (
                keys.POSE.key(),
                Odometry(header=Header(stamp_ns=t, seq=i), x=0.01 * i, y=0.0, yaw=0.0),
            )
        out.append((key, msg, t))
    w = RunWriter(path)
    for j, (key, msg, t) in enumerate(out):
        w.write(key, codec.encode(msg), t)
        if j == len(out) // 2:
            w.write(keys.POSE.key(), b"garbage", t)  # quarantined: never replayed
    w.close()
    return out


class Received:
    """Everything published under footpath/** as seen by a subscriber in this process."""

    def __init__(self, rt: RuntimeConfig) -> None:
        self.session = open_session(rt)
        self.items: list[tuple[str, bytes, int]] = []
        self.sent_ns: list[int] = []  # the publisher's Zenoh timestamps of the same samples, ns
        self._lock = threading.Lock()
        self.sub = self.session.declare_subscriber("footpath/**", self._on)

    def _on(self, sample: Any) -> None:
        t = time.perf_counter_ns()
        ts = sample.timestamp
        with self._lock:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes(), t))
            self.sent_ns.append(ts.get_time_as_ntp64().as_nanos() if ts is not None else -1)

    def clear(self) -> None:
        with self._lock:
            self.items.clear()
            self.sent_ns.clear()

    def messages(self) -> list[tuple[str, Message]]:
        with self._lock:
            return [(k, codec.decode(k, p)) for k, p, _ in self.items]

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


@pytest.fixture
def received(runtime: RuntimeConfig) -> Iterator[Received]:
    r = Received(runtime)
    yield r
    r.close()


def replay(endpoint: str, *args: str, timeout_s: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services", "replay", *args, "--connect", endpoint,
         "--no-progress"],
        cwd=support.ROOT, capture_output=True, text=True, timeout=timeout_s, check=False,
    )  # fmt: skip


def test_speed_1_keeps_order_content_and_every_gap_within_5_ms(
    router_endpoint: str, tmp_path: Path, received: Received
) -> None:
    # Small messages only: the first 1 MB samples on a fresh Zenoh link take longer in
    # transport, which is the bus's latency, not replay's timing. Grids are checked for order
    # and content in the other tests.
    rec = _recording(tmp_path / "r.mcap", grids=False)
    recorded_gaps = np.diff([t for _, _, t in rec]) / 1e6
    # The machine is shared: a process can lose its CPU for tens of ms. A run with such a
    # stall is repeated, up to three runs; the bar must hold for one whole run.
    failures: list[str] = []
    for _attempt in range(3):
        received.clear()
        out = replay(router_endpoint, str(tmp_path / "r.mcap"), "--speed", "1")
        assert out.returncode == 0, out.stderr
        assert "published 240 messages" in out.stdout
        support.wait_for(lambda: len(received.items) >= len(rec), 10, "every replayed message")
        assert received.messages() == [(k, m) for k, m, _ in rec]
        # Replay's own timing: the gaps between the Zenoh timestamps its session put on the
        # samples, free of this process's wake-up latency.
        assert min(received.sent_ns) > 0, "the replay session stamps its samples"
        err = np.abs(np.diff(received.sent_ns) / 1e6 - recorded_gaps)
        # As received here: the same spacing, up to this process's wake-up latency.
        got_err = np.abs(np.diff([t for _, _, t in received.items]) / 1e6 - recorded_gaps)
        # The spacing is the recording's, not a burst: the run took as long as the recording.
        span_ms = (received.items[-1][2] - received.items[0][2]) / 1e6
        if (
            err.max() <= 5.0
            and np.mean(got_err <= 5.0) >= 0.95
            and abs(span_ms - (rec[-1][2] - rec[0][2]) / 1e6) <= 10.0
        ):
            return
        failures.append(
            f"send gap error {err.max():.2f} ms at message {err.argmax() + 1}, "
            f"receive gap error > 5 ms for {np.mean(got_err > 5.0):.1%}, span {span_ms:.1f} ms"
        )
    raise AssertionError("; ".join(failures))


def test_max_speed_robot_remap_and_key_filters(
    router_endpoint: str, tmp_path: Path, received: Received
) -> None:
    rec = _recording(tmp_path / "r.mcap")
    out = replay(
        router_endpoint, str(tmp_path / "r.mcap"), "--speed", "max", "--robot", "r7",
        "--include", "footpath/*/sim/**", "--include", "footpath/*/mapper/**",
        "--exclude", "footpath/*/mapper/grid",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    want = [(keys.remap_robot(k, "r7"), m) for k, m, _ in rec if k == keys.POSE.key()]
    assert len(want) > 100
    support.wait_for(lambda: len(received.items) >= len(want), 10, "the replayed poses")
    assert received.messages() == want


def test_start_end_window(router_endpoint: str, tmp_path: Path, received: Received) -> None:
    rec = _recording(tmp_path / "r.mcap")
    out = replay(router_endpoint, str(tmp_path / "r.mcap"), "--speed", "4", "--start", "0.5",
                 "--end", "1.0")  # fmt: skip
    assert out.returncode == 0, out.stderr
    first = rec[0][2]
    want = [(k, m) for k, m, t in rec if first + 0.5e9 <= t <= first + 1.0e9]
    assert 0 < len(want) < len(rec)
    support.wait_for(lambda: len(received.items) >= len(want), 10, "the window's messages")
    assert received.messages() == want


def test_truncated_file_is_replayed_up_to_its_last_chunk(
    router_endpoint: str, tmp_path: Path, received: Received
) -> None:
    path = tmp_path / "k.mcap"
    msgs = [
        Odometry(header=Header(stamp_ns=i + 1, seq=i), x=float(i), y=0.0, yaw=0.0)
        for i in range(300)
    ]
    w = RunWriter(path, flush_period_s=1e-9)
    for i, m in enumerate(msgs):
        w.write(keys.POSE.key(), codec.encode(m), T0_NS + i * 1_000_000)
        if i % 100 == 99:
            w.tick()
    w.close()
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 3 // 4])  # into the summary or the last chunk
    out = replay(router_endpoint, str(path), "--speed", "max")
    assert out.returncode == 0, out.stderr
    assert "truncated" in out.stderr and "[file truncated]" in out.stdout
    n = int(out.stdout.split("published ")[1].split()[0])
    assert n in (200, 300)
    support.wait_for(lambda: len(received.items) >= n, 10, "the replayed prefix")
    assert [m for _, m in received.messages()] == msgs[:n]


def test_loop_repeats_until_interrupted_and_exits_0(
    router_endpoint: str, tmp_path: Path, received: Received
) -> None:
    path = tmp_path / "l.mcap"
    msgs = [
        Odometry(header=Header(stamp_ns=i + 1, seq=i), x=float(i), y=0.0, yaw=0.0)
        for i in range(10)
    ]
    w = RunWriter(path)
    for i, m in enumerate(msgs):
        w.write(keys.POSE.key(), codec.encode(m), T0_NS + i * 5_000_000)
    w.close()
    proc = support.python_process(
        ["-m", "services", "replay", str(path), "--loop", "--connect", router_endpoint,
         "--no-progress"]
    )  # fmt: skip
    try:
        support.wait_for(lambda: len(received.items) >= 35, 20, "three and a half passes")
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGUSR1)  # its threads' stacks, for the failure message
            time.sleep(1.0)
            support.stop_process(proc)
            out = proc.stdout.read().decode(errors="replace") if proc.stdout else ""
            pytest.fail(f"replay --loop still running 20 s after SIGINT:\n{out[-6000:]}")
        assert code == 0
    finally:
        support.stop_process(proc)
    got = [m for _, m in received.messages()]
    assert got[:30] == msgs * 3


def test_info_json_and_rrd_conversion(tmp_path: Path) -> None:
    rec = _recording(tmp_path / "r.mcap")
    out = subprocess.run(
        [sys.executable, "-m", "services", "info", str(tmp_path / "r.mcap"), "--json"],
        cwd=support.ROOT, capture_output=True, text=True, timeout=60, check=True,
    )  # fmt: skip
    doc = json.loads(out.stdout)
    assert doc["complete"] and doc["messages"] == len(rec) + 1
    counts = {c["topic"]: c["messages"] for c in doc["channels"]}
    assert counts[keys.GRID.key()] == 2 and counts["footpath/_quarantine"] == 1
    assert doc["quarantined"][0]["key"] == keys.POSE.key()
    assert doc["duration_s"] == pytest.approx((rec[-1][2] - rec[0][2]) / 1e9)
    pytest.importorskip("services.viz.convert", reason="the viz room's converter is absent")
    rrd = tmp_path / "r.rrd"
    out = subprocess.run(
        [sys.executable, "-m", "services", "replay", str(tmp_path / "r.mcap"), "--rrd", str(rrd),
         "--no-progress"],
        cwd=support.ROOT, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert rrd.stat().st_size > 0
