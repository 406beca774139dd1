"""The recorder's file side: raw footpath samples in, MCAP files out (no Zenoh here).

`RunWriter.write(key, payload, log_time_ns)` decodes a sample strictly under its key's
registered type and stores it as JSON on the key's own channel; a sample that does not decode
(garbage, wrong type, NaN, a key with no registered type) is stored raw on the quarantine
channel instead, so nothing that reached the recorder is ever dropped.

File layout (the contract the reader, replay, viz and the mission runner code against):

- one channel per concrete key, channel topic = the key (`footpath/digit/sim/pose`);
- schema name `footpath.<TypeName>`, schema encoding `jsonschema`, data
  `proto.codec.json_schema_bytes(type)`; message encoding `json`, data `proto.codec.to_json(msg)`;
- log time = receive wall time (ns), publish time = `header.stamp_ns` (the log time for
  messages without a header), sequence = `header.seq` (mod 2**32);
- quarantine: topic `footpath/_quarantine`, JSON `{key, reason, payload_base64}` with a small
  JSON schema, log time = receive time.

Chunks are zstd-compressed and closed at least every `flush_period_s` (`tick`), and the file
object is flushed with them, so a killed recorder loses at most that much. `close()` writes the
summary and index. Rotation by size or duration starts a new, self-contained file.
"""

from __future__ import annotations

import base64
import io
import json
import os
import struct
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import lz4.frame
import msgspec
import zstandard
from mcap.opcode import Opcode
from mcap.records import Chunk, ChunkIndex, MessageIndex
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, IndexType, Writer

from proto import codec, keys
from proto.messages import Message

QUARANTINE_TOPIC: Final = f"{keys.ROOT}/_quarantine"
QUARANTINE_SCHEMA_NAME: Final = "footpath.QuarantinedSample"
LIBRARY: Final = "footpath-recorder"
_U32: Final = 0xFFFF_FFFF

Compression = Literal["zstd", "lz4", "none"]
_COMPRESSION: Final[dict[str, CompressionType]] = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


class QuarantinedSample(msgspec.Struct, frozen=True, kw_only=True):
    """A sample that did not decode under its key's type, kept as received."""

    key: str  # the key it arrived on
    reason: str  # why it did not decode
    payload_base64: str  # the raw payload, base64


def quarantine_schema_bytes() -> bytes:
    """JSON schema of the quarantine channel's messages."""
    schema = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": QUARANTINE_SCHEMA_NAME,
        "type": "object",
        "properties": {
            "key": {"type": "string"},
            "reason": {"type": "string"},
            "payload_base64": {"type": "string", "contentEncoding": "base64"},
        },
        "required": ["key", "reason", "payload_base64"],
    }
    return json.dumps(schema, sort_keys=True).encode()


class RecorderFileError(RuntimeError):
    """An output file cannot be created or written."""


@dataclass
class ChannelStats:
    """What one file holds for one channel."""

    type_name: str
    messages: int = 0
    first_log_ns: int = 0
    last_log_ns: int = 0


@dataclass
class FileStats:
    """What one finished (or current) output file holds."""

    path: Path
    channels: dict[str, ChannelStats] = field(default_factory=dict)
    quarantined: int = 0
    chunks_forced: int = 0  # chunk boundaries forced by time (flush period)
    file_bytes: int = 0
    first_log_ns: int = 0
    last_log_ns: int = 0

    @property
    def messages(self) -> int:
        return sum(c.messages for c in self.channels.values())

    @property
    def duration_s(self) -> float:
        return max(0, self.last_log_ns - self.first_log_ns) / 1e9


def unique_path(path: Path) -> Path:
    """`path` itself if free, else `stem-1.mcap`, `stem-2.mcap`, ... (never overwrite a run)."""
    if not path.exists():
        return path
    n = 1
    while True:
        candidate = path.with_name(f"{path.stem}-{n}{path.suffix}")
        if not candidate.exists():
            return candidate
        n += 1


def default_path(directory: str | Path, now_s: float | None = None) -> Path:
    """`<directory>/<UTC timestamp>.mcap`, e.g. `runs/20261214T171200Z.mcap`, made unique."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(time.time() if now_s is None else now_s))
    return unique_path(Path(directory) / f"{stamp}.mcap")


# A Message record's head: opcode, record length, channel id, sequence, log time, publish time
# (MCAP spec, "Message" op 0x05); the record length counts the 22 fixed bytes plus the data.
_MESSAGE_HEAD: Final = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED: Final = 2 + 4 + 8 + 8
ZSTD_LEVEL: Final = 1  # chunk compression level; the mcap Writer's own is zstandard's default, 3


class _MessageAppender:
    """Appends Message records straight into an mcap `Writer`'s open chunk, and closes chunks.

    `Writer.add_message` builds a `Message` object and writes its fields one `struct.pack` at a
    time, and the Writer compresses every chunk at zstd's default level 3: together about half
    of the recorder's per-sample budget (BENCHMARKS.md, recorder). This packs a record's head in
    one call, doing the same bookkeeping (chunk message index, chunk and file statistics, chunk
    size check) on the Writer's own structures, and closes chunks as the Writer does but at
    `zstd_level` (level 1 is much faster at about the same ratio on our data), so the records,
    indexes and summary stay the library's. It relies on internals of the pinned mcap release;
    `tests/unit/test_recorder_files.py` checks that at level 3 a file written this way is byte-
    for-byte the file `Writer.add_message` writes. Without those internals, `add` is the
    library's `add_message` and chunks are the library's.
    """

    def __init__(self, writer: Writer, chunk_size: int, zstd_level: int = ZSTD_LEVEL) -> None:
        self._w: Any = writer
        self._chunk_size = chunk_size
        self._chunk: Any = getattr(writer, "_Writer__chunk_builder", None)
        self._stats: Any = getattr(writer, "_Writer__statistics", None)
        needed = ("_Writer__compression", "_Writer__enable_crcs", "_Writer__stream",
                  "_Writer__record_builder", "_Writer__index_types", "_Writer__chunk_indices",
                  "_Writer__flush", "_Writer__finalize_chunk")  # fmt: skip
        self.fast = (
            self._chunk is not None
            and self._stats is not None
            and all(hasattr(writer, n) for n in needed)
            and hasattr(getattr(self._chunk, "record_writer", None), "_buffer")
        )
        if not self.fast:
            self.add = writer.add_message  # type: ignore[method-assign]
            return
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)
        # The Writer calls `self.__finalize_chunk()`, an attribute lookup on the instance.
        writer._Writer__finalize_chunk = self._finalize_chunk  # type: ignore[attr-defined]

    def add(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
            sequence: int) -> None:  # fmt: skip
        """`Writer.add_message(channel_id, log_time, data, publish_time, sequence)`, faster."""
        cb = self._chunk
        buf = cb.record_writer._buffer
        offset = buf.tell()
        if cb.num_messages == 0 or log_time < cb.message_start_time:
            cb.message_start_time = log_time
        cb.message_end_time = max(cb.message_end_time, log_time)
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        index.records.append((log_time, offset))
        cb.num_messages += 1
        buf.write(
            _MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id, sequence,
                               log_time, publish_time)
        )  # fmt: skip
        buf.write(data)
        st = self._stats
        if st.message_count == 0 or log_time < st.message_start_time:
            st.message_start_time = log_time
        st.message_end_time = max(st.message_end_time, log_time)
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        if buf.tell() > self._chunk_size:
            self._finalize_chunk()

    def _finalize_chunk(self) -> None:
        """`Writer.__finalize_chunk` of mcap 1.6.0, with our zstd compressor."""
        w, cb = self._w, self._chunk
        if cb.num_messages == 0:
            return
        self._stats.chunk_count += 1
        chunk_data = cb.end()
        kind = w._Writer__compression
        if kind == CompressionType.ZSTD:
            compression, compressed = "zstd", self._zstd.compress(chunk_data)
        elif kind == CompressionType.LZ4:
            compression, compressed = "lz4", lz4.frame.compress(chunk_data)
        else:
            compression, compressed = "", chunk_data
        chunk = Chunk(
            compression=compression,
            data=compressed,
            message_start_time=cb.message_start_time,
            message_end_time=cb.message_end_time,
            uncompressed_crc=zlib.crc32(chunk_data) if w._Writer__enable_crcs else 0,
            uncompressed_size=len(chunk_data),
        )
        flush, rb = w._Writer__flush, w._Writer__record_builder
        flush()
        chunk_start = w._Writer__stream.tell()
        chunk.write(rb)
        chunk_index = ChunkIndex(
            message_start_time=chunk.message_start_time,
            message_end_time=chunk.message_end_time,
            chunk_start_offset=chunk_start,
            chunk_length=rb.count,
            message_index_offsets={},
            message_index_length=0,
            compression=chunk.compression,
            compressed_size=len(compressed),
            uncompressed_size=chunk.uncompressed_size,
        )
        flush()
        index_start = w._Writer__stream.tell()
        if w._Writer__index_types & IndexType.MESSAGE:
            for channel_id, index in cb.message_indices.items():
                chunk_index.message_index_offsets[channel_id] = index_start + rb.count
                index.write(rb)
        chunk_index.message_index_length = rb.count
        flush()
        w._Writer__chunk_indices.append(chunk_index)
        cb.reset()


class _File:
    """One open MCAP file with its channels (ids are per file)."""

    def __init__(
        self,
        path: Path,
        compression: Compression,
        chunk_size: int,
        metadata: dict[str, str],
        patched_chunks: bool = True,
    ) -> None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            # Exclusive create: two recorders never write into the same file.
            self.stream: io.BufferedWriter = open(path, "xb")  # noqa: SIM115 (closed in close())
        except OSError as exc:
            raise RecorderFileError(f"cannot create recording {path}: {exc}") from None
        self.path = path
        self.writer = Writer(
            self.stream,
            chunk_size=chunk_size,
            compression=_COMPRESSION[compression],
            enable_data_crcs=True,  # the data section's CRC in DataEnd: whole-file integrity
        )
        self.add_message = (
            _MessageAppender(self.writer, chunk_size).add
            if patched_chunks
            else self.writer.add_message  # the plain library path, measured beside ours
        )
        self.writer.start(profile="", library=LIBRARY)
        if metadata:
            self.writer.add_metadata("footpath", metadata)
        self.stream.flush()  # a recorder killed at once still leaves a readable file
        self.schemas: dict[str, int] = {}  # schema name -> id
        self.channels: dict[str, int] = {}  # topic -> channel id
        self.stats = FileStats(path)
        self.opened_mono = time.monotonic()
        self.dirty = False  # messages added since the last flush
        self.dirty_since_mono = 0.0  # when the first of them was added

    def channel(self, topic: str, schema_name: str, schema: Callable[[], bytes]) -> int:
        ch = self.channels.get(topic)
        if ch is None:
            sid = self.schemas.get(schema_name)
            if sid is None:
                sid = self.writer.register_schema(
                    name=schema_name, encoding=SchemaEncoding.JSONSchema, data=schema()
                )
                self.schemas[schema_name] = sid
            ch = self.writer.register_channel(
                topic=topic, message_encoding=MessageEncoding.JSON, schema_id=sid
            )
            self.channels[topic] = ch
        return ch

    def add(self, ch: int, topic: str, type_name: str, log_ns: int, pub_ns: int, seq: int,
            data: bytes) -> None:  # fmt: skip
        """Add one message (the general path; `RunWriter.append` inlines it)."""
        self.add_message(ch, log_ns, data, pub_ns, seq)
        self.mark_dirty()
        self.count(topic, type_name, log_ns)

    def mark_dirty(self) -> None:
        if not self.dirty:
            self.dirty = True
            self.dirty_since_mono = time.monotonic()

    def count(self, topic: str, type_name: str, log_ns: int) -> ChannelStats:
        st = self.stats
        cs = st.channels.get(topic)
        if cs is None:
            cs = st.channels[topic] = ChannelStats(type_name, first_log_ns=log_ns)
            if st.first_log_ns == 0 or log_ns < st.first_log_ns:
                st.first_log_ns = log_ns
        cs.messages += 1
        cs.last_log_ns = log_ns
        st.last_log_ns = max(st.last_log_ns, log_ns)
        return cs

    def flush(self) -> None:
        """Close the chunk in progress and push everything to the OS."""
        self.writer.flush()
        self.stream.flush()
        self.dirty = False

    def size(self) -> int:
        return self.stream.tell()

    def close(self) -> FileStats:
        self.writer.finish()
        self.stream.flush()
        os.fsync(self.stream.fileno())
        self.stats.file_bytes = self.stream.tell()
        self.stream.close()
        return self.stats


_json_encode: Final = msgspec.json.Encoder().encode  # what `codec.to_json` does
_UNSEEN: Final = object()


@dataclass(frozen=True)
class _Route:
    """How samples on one key are decoded and which schema their channel gets."""

    type: type[Message]
    decoder: msgspec.msgpack.Decoder[Any]
    schema_name: str


@dataclass(frozen=True)
class Quarantine:
    """A sample bound for the quarantine channel, and why."""

    key: str
    payload: bytes
    log_time_ns: int
    reason: str


# A sample ready for the file: (key, log ns, publish ns, seq, JSON, route), or a quarantine.
Prepared = tuple[str, int, int, int, bytes, _Route] | Quarantine


def _reason(tp: type[Message], payload: bytes, key: str) -> str:
    """The codec's own wording of why `payload` is not a valid `tp`."""
    try:
        codec.decode_as(tp, payload, key)
    except codec.ProtoDecodeError as exc:
        return exc.reason
    return f"not a valid {tp.__name__}"


class RunWriter:
    """Writes one recording run: one MCAP file, or several with rotation."""

    def __init__(
        self,
        path: Path,
        *,
        compression: Compression = "zstd",
        chunk_size_bytes: int = 1 << 20,
        flush_period_s: float = 1.0,
        rotate_size_bytes: int = 0,
        rotate_duration_s: float = 0.0,
        metadata: dict[str, str] | None = None,
        patched_chunks: bool = True,
    ) -> None:
        if not flush_period_s > 0:
            raise ValueError(f"flush_period_s must be positive, got {flush_period_s}")
        self._base = path
        self._compression: Compression = compression
        self._chunk_size = chunk_size_bytes
        self._flush_period_s = flush_period_s
        self._rotate_size = rotate_size_bytes
        self._rotate_duration_s = rotate_duration_s
        self._metadata = dict(metadata or {})
        self._patched = patched_chunks  # False: `Writer.add_message` and the library's chunks
        # key -> how to decode it; None = no type is registered for the key.
        self._routes: dict[str, _Route | None] = {}
        self.finished: list[FileStats] = []
        self._part = 0
        self._file: _File | None = self._open(unique_path(path))

    # ------------------------------------------------------------------ files
    def _open(self, path: Path) -> _File:
        meta = dict(self._metadata, part=str(self._part))
        return _File(path, self._compression, self._chunk_size, meta, self._patched)

    @property
    def path(self) -> Path:
        """The file being written now."""
        if self._file is None:
            raise RecorderFileError("the run is closed")
        return self._file.path

    @property
    def current(self) -> FileStats:
        if self._file is None:
            raise RecorderFileError("the run is closed")
        return self._file.stats

    @property
    def bytes_written(self) -> int:
        """Bytes in the current file so far (the open chunk not included)."""
        return self._file.size() if self._file is not None else 0

    def _rotate(self) -> None:
        assert self._file is not None
        self.finished.append(self._file.close())
        self._part += 1
        b = self._base
        self._file = self._open(unique_path(b.with_name(f"{b.stem}-{self._part:03d}{b.suffix}")))

    # ------------------------------------------------------------------ samples
    def _route(self, key: str) -> _Route | None:
        route = self._routes.get(key, _UNSEEN)
        if route is _UNSEEN:
            try:
                tp = keys.type_for_key(key)
                route = _Route(tp, msgspec.msgpack.Decoder(tp), f"footpath.{tp.__name__}")
            except keys.KeyExprError:
                route = None
            self._routes[key] = route
        return route  # type: ignore[return-value]

    def write(self, key: str, payload: bytes, log_time_ns: int) -> bool:
        """Record one sample; returns False if it went to quarantine."""
        return self.append(self.prepare(key, payload, log_time_ns))

    def prepare(self, key: str, payload: bytes, log_time_ns: int) -> Prepared:
        """Decode and JSON-encode one sample (no file access, so it may run on another thread
        than `append`): a `(key, log ns, publish ns, seq, json, route)` tuple, or a
        `Quarantine` when the sample does not decode under its key's type.
        """
        route = self._routes.get(key) or self._route(key)
        if route is None:
            return Quarantine(key, payload, log_time_ns, "no message type is registered for key")
        try:
            # The same strict decoder `codec.decode_as` uses, minus its per-call lookups.
            msg = route.decoder.decode(payload)
        except (msgspec.DecodeError, ValueError, TypeError):
            return Quarantine(key, payload, log_time_ns, _reason(route.type, payload, key))
        header = getattr(msg, "header", None)
        if header is not None:
            return (key, log_time_ns, header.stamp_ns, header.seq & _U32, _json_encode(msg), route)
        return (key, log_time_ns, log_time_ns, 0, _json_encode(msg), route)

    def append(self, item: Prepared) -> bool:
        """Add a prepared sample to the file; returns False if it went to quarantine.

        This is the recorder's per-sample hot path, hence the inlined bookkeeping.
        """
        f = self._file
        if f is None:
            raise RecorderFileError("the run is closed")
        if type(item) is not tuple:
            assert isinstance(item, Quarantine)
            self._quarantine(item.key, item.payload, item.log_time_ns, item.reason)
            return False
        key, log_time_ns, pub_ns, seq, data, route = item
        ch = f.channels.get(key)
        if ch is None:
            tp = route.type
            ch = f.channel(key, route.schema_name, lambda: codec.json_schema_bytes(tp))
        f.add_message(ch, log_time_ns, data, pub_ns, seq)
        if not f.dirty:
            f.mark_dirty()
        cs = f.stats.channels.get(key)
        if cs is None:
            f.count(key, route.type.__name__, log_time_ns)
        else:
            cs.messages += 1
            cs.last_log_ns = log_time_ns
            f.stats.last_log_ns = max(f.stats.last_log_ns, log_time_ns)
        return True

    def quarantine(self, key: str, payload: bytes, log_time_ns: int, reason: str) -> None:
        """Store a sample the recorder refuses to decode (e.g. a delete sample) raw."""
        self._quarantine(key, payload, log_time_ns, reason)

    def _quarantine(self, key: str, payload: bytes, log_time_ns: int, reason: str) -> None:
        f = self._file
        assert f is not None
        ch = f.channel(QUARANTINE_TOPIC, QUARANTINE_SCHEMA_NAME, quarantine_schema_bytes)
        rec = QuarantinedSample(
            key=key, reason=reason, payload_base64=base64.b64encode(payload).decode()
        )
        data = msgspec.json.encode(rec)
        f.add(ch, QUARANTINE_TOPIC, "QuarantinedSample", log_time_ns, log_time_ns, 0, data)
        f.stats.quarantined += 1

    # ------------------------------------------------------------------ time
    def tick(self, now_mono: float | None = None) -> None:
        """Force a chunk boundary once the flush period has passed; rotate when due.

        Call it often (the node calls it after every batch and from a timer).
        """
        f = self._file
        if f is None:
            return
        now = time.monotonic() if now_mono is None else now_mono
        # The period counts from the oldest message not yet on disk.
        if f.dirty and now - f.dirty_since_mono >= self._flush_period_s:
            f.flush()
            f.stats.chunks_forced += 1
        if (self._rotate_size and f.size() >= self._rotate_size) or (
            self._rotate_duration_s and now - f.opened_mono >= self._rotate_duration_s
        ):
            self._rotate()

    def close(self) -> list[FileStats]:
        """Finish the current file (summary and index); returns every file of the run."""
        if self._file is not None:
            self.finished.append(self._file.close())
            self._file = None
        return list(self.finished)
