"""The recorder service: every sample under `footpath/**` into MCAP (`python -m services.recorder`).

    python -m services.recorder [--set path=runs/x.mcap] [--set rotate_size_mb=512] ...

Samples are taken off the Zenoh threads by the node's raw subscription (an unbounded-order
queue, copied payload plus receive wall time) and written on the node's loop by `RunWriter`:
decoded strictly, stored as JSON, or quarantined raw when they do not decode. Chunks are closed
at least every `flush_period_s`; SIGINT/SIGTERM stop the intake, write what is still queued,
finish the file with its summary and index, print what was written and exit 0.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from proto import keys
from services.recorder.reader import KeyFilter
from services.recorder.writer import (
    Compression,
    FileStats,
    RecorderFileError,
    RunWriter,
    default_path,
)
from services.runtime.config import ConfigError
from services.runtime.node import Node, RawSubscription
from services.runtime.service import load_all, standard_parser

PositiveF = Annotated[float, msgspec.Meta(gt=0.0)]
NonNegF = Annotated[float, msgspec.Meta(ge=0.0)]

_TICK_EVERY: int = 2048  # samples between flush-period checks inside a long drain


class RecorderConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Settings of the `[recorder]` table."""

    path: str = ""  # output file; "" = <directory>/<UTC timestamp>.mcap; never overwritten
    directory: str = "runs"
    all_robots: bool = True  # footpath/** (True) or only this node's robot's keys
    compression: Compression = "zstd"
    chunk_size_kb: Annotated[int, msgspec.Meta(ge=1)] = 1024  # chunk closed at this size...
    flush_period_s: PositiveF = 0.5  # ...or this long after its first message, whichever first
    rotate_size_mb: NonNegF = 0.0  # start a new file past this size (0 = never)
    rotate_duration_s: NonNegF = 0.0  # start a new file after this long (0 = never)
    max_queue: Annotated[int, msgspec.Meta(ge=1)] = 1_000_000  # samples buffered before loss
    summary: Literal["text", "json", "none"] = "text"  # what to print at exit
    exclude: tuple[str, ...] = ()  # key expressions not to record (default: record everything)
    linger_s: NonNegF = 0.3  # keep receiving this long after SIGINT/SIGTERM (samples in flight)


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
        self.started_wall_ns = time.time_ns()
        self.first_log_ns = 0  # receive time of the first sample
        self.last_written_ns = 0  # wall time the last sample was written
        self._since_tick = 0
        self.excluded = 0
        try:  # a KeyFilter that matches the excluded keys
            self._skip = KeyFilter(cfg.exclude) if cfg.exclude else None
        except ValueError as exc:
            raise ConfigError(f"recorder.exclude: {exc}") from None
        key_expr = keys.everything("*" if cfg.all_robots else node.robot)
        self.sub: RawSubscription = node.subscribe_raw(
            key_expr, self._on_sample, depth=cfg.max_queue
        )
        node.every(0.1, self._on_timer, wall=True)
        print(f"recorder: writing {self.writer.path} ({key_expr})", flush=True)

    def _on_sample(self, key: str, payload: bytes, encoding: str, log_ns: int) -> None:
        if self._skip is not None and self._skip(key):
            self.excluded += 1
            return
        if self.received == 0:
            self.first_log_ns = log_ns
        self.received += 1
        if not self.writer.write(key, payload, log_ns):
            self.quarantined += 1
        self.last_written_ns = time.time_ns()
        self._since_tick += 1
        if self._since_tick >= _TICK_EVERY:  # a long drain must still close chunks in time
            self._since_tick = 0
            self.backlog_check()
            self.writer.tick()

    def backlog_check(self) -> None:
        backlog = len(self.sub._buf)  # samples received but not yet written
        self.max_backlog = max(self.max_backlog, backlog)

    def _on_timer(self, now_ns: int) -> None:
        self.backlog_check()
        self.writer.tick()
        v = self.node.values
        v["messages"] = float(self.received)  # written to the file (or its quarantine)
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
        self.sub._drain()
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
            "last_written_ns": self.last_written_ns,  # wall time, for throughput figures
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


def setup(node: Node, cfg: RecorderConfig) -> Recorder:
    """Wire the recorder onto `node`."""
    return Recorder(node, cfg)


def main(argv: Sequence[str] | None = None) -> int:
    args = standard_parser("recorder", __doc__ or "").parse_args(argv)
    try:
        cfg, rt = load_all("recorder", RecorderConfig, args)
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
