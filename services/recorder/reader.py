"""Reading footpath recordings back, including files cut off by a crash.

    for key, log_ns, pub_ns, msg in iter_records("runs/x.mcap", include=["footpath/*/sim/**"]):
        ...

The file is walked record by record with the `mcap` package's record parsers; each chunk is
decompressed and its CRC checked. A file whose writer was killed has no summary and may end
inside a record: everything up to the last complete chunk is returned, and the truncation is
reported (a `TruncatedRecording` note through `on_truncated`, or a logged warning). A corrupt
chunk (CRC mismatch, bad compression) ends the walk the same way. Messages come in file order,
which is the order the recorder received them in.

`include`/`exclude` are Zenoh key expressions (`footpath/*/sim/**`, `footpath/digit/sim/pose`);
a channel is read when it matches some `include` (all by default) and no `exclude`.
"""

from __future__ import annotations

import base64
import io
import logging
import os
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Final, NamedTuple

import msgspec
import zenoh
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import breakup_chunk

from proto import codec, keys
from proto.messages import Message
from services.recorder.writer import QUARANTINE_TOPIC, QuarantinedSample

log = logging.getLogger("footpath.recorder")

MAGIC: Final = b"\x89MCAP0\r\n"
_RECORD_HEADER: Final = struct.Struct("<BQ")
_QUARANTINE_DECODER: Final = msgspec.json.Decoder(QuarantinedSample)


class RecordingError(ValueError):
    """The file is not an MCAP recording (missing, unreadable, or wrong magic)."""


@dataclass(frozen=True)
class TruncatedRecording:
    """How a recording ended early: the byte offset and why."""

    path: Path
    offset: int  # bytes that were usable
    size: int  # bytes in the file
    reason: str

    def __str__(self) -> str:
        return (
            f"{self.path} is truncated ({self.reason} at byte {self.offset} of {self.size}); "
            "everything up to the last complete chunk was read"
        )


class Record(NamedTuple):
    """One recorded message: its key, receive time, header stamp and the decoded message."""

    key: str
    log_time_ns: int
    publish_time_ns: int
    msg: Message


class RawRecord(NamedTuple):
    """One stored message before decoding: channel topic, times, schema name and JSON bytes."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    schema_name: str
    data: bytes


@dataclass
class Quarantined:
    """A quarantined sample read back: where and when it arrived, why, and its bytes."""

    key: str
    log_time_ns: int
    reason: str
    payload: bytes


class KeyFilter:
    """Channel selection by Zenoh key expressions (include all by default, minus excludes)."""

    def __init__(self, include: Iterable[str] | None = None, exclude: Iterable[str] | None = None):
        try:
            self._inc = [zenoh.KeyExpr.autocanonize(k) for k in include] if include else None
            self._exc = [zenoh.KeyExpr.autocanonize(k) for k in exclude or ()]
        except Exception as exc:  # zenoh raises ZError for a malformed expression
            raise ValueError(f"bad key expression filter: {exc}") from None
        self._cache: dict[str, bool] = {}

    def __call__(self, topic: str) -> bool:
        hit = self._cache.get(topic)
        if hit is None:
            try:
                ke = zenoh.KeyExpr(topic)
                hit = (self._inc is None or any(i.intersects(ke) for i in self._inc)) and not any(
                    e.intersects(ke) for e in self._exc
                )
            except Exception:  # a topic that is no valid key expression matches nothing
                hit = False
            self._cache[topic] = hit
        return hit


@dataclass
class Scan:
    """State of one walk over a file: channels seen, and how the walk ended."""

    path: Path
    size: int = 0
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: int = 0
    complete: bool = False  # the data section ended properly (DataEnd and footer present)
    truncated: TruncatedRecording | None = None
    library: str = ""


def _read_exact(f: BinaryIO, n: int) -> bytes | None:
    data = f.read(n)
    return data if len(data) == n else None


def _walk(path: Path, scan: Scan) -> Iterator[McapMessage]:
    """Yield every message in the data section in file order; fill `scan` on the way."""
    try:
        f = open(path, "rb")  # noqa: SIM115 (closed in finally)
    except OSError as exc:
        raise RecordingError(f"cannot open recording {path}: {exc}") from None
    try:
        scan.size = os.fstat(f.fileno()).st_size
        offset = 0

        def truncated(reason: str) -> None:
            scan.truncated = TruncatedRecording(path, offset, scan.size, reason)

        magic = f.read(len(MAGIC))
        if magic != MAGIC:
            if len(magic) < len(MAGIC) and MAGIC.startswith(magic):  # killed right at start
                truncated("the file ends before its first record")
                return
            raise RecordingError(f"{path} is not an MCAP file (bad magic)")
        offset = len(MAGIC)

        while True:
            head = _read_exact(f, _RECORD_HEADER.size)
            if head is None:
                truncated("the file ends without a summary")
                return
            opcode, length = _RECORD_HEADER.unpack(head)
            if offset + _RECORD_HEADER.size + length > scan.size:
                truncated(f"the file ends inside a record (opcode {opcode:#04x})")
                return
            body = _read_exact(f, length)
            if body is None:  # the file shrank under us
                truncated("the file ends inside a record")
                return
            stream = ReadDataStream(io.BytesIO(body))
            if opcode == Opcode.CHUNK:
                try:
                    records = breakup_chunk(Chunk.read(stream), validate_crc=True)
                except Exception as exc:  # CRC mismatch, bad zstd frame, torn record
                    truncated(f"a corrupt chunk ({type(exc).__name__}: {exc})")
                    return
                scan.chunks += 1
                for rec in records:
                    if isinstance(rec, McapMessage):
                        yield rec
                    elif isinstance(rec, Channel):
                        scan.channels[rec.id] = rec
                    elif isinstance(rec, Schema):
                        scan.schemas[rec.id] = rec
            elif opcode == Opcode.MESSAGE:
                yield McapMessage.read(stream, length)
            elif opcode == Opcode.CHANNEL:
                ch = Channel.read(stream)
                scan.channels[ch.id] = ch
            elif opcode == Opcode.SCHEMA:
                sc = Schema.read(stream)
                scan.schemas[sc.id] = sc
            elif opcode == Opcode.HEADER:
                try:
                    stream.read_prefixed_string()  # profile
                    scan.library = stream.read_prefixed_string()
                except McapError:
                    pass
            elif opcode == Opcode.DATA_END:
                # The summary follows; the footer and closing magic mark a finished file.
                f.seek(scan.size - len(MAGIC) - 9 - 20)
                tail = f.read()
                scan.complete = (
                    len(tail) == 9 + 20 + len(MAGIC)
                    and tail[0] == Opcode.FOOTER
                    and tail.endswith(MAGIC)
                )
                if not scan.complete:
                    offset = scan.size
                    truncated("the summary is incomplete")
                return
            offset += _RECORD_HEADER.size + length
    finally:
        f.close()


def _report(
    trunc: TruncatedRecording, on_truncated: Callable[[TruncatedRecording], None] | None
) -> None:
    if on_truncated is not None:
        on_truncated(trunc)
    else:
        log.warning("%s", trunc)


def iter_raw(
    path: str | Path,
    include: Iterable[str] | None = None,
    exclude: Iterable[str] | None = None,
    *,
    quarantine: bool = False,
    on_truncated: Callable[[TruncatedRecording], None] | None = None,
    scan: Scan | None = None,
) -> Iterator[RawRecord]:
    """Stored messages, undecoded, in file order (quarantine channel only if `quarantine`)."""
    scan = scan or Scan(Path(path))
    keep = KeyFilter(include, exclude)
    for m in _walk(Path(path), scan):
        ch = scan.channels.get(m.channel_id)
        if ch is None:
            continue  # a message before its channel: cannot happen in files we write
        if ch.topic == QUARANTINE_TOPIC and not quarantine:
            continue
        if not keep(ch.topic):
            continue
        sc = scan.schemas.get(ch.schema_id)
        yield RawRecord(ch.topic, m.log_time, m.publish_time, sc.name if sc else "", m.data)
    if scan.truncated is not None:
        _report(scan.truncated, on_truncated)


def iter_records(
    path: str | Path,
    include: Iterable[str] | None = None,
    exclude: Iterable[str] | None = None,
    *,
    on_truncated: Callable[[TruncatedRecording], None] | None = None,
    scan: Scan | None = None,
) -> Iterator[Record]:
    """Decoded messages `(key, log_time_ns, publish_time_ns, msg)` in file order.

    Quarantined samples are skipped (read them with `iter_quarantine`). A message that does not
    decode under its key's type raises `codec.ProtoDecodeError` naming the key.
    """
    decoders: dict[str, type[Message]] = {}
    for raw in iter_raw(path, include, exclude, on_truncated=on_truncated, scan=scan):
        tp = decoders.get(raw.topic)
        if tp is None:
            try:
                tp = decoders[raw.topic] = keys.type_for_key(raw.topic)
            except keys.KeyExprError as exc:
                raise codec.ProtoDecodeError(raw.topic, str(exc)) from None
        msg = codec.from_json(tp, raw.data, raw.topic)
        yield Record(raw.topic, raw.log_time_ns, raw.publish_time_ns, msg)


def iter_quarantine(
    path: str | Path, *, on_truncated: Callable[[TruncatedRecording], None] | None = None
) -> Iterator[Quarantined]:
    """The quarantined samples of a recording, in file order."""
    for raw in iter_raw(path, [QUARANTINE_TOPIC], quarantine=True, on_truncated=on_truncated):
        q = _QUARANTINE_DECODER.decode(raw.data)
        yield Quarantined(q.key, raw.log_time_ns, q.reason, base64.b64decode(q.payload_base64))


_FOOTER: Final = struct.Struct("<BQQQI")  # opcode, length, summary start, offsets start, CRC
_DATA_END_SIZE: Final = 1 + 8 + 4  # opcode, length, data section CRC


def check_integrity(path: str | Path) -> list[str]:
    """Problems with a finished file's CRCs (empty = every CRC present checks out).

    Checks every chunk's CRC, the data section CRC stored in DataEnd (when written), and the
    summary CRC stored in the footer, the way `mcap doctor` does.
    """
    p = Path(path)
    scan = Scan(p)
    for _ in _walk(p, scan):  # chunk CRCs are validated on the way
        pass
    if scan.truncated is not None:
        return [str(scan.truncated)]
    return _check_tail_crcs(p, scan.size)


def _check_tail_crcs(p: Path, size: int) -> list[str]:
    """The data section and summary CRCs of a file whose footer is in place."""
    problems: list[str] = []
    with open(p, "rb") as f:
        footer_at = size - len(MAGIC) - _FOOTER.size
        f.seek(footer_at)
        opcode, _, summary_start, summary_offsets, summary_crc = _FOOTER.unpack(
            f.read(_FOOTER.size)
        )
        data_end_at = (summary_start or footer_at) - _DATA_END_SIZE
        f.seek(data_end_at)
        de = f.read(_DATA_END_SIZE)
        if de[0] != Opcode.DATA_END:
            return [f"{p}: no DataEnd record where the footer says the data section ends"]
        (data_crc,) = struct.unpack("<I", de[9:])
        if data_crc:
            f.seek(0)
            crc, left = 0, data_end_at
            while left:
                block = f.read(min(left, 1 << 20))
                crc, left = zlib.crc32(block, crc), left - len(block)
            if crc != data_crc:
                problems.append(f"{p}: data section CRC {crc:#010x} != stored {data_crc:#010x}")
        if summary_crc and summary_start:
            f.seek(summary_start)
            crc = zlib.crc32(f.read(footer_at - summary_start))
            crc = zlib.crc32(struct.pack("<BQQQ", opcode, 20, summary_start, summary_offsets), crc)
            if crc != summary_crc:
                problems.append(f"{p}: summary CRC {crc:#010x} != stored {summary_crc:#010x}")
    return problems


@dataclass
class ChannelInfo:
    topic: str
    type_name: str
    messages: int = 0
    bytes: int = 0
    first_log_ns: int = 0
    last_log_ns: int = 0

    @property
    def rate_hz(self) -> float:
        span = (self.last_log_ns - self.first_log_ns) / 1e9
        return (self.messages - 1) / span if self.messages > 1 and span > 0 else 0.0


@dataclass
class RecordingInfo:
    """What `footpath info` shows: channels, counts, rates, duration, quarantine, integrity."""

    path: Path
    size_bytes: int
    complete: bool
    truncated: str | None
    chunks: int
    library: str
    first_log_ns: int
    last_log_ns: int
    channels: list[ChannelInfo]
    quarantined: list[Quarantined]
    crc_problems: list[str]  # empty when every CRC checks out (chunks always; tail if complete)

    @property
    def messages(self) -> int:
        return sum(c.messages for c in self.channels)

    @property
    def duration_s(self) -> float:
        return max(0, self.last_log_ns - self.first_log_ns) / 1e9

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "size_bytes": self.size_bytes,
            "complete": self.complete,
            "truncated": self.truncated,
            "chunks": self.chunks,
            "crc_problems": self.crc_problems,
            "library": self.library,
            "messages": self.messages,
            "start_ns": self.first_log_ns,
            "end_ns": self.last_log_ns,
            "duration_s": self.duration_s,
            "channels": [
                {
                    "topic": c.topic,
                    "type": c.type_name,
                    "messages": c.messages,
                    "bytes": c.bytes,
                    "rate_hz": c.rate_hz,
                    "start_ns": c.first_log_ns,
                    "end_ns": c.last_log_ns,
                }
                for c in self.channels
            ],
            "quarantined": [
                {
                    "key": q.key,
                    "log_time_ns": q.log_time_ns,
                    "reason": q.reason,
                    "payload_bytes": len(q.payload),
                }
                for q in self.quarantined
            ],
        }


def read_info(path: str | Path, *, max_quarantined: int = 1000) -> RecordingInfo:
    """Walk the whole file (works on truncated files) and summarise it."""
    p = Path(path)
    scan = Scan(p)
    by_topic: dict[str, ChannelInfo] = {}
    quarantined: list[Quarantined] = []
    first = last = 0
    for raw in iter_raw(p, quarantine=True, on_truncated=lambda t: None, scan=scan):
        c = by_topic.get(raw.topic)
        if c is None:
            name = raw.schema_name.removeprefix("footpath.") or "?"
            c = by_topic[raw.topic] = ChannelInfo(raw.topic, name, first_log_ns=raw.log_time_ns)
        c.messages += 1
        c.bytes += len(raw.data)
        c.first_log_ns = min(c.first_log_ns, raw.log_time_ns)
        c.last_log_ns = max(c.last_log_ns, raw.log_time_ns)
        first = raw.log_time_ns if first == 0 else min(first, raw.log_time_ns)
        last = max(last, raw.log_time_ns)
        if raw.topic == QUARANTINE_TOPIC and len(quarantined) < max_quarantined:
            q = _QUARANTINE_DECODER.decode(raw.data)
            quarantined.append(
                Quarantined(q.key, raw.log_time_ns, q.reason, base64.b64decode(q.payload_base64))
            )
    return RecordingInfo(
        path=p,
        size_bytes=scan.size,
        complete=scan.complete,
        truncated=str(scan.truncated) if scan.truncated else None,
        chunks=scan.chunks,
        library=scan.library,
        first_log_ns=first,
        last_log_ns=last,
        channels=sorted(by_topic.values(), key=lambda c: c.topic),
        quarantined=quarantined,
        crc_problems=_check_tail_crcs(p, scan.size) if scan.complete else [],
    )
