"""The recorder service: every sample under `footpath/**` into MCAP (`python -m services.recorder`).

    python -m services.recorder [--set path=runs/x.mcap] [--set rotate_size_mb=512] ...

Samples are taken off the Zenoh threads by the recorder's own subscription (`Intake`: copied
payload plus receive wall time, in arrival order), decoded strictly and JSON-encoded on the
node's loop (`RunWriter.prepare`; a sample that does not decode is bound for quarantine), then
appended to the MCAP file (`RunWriter.append`) by a file thread, so chunk compression and disk
writes overlap with decoding (`file_thread = false` appends on the loop instead). Chunks are
closed at least every `flush_period_s`; SIGINT/SIGTERM keep receiving for `linger_s`, stop the
intake, write what is still queued, finish the file with its summary and index, print what was
written and exit 0.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec

from proto import keys
from services.recorder.reader import KeyFilter
from services.recorder.writer import (
    Compression,
    FileStats,
    Prepared,
    RecorderFileError,
    RunWriter,
    default_path,
)
from services.runtime.config import ConfigError
from services.runtime.node import Node
from services.runtime.service import load_all, standard_parser

log = logging.getLogger("footpath.recorder")

PositiveF = Annotated[float, msgspec.Meta(gt=0.0)]
NonNegF = Annotated[float, msgspec.Meta(ge=0.0)]

INTAKE_PERIOD_S: float = 0.01  # how often the loop drains the intake queue
_TICK_EVERY: int = 256  # samples between flush-period checks inside a long backlog


class RecorderConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Settings of the `[recorder]` table."""

    path: str = ""  # output file; "" = <directory>/<UTC timestamp>.mcap; never overwritten
    directory: str = "runs"
    all_robots: bool = True  # footpath/** (True) or only this node's robot's keys
    compression: Compression = "zstd"
    chunk_size_kb: Annotated[int, msgspec.Meta(ge=1)] = 1024  # chunk closed at this size...
    flush_period_s: PositiveF = 0.25  # ...or this long after its first message, whichever first
    rotate_size_mb: NonNegF = 0.0  # start a new file past this size (0 = never)
    rotate_duration_s: NonNegF = 0.0  # start a new file after this long (0 = never)
    max_queue: Annotated[int, msgspec.Meta(ge=1)] = 1_000_000  # samples buffered before loss
    summary: Literal["text", "json", "none"] = "text"  # what to print at exit
    # Append on a second thread (see FileThread): chunk compression and disk writes overlap
    # with decoding. Measured side by side on 2 cores: 76-82k msg/s against 74-79k on the
    # loop, with a quarter of the backlog (tests/bench, `file_thread=false` row).
    file_thread: bool = True
    exclude: tuple[str, ...] = ()  # key expressions not to record (default: record everything)
    linger_s: NonNegF = 0.3  # keep receiving this long after SIGINT/SIGTERM (samples in flight)
    # Scheduling priority, as a `nice` increment taken at start (negative = ahead of the
    # stack's other processes; needs the right to raise it, else it is logged and skipped).
    # On a machine the stack saturates (lockstep runs flat out), a recorder at the common
    # priority falls behind, and what it holds unwritten is what a kill would lose.
    nice: Annotated[int, msgspec.Meta(ge=-20, le=19)] = -5


class Intake:
    """The recorder's own Zenoh subscription: receive time and payload copied into a queue.

    `Node.subscribe_raw` does the same and also wakes the node's loop for every sample; at
    tens of thousands of samples a second that wake-up and the per-sample handler call cost a
    noticeable share of the recorder's budget, so the recorder keeps its own callback,
    as short as possible, and drains the queue from a 10 ms wall timer on the node's loop.
    """

    def __init__(self, session: Any, key_expr: str, max_queue: int) -> None:
        self.buf: deque[tuple[str, bytes, int]] = deque()
        self.max_queue = max_queue
        self.overflow = 0  # samples refused because the queue was full (counted, reported)
        self._sub: Any = session.declare_subscriber(key_expr, self._on)

    def _on(self, sample: Any) -> None:  # Zenoh thread: copy and queue, nothing else
        if len(self.buf) < self.max_queue:
            self.buf.append((str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))
        else:
            self.overflow += 1

    def undeclare(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None


class FileThread:
    """Appends prepared samples to the run's files on its own thread.

    The node's loop decodes and JSON-encodes; this thread builds MCAP records, and while it
    compresses a chunk or writes to disk (both release the GIL) the loop goes on decoding, so
    the two overlap on a second core. It also closes chunks on time and rotates files.
    """

    def __init__(self, writer: RunWriter) -> None:
        self.writer = writer
        self.queue: deque[Prepared] = deque()
        self.written = 0
        self.last_written_ns = 0  # wall time the last sample was appended
        self.error: BaseException | None = None
        self._wake = threading.Event()
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name="recorder file", daemon=True)
        self._thread.start()

    def put(self, item: Prepared) -> None:
        self.queue.append(item)
        if not self._wake.is_set():
            self._wake.set()

    def _run(self) -> None:
        q, w = self.queue, self.writer
        n = 0
        try:
            while True:
                try:
                    item = q.popleft()
                except IndexError:
                    w.tick()
                    if self._stopping and not q:
                        return
                    self._wake.clear()
                    if not q:
                        self._wake.wait(0.1)
                    continue
                w.append(item)
                n += 1
                self.written = n
                self.last_written_ns = time.time_ns()
                if n % _TICK_EVERY == 0:  # a long backlog must still close chunks in time
                    w.tick()
        except BaseException as exc:  # a failing disk: reported by the node, not swallowed
            self.error = exc
            log.exception("recorder: writing %s failed", w.path)

    def alive(self) -> bool:
        return self._thread.is_alive()

    def finish(self) -> None:
        """Append everything queued, then stop the thread."""
        self._stopping = True
        self._wake.set()
        self._thread.join()


class SyncFiles:
    """The same interface as `FileThread`, appending on the caller's thread (no overlap)."""

    def __init__(self, writer: RunWriter) -> None:
        self.writer = writer
        self.queue: deque[Prepared] = deque()  # always empty
        self.written = 0
        self.last_written_ns = 0
        self.error: BaseException | None = None

    def put(self, item: Prepared) -> None:
        self.writer.append(item)
        self.written += 1
        self.last_written_ns = time.time_ns()
        if self.written % _TICK_EVERY == 0:
            self.writer.tick()

    def tick(self) -> None:
        self.writer.tick()

    def alive(self) -> bool:
        return True

    def finish(self) -> None:
        self.writer.tick()


class Recorder:
    """The recorder's state on one node: intake subscription, writer, counters."""

    def __init__(self, node: Node, cfg: RecorderConfig) -> None:
        self.node = node
        self.cfg = cfg
        out = Path(cfg.path) if cfg.path else default_path(cfg.directory)
        self.writer = RunWriter(
            out,
            compression=cfg.compression,
            chunk_size_bytes=cfg.chunk_size_kb * 1024,
            flush_period_s=cfg.flush_period_s,
            rotate_size_bytes=int(cfg.rotate_size_mb * 1e6),
            rotate_duration_s=cfg.rotate_duration_s,
            metadata={"robot": node.robot, "recorder": "footpath"},
        )
        self.received = 0
        self.quarantined = 0
        self.max_backlog = 0
        self.first_log_ns = 0  # receive time of the first sample
        self._since_tick = 0
        self.first_cpu_s = 0.0
        self.busy_cpu_s = 0.0
        self.excluded = 0
        try:  # a KeyFilter that matches the excluded keys
            self._skip = KeyFilter(cfg.exclude) if cfg.exclude else None
        except ValueError as exc:
            raise ConfigError(f"recorder.exclude: {exc}") from None
        key_expr = keys.everything("*" if cfg.all_robots else node.robot)
        self.files: FileThread | SyncFiles = (
            FileThread(self.writer) if cfg.file_thread else SyncFiles(self.writer)
        )
        self.sub = Intake(node.session, key_expr, cfg.max_queue)
        node.every(INTAKE_PERIOD_S, self._drain, wall=True)
        node.every(0.1, self._on_timer, wall=True)
        print(f"recorder: writing {self.writer.path} ({key_expr})", flush=True)

    def _drain(self, now_ns: int = 0) -> None:
        buf, on_sample = self.sub.buf, self._on_sample
        while buf:
            on_sample(*buf.popleft())

    def _on_sample(self, key: str, payload: bytes, log_ns: int) -> None:
        if self._skip is not None and self._skip(key):
            self.excluded += 1
            return
        if self.received == 0:
            self.first_log_ns = log_ns
            self.first_cpu_s = time.process_time()
        self.received += 1
        item = self.writer.prepare(key, payload, log_ns)
        if type(item) is not tuple:
            self.quarantined += 1
        self.files.put(item)
        self._since_tick += 1
        if self._since_tick >= _TICK_EVERY:
            self._since_tick = 0
            self.backlog_check()

    def backlog_check(self) -> None:
        # Samples received but not yet in the file: in the intake queue or the file queue.
        backlog = len(self.sub.buf) + len(self.files.queue)
        self.max_backlog = max(self.max_backlog, backlog)

    def _on_timer(self, now_ns: int) -> None:
        self.backlog_check()
        if isinstance(self.files, SyncFiles):
            self.files.tick()
        if not self.files.alive():
            self.node.level = "error"
            self.node.status_message = f"writing failed: {self.files.error}"
            self.node.stop()
        v = self.node.values
        v["messages"] = float(self.files.written)  # in the file (or its quarantine)
        v["excluded"] = float(self.excluded)
        v["quarantined"] = float(self.quarantined)
        v["lost"] = float(self.sub.overflow)
        v["max_backlog"] = float(self.max_backlog)
        v["file_bytes"] = float(self.writer.bytes_written)

    def finish(self) -> list[FileStats]:
        """Stop the intake, write what is queued, finish the file(s), print the summary.

        The subscription stays open for `linger_s` first: when the whole stack is stopped at
        once, the last samples its publishers sent are still on their way through the router.
        """
        deadline = time.monotonic() + self.cfg.linger_s
        while time.monotonic() < deadline:
            self.node.spin_once(min(0.05, max(0.0, deadline - time.monotonic())))
        self.sub.undeclare()
        self._drain()
        self.files.finish()
        self.busy_cpu_s = time.process_time() - self.first_cpu_s if self.received else 0.0
        files = self.writer.close()
        if self.cfg.summary != "none":
            print(self.summary_text(files) if self.cfg.summary == "text" else
                  json.dumps(self.summary_dict(files)), flush=True)  # fmt: skip
        return files

    def summary_dict(self, files: list[FileStats]) -> dict[str, object]:
        return {
            "files": [
                {
                    "path": str(f.path),
                    "bytes": f.file_bytes,
                    "messages": f.messages,
                    "quarantined": f.quarantined,
                    "duration_s": f.duration_s,
                    "channels": {k: c.messages for k, c in sorted(f.channels.items())},
                }
                for f in files
            ],
            "received": self.received,
            "quarantined": self.quarantined,
            "lost": self.sub.overflow,
            "excluded": self.excluded,
            "max_backlog": self.max_backlog,
            "first_received_ns": self.first_log_ns,
            # CPU time of all the recorder's threads from the first sample to the end
            "busy_cpu_s": self.busy_cpu_s,
            "last_written_ns": self.files.last_written_ns,  # wall time, for throughput figures
        }

    def summary_text(self, files: list[FileStats]) -> str:
        lines = []
        for f in files:
            lines.append(
                f"recorder: wrote {f.path}: {f.messages} messages on {len(f.channels)} channels, "
                f"{f.file_bytes / 1e6:.2f} MB, {f.duration_s:.1f} s, {f.quarantined} quarantined"
            )
            for k, c in sorted(f.channels.items()):
                lines.append(f"  {k:<48} {c.type_name:<18} {c.messages:>9}")
        lines.append(
            f"recorder: {self.received} samples received, {self.sub.overflow} lost "
            f"(queue full), largest backlog {self.max_backlog}"
        )
        return "\n".join(lines)


def _take_priority(increment: int) -> None:
    """Apply the configured `nice` increment to this process (see `RecorderConfig.nice`)."""
    if increment == 0:
        return
    try:
        os.nice(increment)
    except OSError as exc:  # raising priority needs CAP_SYS_NICE
        log.info("recorder: keeps the common priority (nice %+d refused: %s)", increment, exc)


def setup(node: Node, cfg: RecorderConfig) -> Recorder:
    """Wire the recorder onto `node`."""
    return Recorder(node, cfg)


def main(argv: Sequence[str] | None = None) -> int:
    args = standard_parser("recorder", __doc__ or "").parse_args(argv)
    try:
        cfg, rt = load_all("recorder", RecorderConfig, args)
        _take_priority(cfg.nice)
        with Node("recorder", rt) as node:
            rec = setup(node, cfg)
            try:
                node.spin()
            finally:
                rec.finish()
    except (ConfigError, RecorderFileError) as exc:
        print(f"recorder: error: {exc}", file=sys.stderr)
        return 2
    return 0
