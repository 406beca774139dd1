"""Replay: republish a recording onto Zenoh with its original spacing.

Messages go out in file order (the order the recorder received them), each on its recorded key
(or the same key for another robot with `robot=`), msgpack-encoded exactly as a live publisher
would, with congestion control BLOCK so nothing is dropped on the way out. Message i is sent at

    t0 + (log_time_i - log_time_first) / speed

on the monotonic clock (`speed=None` sends as fast as possible). The next message is decoded and
encoded before waiting for its slot, then the player sleeps until ~1 ms before the slot and
spin-waits the rest, so gaps match the recording to well under a millisecond on an idle machine.
Falling behind (a slow machine, huge messages) never skips messages: later slots are kept and
the player catches up.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import zenoh
from mcap.reader import make_reader

from proto import codec, keys
from services.recorder.reader import (
    KeyFilter,
    Record,
    RecordingError,
    TruncatedRecording,
    iter_records,
    read_info,
)
from services.recorder.writer import QUARANTINE_TOPIC

SPIN_S = 0.001  # the last stretch before a slot is spin-waited, not slept


class ReplayError(ValueError):
    """Bad replay options (negative speed, an empty window, a bad key filter)."""


@dataclass(frozen=True)
class ReplayOptions:
    speed: float | None = 1.0  # recorded seconds per wall second; None = as fast as possible
    loop: bool = False
    start_s: float = 0.0  # offset from the recording's first message
    end_s: float | None = None  # offset from the recording's first message; None = to the end
    include: tuple[str, ...] = ()  # key expressions; empty = everything
    exclude: tuple[str, ...] = ()
    robot: str | None = None  # republish under this robot id
    wait_match_s: float = 1.0  # wait this long for subscribers to be discovered before sending

    def check(self) -> None:
        if self.speed is not None and not self.speed > 0:
            raise ReplayError(f"speed must be positive or 'max', got {self.speed}")
        if self.start_s < 0:
            raise ReplayError(f"--start must be >= 0 s, got {self.start_s}")
        if self.end_s is not None and self.end_s <= self.start_s:
            raise ReplayError(f"--end ({self.end_s} s) must be after --start ({self.start_s} s)")
        if self.robot is not None:
            try:
                keys.check_chunk(self.robot, "robot")
            except keys.KeyExprError as exc:
                raise ReplayError(str(exc)) from None


@dataclass(frozen=True)
class Overview:
    """What replay needs to know before it starts: channels, counts, time span, integrity."""

    topics: dict[str, int]  # topic -> messages
    start_ns: int
    end_ns: int
    truncated: str | None


def overview(path: str | Path) -> Overview:
    """From the summary of a finished file (fast), else by walking the file."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            summary = make_reader(f).get_summary()
    except OSError as exc:
        raise RecordingError(f"cannot open recording {p}: {exc}") from None
    except Exception:  # no summary, torn footer, not an MCAP file: walk it instead
        summary = None
    if summary is not None and summary.statistics is not None:
        stats = summary.statistics
        topics = {
            ch.topic: stats.channel_message_counts.get(cid, 0)
            for cid, ch in summary.channels.items()
        }
        return Overview(topics, stats.message_start_time, stats.message_end_time, None)
    info = read_info(p)
    return Overview(
        {c.topic: c.messages for c in info.channels},
        info.first_log_ns,
        info.last_log_ns,
        info.truncated,
    )


@dataclass
class ReplayStats:
    published: int = 0
    passes: int = 0
    late_max_s: float = 0.0  # worst lateness of a send against its slot
    per_key: dict[str, int] = field(default_factory=dict)
    truncated: str | None = None


def slot_s(log_ns: int, first_ns: int, speed: float | None) -> float:
    """Seconds after the first message at which a message recorded at `log_ns` is due."""
    if speed is None:
        return 0.0
    return (log_ns - first_ns) / 1e9 / speed


def wait_until(target: float, stop: threading.Event) -> None:
    """Sleep until ~`SPIN_S` before `target` (monotonic s), then spin to it."""
    while True:
        remaining = target - time.perf_counter()
        if remaining <= SPIN_S:
            break
        if stop.wait(min(remaining - SPIN_S, 0.1)):
            return
    while time.perf_counter() < target:
        pass


class _Prefetch:
    """Runs an iterator of (record, payload) on a thread, up to a byte budget ahead.

    Decoding a 1 MB grid from JSON takes milliseconds; doing it ahead of time keeps it out of
    the gap before the grid's slot. Errors in the reader surface in the consuming thread.
    """

    _END: Final = object()

    def __init__(
        self,
        source: Iterator[tuple[Record, bytes]],
        max_bytes: int = 64 << 20,
        max_items: int = 8192,
    ) -> None:
        self._source = source
        self._max_bytes = max_bytes
        self._max_items = max_items
        self._items: deque[Any] = deque()
        self._bytes = 0
        self._cond = threading.Condition()
        self._closed = False
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._fill, name="replay reader", daemon=True)

    def __enter__(self) -> Iterator[tuple[Record, bytes]]:
        self._thread.start()
        return self._drain()

    def __exit__(self, *exc: object) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(5)

    def _fill(self) -> None:
        try:
            for item in self._source:
                with self._cond:
                    while not self._closed and (
                        self._bytes >= self._max_bytes or len(self._items) >= self._max_items
                    ):
                        self._cond.wait(0.1)
                    if self._closed:
                        return
                    self._items.append(item)
                    self._bytes += len(item[1])
                    self._cond.notify_all()
        except BaseException as exc:  # handed to the consumer, which re-raises it
            self._error = exc
        finally:
            with self._cond:
                self._items.append(self._END)
                self._cond.notify_all()

    def _drain(self) -> Iterator[tuple[Record, bytes]]:
        while True:
            with self._cond:
                while not self._items:
                    self._cond.wait(0.1)
                item = self._items.popleft()
                if item is self._END:
                    if self._error is not None:
                        raise self._error
                    return
                self._bytes -= len(item[1])
                self._cond.notify_all()
            yield item


class Player:
    """Republishes one recording on a Zenoh session."""

    def __init__(self, session: zenoh.Session, path: str | Path, opts: ReplayOptions) -> None:
        opts.check()
        self.session = session
        self.path = Path(path)
        self.opts = opts
        self.overview = overview(self.path)
        try:
            self._filter = KeyFilter(opts.include or None, opts.exclude)
        except ValueError as exc:
            raise ReplayError(str(exc)) from None
        self.topics = [t for t in self.overview.topics if t != QUARANTINE_TOPIC and self._filter(t)]
        self._pubs: dict[str, Any] = {}
        self._express = opts.speed is not None  # no batching when timing matters

    @property
    def selected_messages(self) -> int:
        return sum(self.overview.topics[t] for t in self.topics)

    def _out_key(self, key: str) -> str:
        return keys.remap_robot(key, self.opts.robot) if self.opts.robot else key

    def _publisher(self, key: str, tp: type[Any]) -> Any:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = self.session.declare_publisher(
                self._out_key(key),
                encoding=zenoh.Encoding(codec.encoding_for(tp)),
                congestion_control=zenoh.CongestionControl.BLOCK,
                express=self._express,
            )
        return pub

    def declare(self) -> None:
        """Declare a publisher per selected channel and wait for subscribers to be matched."""
        for t in self.topics:
            try:
                self._publisher(t, keys.type_for_key(t))
            except keys.KeyExprError:
                continue
        deadline = time.monotonic() + self.opts.wait_match_s
        while time.monotonic() < deadline and self._pubs:
            if any(p.matching_status.matching for p in self._pubs.values()):
                break
            time.sleep(0.01)

    def _records(self, on_truncated: Callable[[TruncatedRecording], None]) -> Iterator[Record]:
        o = self.opts
        begin = self.overview.start_ns + int(o.start_s * 1e9)
        end = None if o.end_s is None else self.overview.start_ns + int(o.end_s * 1e9)
        include: Iterable[str] | None = self.topics if (o.include or o.exclude) else None
        for rec in iter_records(self.path, include, on_truncated=on_truncated):
            if rec.log_time_ns < begin:
                continue
            if end is not None and rec.log_time_ns > end:
                return
            yield rec

    def run(
        self,
        stop: threading.Event | None = None,
        on_message: Callable[[Record], None] | None = None,
        on_truncated: Callable[[TruncatedRecording], None] | None = None,
    ) -> ReplayStats:
        """Publish the recording (repeatedly with `loop`) until done or `stop` is set."""
        stop = stop or threading.Event()
        stats = ReplayStats()
        self.declare()

        def truncated(t: TruncatedRecording) -> None:
            stats.truncated = str(t)
            if on_truncated is not None and stats.passes == 0:
                on_truncated(t)

        speed = self.opts.speed
        # The reader thread decodes while this one waits for slots; a short switch interval
        # (0.5 ms instead of Python's 5 ms) lets this thread take the GIL back soon after a
        # slot comes due.
        old_switch = sys.getswitchinterval()
        sys.setswitchinterval(0.0005)
        try:
            while not stop.is_set():
                first_ns: int | None = None
                t0 = 0.0
                with _Prefetch(self._prepared(truncated)) as items:
                    for rec, payload in items:
                        pub = self._publisher(rec.key, type(rec.msg))
                        if first_ns is None:
                            first_ns, t0 = rec.log_time_ns, time.perf_counter()
                        target = t0 + slot_s(rec.log_time_ns, first_ns, speed)
                        if speed is not None:
                            wait_until(target, stop)
                        if stop.is_set():
                            break
                        pub.put(payload)
                        if speed is not None:
                            late = time.perf_counter() - target
                            stats.late_max_s = max(stats.late_max_s, late)
                        stats.published += 1
                        stats.per_key[rec.key] = stats.per_key.get(rec.key, 0) + 1
                        if on_message is not None:
                            on_message(rec)
                stats.passes += 1
                if not self.opts.loop or first_ns is None:
                    break
        finally:
            sys.setswitchinterval(old_switch)
        return stats

    def _prepared(
        self, on_truncated: Callable[[TruncatedRecording], None]
    ) -> Iterator[tuple[Record, bytes]]:
        for rec in self._records(on_truncated):
            yield rec, codec.encode(rec.msg)

    def close(self) -> None:
        for p in self._pubs.values():
            p.undeclare()
        self._pubs.clear()
