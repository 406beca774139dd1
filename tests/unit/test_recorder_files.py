"""Recorder files without Zenoh: the MCAP layout, quarantine, chunk timing, rotation, truncation.

Every file is written by `RunWriter` and read back both by footpath's reader and by the `mcap`
package's own reader with CRC validation, which stands in for Foxglove and the `mcap` CLI.
"""

from __future__ import annotations

import base64
import json
import math
import shutil
import time
from pathlib import Path

import jsonschema
import msgspec
import numpy as np
import pytest
from mcap.reader import make_reader

from proto import codec, keys
from proto.arrays import Array
from proto.messages import Diagnostics, Header, Message, OccupancyGrid, Odometry
from proto.messages import Path as PathMsg
from services.recorder.reader import (
    RecordingError,
    TruncatedRecording,
    check_integrity,
    iter_quarantine,
    iter_raw,
    iter_records,
    read_info,
)
from services.recorder.writer import (
    QUARANTINE_TOPIC,
    RunWriter,
    default_path,
    unique_path,
)


def _odom(i: int) -> Odometry:
    return Odometry(header=Header(stamp_ns=5_000 + i, seq=i), x=0.1 * i, y=-0.5, yaw=0.01 * i)


def _grid(i: int) -> OccupancyGrid:
    cells = np.random.default_rng(i).integers(-1, 101, size=(60, 80), dtype=np.int8)
    return OccupancyGrid(header=Header(stamp_ns=9_000 + i, seq=i), data=Array.from_numpy(cells))


def _samples(n: int) -> list[tuple[str, Message, int]]:
    """(key, message, log time) in arrival order over three keys of two robots."""
    out: list[tuple[str, Message, int]] = []
    for i in range(n):
        out.append((keys.POSE.key(), _odom(i), 1_000_000 + 10 * i))
        if i % 10 == 0:
            out.append((keys.GRID.key(), _grid(i), 1_000_000 + 10 * i + 1))
        if i % 7 == 0:
            out.append((keys.POSE.key("r2"), _odom(1000 + i), 1_000_000 + 10 * i + 2))
    return out


def _write(path: Path, samples: list[tuple[str, Message, int]], **kw: object) -> RunWriter:
    w = RunWriter(path, **kw)  # type: ignore[arg-type]
    for key, msg, t in samples:
        assert w.write(key, codec.encode(msg), t)
    return w


@pytest.mark.parametrize("patched_chunks", [True, False])  # ours, and the library's own path
def test_layout_round_trip_and_independent_reader(tmp_path: Path, patched_chunks: bool) -> None:
    samples = _samples(200)
    w = _write(tmp_path / "run.mcap", samples, patched_chunks=patched_chunks)
    nan_odom = msgspec.msgpack.encode(
        {"header": {"stamp_ns": 1}, "x": math.nan, "y": 0.0, "yaw": 0.0}
    )
    bad = [
        (keys.POSE.key(), b"\xc1garbage", 5),
        (keys.POSE.key(), msgspec.msgpack.encode({"x": "north"}), 6),  # wrong field type
        (keys.POSE.key(), nan_odom, 7),
        ("footpath/digit/nobody/knows", codec.encode(_odom(1)), 8),
    ]
    for key, payload, t in bad:
        assert not w.write(key, payload, 2_000_000 + t)
    (stats,) = w.close()
    assert stats.quarantined == 4

    # footpath's reader: same order, same content, header stamps as publish times.
    got = list(iter_records(tmp_path / "run.mcap"))
    assert [(r.key, r.msg, r.log_time_ns) for r in got] == samples
    for r in got:
        assert r.publish_time_ns == r.msg.header.stamp_ns  # type: ignore[attr-defined]

    # Quarantine keeps key, reason and the exact bytes.
    q = list(iter_quarantine(tmp_path / "run.mcap"))
    assert [(x.key, x.payload) for x in q] == [(k, p) for k, p, _ in bad]
    assert "Odometry" in q[0].reason and "finite" in q[2].reason
    assert "no message type" in q[3].reason

    # The mcap package's own reader, validating CRCs and the summary.
    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        counts = {
            summary.channels[cid].topic: n
            for cid, n in summary.statistics.channel_message_counts.items()
        }
        assert counts == {
            keys.POSE.key(): 200,
            keys.GRID.key(): 20,
            keys.POSE.key("r2"): 29,
            QUARANTINE_TOPIC: 4,
        }
        assert summary.chunk_indexes, "the file has a chunk index"
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        n = 0
        validators: dict[str, jsonschema.Draft202012Validator] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema is not None
            assert channel.message_encoding == "json"
            assert schema.encoding == "jsonschema"
            doc = json.loads(message.data)
            if channel.topic == QUARANTINE_TOPIC:
                assert schema.name == "footpath.QuarantinedSample"
                assert base64.b64decode(doc["payload_base64"])
            else:
                tp = keys.type_for_key(channel.topic)
                assert schema.name == f"footpath.{tp.__name__}"
                assert schema.data == codec.json_schema_bytes(tp)
                # What Foxglove does: validate the JSON against the channel's schema.
                if schema.name not in validators:
                    validators[schema.name] = jsonschema.Draft202012Validator(
                        json.loads(schema.data)
                    )
                validators[schema.name].validate(doc)
            n += 1
        assert n == 253


def test_integrity_check_finds_flipped_bytes(tmp_path: Path) -> None:
    path = tmp_path / "crc.mcap"
    _write(path, _samples(60), compression="none").close()
    assert check_integrity(path) == [] and read_info(path).crc_problems == []
    data = path.read_bytes()
    marker = codec.to_json(_odom(30))
    at = data.index(marker)  # inside the only chunk: its CRC and the data section CRC break
    bad = tmp_path / "bad_chunk.mcap"
    bad.write_bytes(data[:at] + b"X" + data[at + 1 :])
    assert any("corrupt chunk" in p for p in check_integrity(bad))
    footer_at = len(data) - 8 - 29  # the footer record sits before the closing magic
    summary_start = int.from_bytes(data[footer_at + 9 : footer_at + 17], "little")
    assert summary_start > 0
    worse = tmp_path / "bad_summary.mcap"
    flipped = bytes([data[summary_start + 20] ^ 0xFF])
    worse.write_bytes(data[: summary_start + 20] + flipped + data[summary_start + 21 :])
    problems = check_integrity(worse)
    assert any("summary CRC" in p for p in problems), problems


def test_iter_records_filters_by_key_expression(tmp_path: Path) -> None:
    samples = _samples(50)
    _write(tmp_path / "f.mcap", samples).close()
    only_r2 = list(iter_records(tmp_path / "f.mcap", include=["footpath/r2/**"]))
    assert [r.key for r in only_r2] == [k for k, _, _ in samples if "/r2/" in k]
    no_grid = list(iter_records(tmp_path / "f.mcap", exclude=["footpath/*/mapper/**"]))
    assert [r.key for r in no_grid] == [k for k, _, _ in samples if "mapper" not in k]
    with pytest.raises(ValueError, match="key expression"):
        list(iter_records(tmp_path / "f.mcap", include=["footpath//x"]))


def test_flush_period_puts_messages_on_disk_while_recording(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    w = RunWriter(path, flush_period_s=0.5)
    for i in range(10):
        w.write(keys.POSE.key(), codec.encode(_odom(i)), 100 + i)
    w.tick(now_mono=0.0)  # long before the period has passed: nothing forced yet
    assert list(iter_records(path, on_truncated=lambda t: None)) == []
    w.tick(now_mono=1e12)  # the period has passed: the chunk is closed and on disk
    seen: list[TruncatedRecording] = []
    got = list(iter_records(path, on_truncated=seen.append))
    assert [r.msg for r in got] == [_odom(i) for i in range(10)]
    assert seen and "without a summary" in seen[0].reason
    assert w.current.chunks_forced == 1
    w.close()
    assert read_info(path).complete


def test_rotation_by_size_splits_into_complete_files(tmp_path: Path) -> None:
    samples = [(keys.GRID.key(), _grid(i), 1_000 + i) for i in range(30)]
    w = RunWriter(tmp_path / "rot.mcap", rotate_size_bytes=20_000, flush_period_s=1e-9)
    for key, msg, t in samples:
        w.write(key, codec.encode(msg), t)
        w.tick()
    files = w.close()
    assert len(files) > 2
    assert files[0].path == tmp_path / "rot.mcap"
    assert files[1].path == tmp_path / "rot-001.mcap"
    back: list[Message] = []
    for f in files:
        info = read_info(f.path)
        assert info.complete and info.truncated is None
        back += [r.msg for r in iter_records(f.path)]
    assert back == [m for _, m, _ in samples]


def test_rotation_by_duration(tmp_path: Path) -> None:
    w = RunWriter(tmp_path / "d.mcap", rotate_duration_s=60.0)
    w.write(keys.POSE.key(), codec.encode(_odom(0)), 1)
    w.tick()  # well within the minute: same file
    assert w.path == tmp_path / "d.mcap"
    w.tick(now_mono=time.monotonic() + 61.0)
    assert w.path == tmp_path / "d-001.mcap"
    w.write(keys.POSE.key(), codec.encode(_odom(1)), 2)
    files = w.close()
    assert [f.messages for f in files] == [1, 1]
    assert [r.msg for f in files for r in iter_records(f.path)] == [_odom(0), _odom(1)]


def test_truncated_files_yield_every_complete_chunk(tmp_path: Path) -> None:
    samples = [(keys.POSE.key(), _odom(i), 10_000 + i) for i in range(400)]
    path = tmp_path / "full.mcap"
    w = RunWriter(path, flush_period_s=1e-9)
    for key, msg, t in samples:
        w.write(key, codec.encode(msg), t)
        if t % 40 == 39:
            w.tick()  # a chunk per 40 messages
    w.close()
    data = path.read_bytes()
    cut_path = tmp_path / "cut.mcap"
    previous = -1
    for cut in range(9, len(data), max(1, len(data) // 97)):
        cut_path.write_bytes(data[:cut])
        notes: list[TruncatedRecording] = []
        got = [r.msg for r in iter_records(cut_path, on_truncated=notes.append)]
        # A prefix of what was written, in whole chunks, never shrinking as the cut moves on.
        assert got == [m for _, m, _ in samples[: len(got)]]
        assert len(got) % 40 == 0 and len(got) >= previous
        previous = len(got)
        assert len(notes) == 1 and notes[0].size == cut
    assert previous == 400  # the last cuts only lose the summary


def test_corrupt_chunk_ends_the_walk_with_a_reason(tmp_path: Path) -> None:
    path = tmp_path / "c.mcap"
    w = RunWriter(path, compression="none", flush_period_s=1e-9)
    for i in range(100):
        w.write(keys.PATH.key(), codec.encode(_path(i)), 1 + i)
        if i % 10 == 9:
            w.tick()
    w.close()
    data = bytearray(path.read_bytes())
    marker = codec.to_json(_path(55))  # inside the sixth chunk
    at = bytes(data).index(marker)
    data[at + 20] ^= 0xFF
    path.write_bytes(bytes(data))
    notes: list[TruncatedRecording] = []
    got = [r.msg for r in iter_records(path, on_truncated=notes.append)]
    assert got == [_path(i) for i in range(50)]
    assert "corrupt chunk" in notes[0].reason


def _path(i: int) -> PathMsg:
    pts = np.column_stack([np.arange(5.0), np.full(5, float(i))])
    return PathMsg(header=Header(stamp_ns=i + 1), goal_id=f"g{i}", waypoints=Array.from_numpy(pts))


def test_info_counts_rates_and_quarantine(tmp_path: Path) -> None:
    path = tmp_path / "i.mcap"
    w = RunWriter(path)
    for i in range(101):  # 100 Hz for 1 s
        w.write(keys.POSE.key(), codec.encode(_odom(i)), 1_000_000_000 + i * 10_000_000)
    w.write(keys.diagnostics("mapper").key(), codec.encode(Diagnostics(service="m")), 1_500_000_000)
    w.write(keys.POSE.key(), b"junk", 1_600_000_000)
    w.close()
    info = read_info(path)
    assert info.complete and info.messages == 103
    assert info.duration_s == pytest.approx(1.0)
    by_topic = {c.topic: c for c in info.channels}
    assert by_topic[keys.POSE.key()].rate_hz == pytest.approx(100.0)
    assert by_topic[keys.POSE.key()].type_name == "Odometry"
    assert by_topic["footpath/digit/mapper/diagnostics"].type_name == "Diagnostics"
    assert [(q.key, q.payload) for q in info.quarantined] == [(keys.POSE.key(), b"junk")]
    doc = info.to_dict()
    assert doc["quarantined"][0]["payload_bytes"] == 4 and doc["messages"] == 103


def test_never_overwrites_and_rejects_non_mcap(tmp_path: Path) -> None:
    first = default_path(tmp_path, now_s=0.0)
    assert first.name == "19700101T000000Z.mcap"
    RunWriter(first).close()
    second = RunWriter(first)  # same name asked for again: a new file beside it
    assert second.path == tmp_path / "19700101T000000Z-1.mcap"
    second.close()
    assert unique_path(first) == tmp_path / "19700101T000000Z-2.mcap"
    not_mcap = tmp_path / "x.mcap"
    shutil.copy(__file__, not_mcap)
    with pytest.raises(RecordingError, match="not an MCAP file"):
        list(iter_raw(not_mcap))


def test_fast_message_path_writes_the_bytes_the_mcap_writer_writes() -> None:
    """The recorder's own Message-record packing and chunk closing equal the mcap Writer's."""
    import io
    import random

    from mcap.writer import CompressionType, Writer

    from services.recorder.writer import _MessageAppender

    rng = random.Random(7)
    # several chunks (small chunk size), forced chunk ends, log times out of order, 3 channels
    msgs = [
        (rng.randrange(3), 10_000 + i * 7 - rng.randrange(50), rng.randbytes(rng.randrange(1, 900)),
         rng.randrange(1 << 40), rng.randrange(1 << 32))
        for i in range(3000)
    ]  # fmt: skip

    def write(fast: bool) -> bytes:
        out = io.BytesIO()
        w = Writer(out, chunk_size=16_384, compression=CompressionType.ZSTD)
        # zstd at the Writer's own level, so the whole file must come out the same
        appender = _MessageAppender(w, 16_384, zstd_level=3) if fast else None
        assert appender is None or appender.fast, "mcap Writer internals are missing"
        w.start(profile="", library="t")
        sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
        chans = [w.register_channel(topic=f"t{k}", message_encoding="json", schema_id=sid)
                 for k in range(3)]  # fmt: skip
        for i, (c, log, data, pub, seq) in enumerate(msgs):
            (appender.add if appender else w.add_message)(chans[c], log, data, pub, seq)
            if i % 911 == 0:
                w.flush()
        w.finish()
        return out.getvalue()

    ours, theirs = write(True), write(False)
    assert len(ours) > 50_000
    assert ours == theirs
