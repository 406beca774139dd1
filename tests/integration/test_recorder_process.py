"""The recorder as a real process on a real router: every message kept, kill -9, quarantine.

The load comes from `services.recorder.loadgen` in its own process: five topics at 1 kHz for
5 s plus a 1 MB grid per second, each message regenerable from its topic and index, so the test
compares what the MCAP holds with exactly what was sent.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import pytest
from mcap.reader import NonSeekingReader, make_reader

from proto import codec, keys
from proto.messages import Diagnostics, Header, Message, Odometry
from services.recorder import loadgen
from services.recorder.reader import (
    TruncatedRecording,
    check_integrity,
    iter_quarantine,
    iter_records,
    read_info,
)
from services.runtime.config import RuntimeConfig
from services.runtime.node import open_session
from tests import support


class Proc:
    """A child process whose output lines are collected by a thread."""

    def __init__(self, args: list[str]) -> None:
        self.popen = support.python_process(args)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for raw in self.popen.stdout:
            self.lines.append(raw.decode(errors="replace").rstrip("\n"))

    def wait_line(self, prefix: str, timeout_s: float = 15.0) -> str:
        found: list[str] = []

        def seen() -> bool:
            found[:] = [ln for ln in self.lines if ln.startswith(prefix)]
            if not found and self.popen.poll() is not None:
                raise AssertionError(f"process exited ({self.popen.returncode}): {self.lines}")
            return bool(found)

        support.wait_for(seen, timeout_s, f"a line starting with {prefix!r}")
        return found[0]

    def finish(self, timeout_s: float = 30.0) -> int:
        code = self.popen.wait(timeout_s)
        self._reader.join(5)
        return code

    def stop(self) -> int:
        code = support.stop_process(self.popen, timeout_s=20)
        self._reader.join(5)
        return code


class DiagWatch:
    """The recorder's latest diagnostics, seen from the test's own Zenoh session."""

    def __init__(self, rt: RuntimeConfig) -> None:
        self.session = open_session(rt)
        self.latest: Diagnostics | None = None
        self.sub = self.session.declare_subscriber(keys.diagnostics("recorder").key(), self._on)

    def _on(self, sample: object) -> None:
        self.latest = codec.decode_as(Diagnostics, sample.payload.to_bytes())  # type: ignore[attr-defined]

    def value(self, name: str) -> float:
        return self.latest.values.get(name, -1.0) if self.latest else -1.0

    def data_messages(self) -> float:
        """A lower bound of the samples written that are not the recorder's diagnostics."""
        d = self.latest
        return d.values.get("messages", -1.0) - d.header.seq if d else -1.0

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


@pytest.fixture
def diag(runtime: RuntimeConfig) -> Iterator[DiagWatch]:
    watch = DiagWatch(runtime)
    yield watch
    watch.close()


def start_recorder(endpoint: str, *settings: str) -> tuple[Proc, Path]:
    args = ["-m", "services.recorder", "--connect", endpoint]
    args += ["--set", "runtime.diagnostics_period_s=0.2"]
    for s in settings:
        args += ["--set", s]
    proc = Proc(args)
    line = proc.wait_line("recorder: writing ")
    return proc, Path(line.removeprefix("recorder: writing ").split(" (")[0])


def test_records_every_message_of_five_1khz_publishers_and_1mb_grids(
    router_endpoint: str, tmp_path: Path, diag: DiagWatch
) -> None:
    rec, path = start_recorder(router_endpoint, f'path="{tmp_path / "bar.mcap"}"')
    try:
        gen = Proc(["-m", "services.recorder.loadgen", "--connect", router_endpoint,
                    "--profile", "mixed", "--seconds", "5", "--rate-hz", "1000",
                    "--grid-hz", "1"])  # fmt: skip
        assert gen.finish(60) == 0, gen.lines
        sent: dict[str, int] = json.loads(gen.lines[-1])["sent"]
        assert sent[keys.GRID.key()] == 5 and sent[keys.POSE.key()] == 5000
        total = sum(sent.values())
        # `messages` also counts the recorder's own diagnostics: at most `seq` of them are in.
        support.wait_for(lambda: diag.data_messages() >= total, 30, "the recorder to catch up")
    finally:
        assert rec.stop() == 0
    assert any(ln.startswith(f"recorder: wrote {path}") for ln in rec.lines), rec.lines
    assert diag.value("lost") == 0 and diag.value("quarantined") == 0

    # Everything, in order, equal after decode.
    by_key: dict[str, list[Message]] = {}
    for r in iter_records(path):
        by_key.setdefault(r.key, []).append(r.msg)
    for topic in loadgen.MIXED_TOPICS:
        got = by_key[topic.key()]
        assert len(got) == 5000
        assert got == [loadgen.expected(topic, i, 1000.0) for i in range(5000)], topic.key()
    assert by_key[keys.GRID.key()] == [loadgen.expected_grid(g, 1.0) for g in range(5)]

    # The mcap package's own reader with CRC validation accepts the file and its summary.
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        counts = {
            summary.channels[c].topic: n
            for c, n in summary.statistics.channel_message_counts.items()
        }
        assert {k: counts[k] for k in sent} == sent
        n_read = sum(1 for _ in reader.iter_messages(log_time_order=False))
        assert n_read == summary.statistics.message_count
    # ... and its streaming reader, which also checks the data section CRC in DataEnd.
    with open(path, "rb") as f:
        streamed = sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages())
    assert streamed == n_read
    assert check_integrity(path) == [], "chunk, data section and summary CRCs"
    info = read_info(path)
    assert info.complete and not info.quarantined and not info.crc_problems


def test_kill_9_loses_at_most_the_last_second_and_a_new_run_gets_a_new_file(
    router_endpoint: str, tmp_path: Path, diag: DiagWatch
) -> None:
    rec, path = start_recorder(router_endpoint, f'directory="{tmp_path}"')
    assert path.parent == tmp_path
    gen = Proc(["-m", "services.recorder.loadgen", "--connect", router_endpoint,
                "--profile", "mixed", "--seconds", "6", "--grid-hz", "0"])  # fmt: skip
    try:
        support.wait_for(lambda: diag.value("messages") > 10_000, 30, "two seconds of recording")
        os.kill(rec.popen.pid, signal.SIGKILL)
        killed_ns = time.time_ns()
        assert rec.finish(10) == -signal.SIGKILL
    finally:
        support.stop_process(gen.popen)
    size_after_kill = path.stat().st_size

    notes: list[TruncatedRecording] = []
    by_key: dict[str, list[Message]] = {}
    last_log_ns = 0
    for r in iter_records(path, on_truncated=notes.append):
        by_key.setdefault(r.key, []).append(r.msg)
        last_log_ns = max(last_log_ns, r.log_time_ns)
    assert len(notes) == 1, "the reader reports the truncation"
    assert killed_ns - last_log_ns <= 1_000_000_000, "at most the last second is missing"
    for topic in loadgen.MIXED_TOPICS:
        got = by_key[topic.key()]
        assert len(got) > 1000
        assert got == [loadgen.expected(topic, i, 1000.0) for i in range(len(got))]

    rec2, path2 = start_recorder(router_endpoint, f'directory="{tmp_path}"')
    assert rec2.stop() == 0
    assert path2 != path and read_info(path2).complete
    assert path.stat().st_size == size_after_kill, "the killed run's file is left alone"


@pytest.mark.parametrize("file_thread", ["true", "false"])
def test_garbage_is_quarantined_and_counted_while_recording_goes_on(
    router_endpoint: str, runtime: RuntimeConfig, tmp_path: Path, diag: DiagWatch, file_thread: str
) -> None:
    rec, path = start_recorder(
        router_endpoint,
        f'path="{tmp_path / "q.mcap"}"',
        'exclude=["footpath/*/recorder/**"]',
        f"file_thread={file_thread}",
    )
    garbage = [
        (keys.POSE.key(), b"\xc1\xc1 not msgpack"),
        ("footpath/digit/nobody/here", codec.encode(Odometry(x=0.0, y=0.0, yaw=0.0))),
        (keys.POSE.key(), msgspec.msgpack.encode({"header": {}, "x": math.inf})),
    ]
    good = [
        Odometry(header=Header(stamp_ns=100 + i, seq=i), x=float(i), y=0.0, yaw=0.0)
        for i in range(20)
    ]
    try:
        with open_session(runtime) as session:
            pub: Any = session.declare_publisher(keys.POSE.key())
            support.wait_for(lambda: pub.matching_status.matching, 10, "the recorder")
            pub.put(codec.encode(good[0]))
            for key, payload in garbage:
                session.put(key, payload)
            for m in good[1:]:
                pub.put(codec.encode(m))
            support.wait_for(
                lambda: diag.value("quarantined") == 3 and diag.value("messages") >= 23,
                20,
                "the recorder to count the garbage",
            )
            pub.undeclare()
    finally:
        assert rec.stop() == 0
    assert [r.msg for r in iter_records(path, include=[keys.POSE.key()])] == good
    q = list(iter_quarantine(path))
    assert [(x.key, x.payload) for x in q] == garbage
    assert all(x.reason for x in q)
    assert diag.value("excluded") > 0, "the recorder's own diagnostics were left out"
    assert not [c for c in read_info(path).channels if "/recorder/" in c.topic]
    assert any("3 quarantined" in ln for ln in rec.lines), rec.lines
    out = subprocess.run(
        [sys.executable, "-m", "services", "info", str(path)],
        cwd=support.ROOT, capture_output=True, text=True, timeout=60, check=True,
    ).stdout  # fmt: skip
    assert "3 quarantined" in out and "footpath/digit/nobody/here" in out
