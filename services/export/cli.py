"""`footpath export --foxglove IN.mcap OUT.mcap`: a recording Foxglove renders natively.

    footpath export --foxglove runs/latest/recording.mcap runs/latest/foxglove.mcap
    python -m services.export --foxglove IN.mcap OUT.mcap [--only-foxglove] [--no-progress]

OUT holds every channel of IN as it was (footpath's own JSON schemas; `--only-foxglove` leaves
them out) plus the channels of `services.export.foxglove` with Foxglove's schemas, JSON
encoded, so its 3D panel shows the map, costs, obstacles, path, robot, trajectory and sensors,
and its log panel the events. Foxglove records keep their source message's log time (receive
time) and carry the stack-clock stamp as publish time and in their `timestamp` fields. A
recording cut short by a crash exports up to its last complete chunk.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from tqdm import tqdm

from proto import codec, keys
from proto.messages import Message
from services.export.foxglove import SCHEMAS, FoxgloveMapper
from services.recorder.reader import RecordingError, Scan, TruncatedRecording, iter_raw
from services.runtime.config import stack_robot

LIBRARY = "footpath export"


class ExportError(RuntimeError):
    """The input cannot be read or the output cannot be written."""


@dataclass
class ExportStats:
    """What an export read and wrote."""

    messages: int = 0  # messages read from IN
    copied: int = 0  # of them written to OUT unchanged
    foxglove: dict[str, int] = field(default_factory=dict)  # per Foxglove schema, records written
    decode_errors: int = 0  # messages that did not decode (or could not be mapped): skipped
    truncated: str = ""  # how IN ended early, if it did
    elapsed_s: float = 0.0

    @property
    def foxglove_total(self) -> int:
        return sum(self.foxglove.values())


def _message_count(path: Path) -> int | None:
    """The message count of IN's summary (for the progress bar), None without a summary."""
    try:
        with path.open("rb") as fh:
            summary = make_reader(fh).get_summary()
    except (McapError, ValueError, EOFError, OSError):
        return None
    if summary is None or summary.statistics is None:
        return None
    return int(summary.statistics.message_count)


def export_foxglove(
    src: str | Path,
    dst: str | Path,
    *,
    copy: bool = True,
    progress: bool = True,
) -> ExportStats:
    """Write `dst`: `src`'s channels (if `copy`) plus its Foxglove channels; return the stats."""
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise ExportError(f"{src}: no such MCAP file")
    if src.resolve() == dst.resolve():
        raise ExportError(f"{dst}: the output must not overwrite the input")
    stats = ExportStats()
    t0 = time.perf_counter()
    scan = Scan(src)
    mappers: dict[str, FoxgloveMapper] = {}
    types: dict[str, type[Message] | None] = {}
    fox_channels: dict[str, int] = {}
    src_channels: dict[str, int] = {}
    schema_ids: dict[tuple[str, bytes], int] = {}
    dst.parent.mkdir(parents=True, exist_ok=True)
    encoder = msgspec.json.Encoder()

    def on_truncated(t: TruncatedRecording) -> None:
        stats.truncated = str(t)

    with dst.open("wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="", library=LIBRARY)

        def schema_id(name: str, encoding: str, data: bytes) -> int:
            sid = schema_ids.get((name, data))
            if sid is None:
                sid = schema_ids[(name, data)] = w.register_schema(name, encoding, data)
            return sid

        def fox_channel(topic: str, schema: str) -> int:
            cid = fox_channels.get(topic)
            if cid is None:
                data = json.dumps(SCHEMAS[schema], sort_keys=True).encode()
                sid = schema_id(schema, SchemaEncoding.JSONSchema, data)
                cid = fox_channels[topic] = w.register_channel(topic, MessageEncoding.JSON, sid)
            return cid

        def copy_channel(topic: str) -> int:
            cid = src_channels.get(topic)
            if cid is None:
                ch = next(c for c in scan.channels.values() if c.topic == topic)
                sc = scan.schemas.get(ch.schema_id)
                sid = schema_id(sc.name, sc.encoding, sc.data) if sc is not None else 0
                cid = src_channels[topic] = w.register_channel(
                    topic, ch.message_encoding, sid, dict(ch.metadata)
                )
            return cid

        bar = tqdm(
            total=_message_count(src),
            unit="msg",
            desc=f"{src.name} -> {dst.name}",
            disable=not progress,
        )
        try:
            for raw in iter_raw(src, quarantine=True, on_truncated=on_truncated, scan=scan):
                stats.messages += 1
                bar.update(1)
                if copy:
                    w.add_message(
                        copy_channel(raw.topic),
                        log_time=raw.log_time_ns,
                        publish_time=raw.publish_time_ns,
                        data=raw.data,
                    )
                    stats.copied += 1
                if raw.topic not in types:
                    types[raw.topic] = _type_for(raw.topic)
                tp = types[raw.topic]
                if tp is None:
                    continue
                robot = keys.parse(raw.topic).robot
                mapper = mappers.get(robot)
                if mapper is None:
                    # The recording does not carry the robot's body: draw the stack's.
                    mapper = mappers[robot] = FoxgloveMapper(robot, body=stack_robot())
                if not mapper.handles(raw.topic):
                    continue
                try:
                    msg = codec.from_json(tp, raw.data, raw.topic)
                    outs = mapper.map(raw.topic, msg)
                except ValueError:  # ProtoDecodeError, or an array of the wrong shape
                    stats.decode_errors += 1
                    continue
                for out in outs:
                    w.add_message(
                        fox_channel(out.topic, out.schema),
                        log_time=raw.log_time_ns,
                        publish_time=raw.publish_time_ns,
                        data=encoder.encode(out.message),
                    )
                    stats.foxglove[out.schema] = stats.foxglove.get(out.schema, 0) + 1
        except RecordingError as exc:
            raise ExportError(str(exc)) from None
        finally:
            bar.close()
            w.finish()
    stats.elapsed_s = time.perf_counter() - t0
    return stats


def _type_for(topic: str) -> type[Message] | None:
    try:
        return keys.type_for_key(topic)
    except keys.KeyExprError:
        return None  # quarantine, diagnostics of unknown producers, other tools' channels


# --------------------------------------------------------------------------- command line
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--foxglove",
        action="store_true",
        required=True,
        help="add channels with Foxglove's schemas (the only format so far)",
    )
    p.add_argument("input", metavar="IN.mcap", help="footpath MCAP recording")
    p.add_argument("output", metavar="OUT.mcap", help="MCAP file to write")
    p.add_argument(
        "--only-foxglove", action="store_true", help="leave the recording's own channels out"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: Any) -> int:
    stats = export_foxglove(
        args.input, args.output, copy=not args.only_foxglove, progress=not args.no_progress
    )
    kinds = ", ".join(
        f"{n} {k.removeprefix('foxglove.')}" for k, n in sorted(stats.foxglove.items())
    )
    print(
        f"wrote {args.output}: {stats.foxglove_total} Foxglove messages ({kinds}), "
        f"{stats.copied} of {stats.messages} source messages copied, "
        f"{stats.decode_errors} undecodable, in {stats.elapsed_s:.1f} s"
    )
    if stats.truncated:
        print(f"note: {stats.truncated}", file=sys.stderr)
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("export", help="convert a recording for another tool (Foxglove)")
    add_arguments(p)
    p.set_defaults(run=run)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m services.export", description=(__doc__ or "").split("\n")[0]
    )
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run(args)
    except ExportError as exc:
        print(f"export: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
