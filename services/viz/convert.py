"""Convert a footpath MCAP recording to a Rerun `.rrd` with the live bridge's mapping.

    python -m services.viz.convert RUN.mcap [-o OUT.rrd] [--robot digit] [--no-progress]

The recorder writes one MCAP channel per key (topic = the key, e.g. `footpath/digit/sim/pose`),
messages as JSON that decode with `proto.codec.from_json(proto.keys.type_for_key(topic), data)`,
log_time = receive time. Messages are read in file (= receive) order and handed to
`services.viz.mapping.RerunMapper` (one per robot) as fast as they decode, with no real-time
wait; the `footpath/_quarantine` channel (samples that did not decode when recorded) is skipped.
Samples that do not decode now are counted, never fatal. `footpath replay RUN.mcap --rrd OUT`
calls `mcap_to_rrd`.
"""

from __future__ import annotations

import argparse
import struct
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb
from mcap.exceptions import McapError
from mcap.reader import McapReader, NonSeekingReader, make_reader
from tqdm import tqdm

from proto import codec, keys
from proto.messages import Message
from services.runtime.config import stack_robot
from services.viz.mapping import RerunMapper, blueprint

APPLICATION_ID = "footpath"
QUARANTINE_PREFIX = f"{keys.ROOT}/_quarantine"
BATCH_ROWS = 4096  # series rows per send_columns call
_READ_ERRORS = (McapError, ValueError, EOFError, struct.error)


class ConvertError(RuntimeError):
    """The MCAP file cannot be read (missing, not MCAP, or truncated beyond its first records)."""


@dataclass
class ConvertStats:
    """What a conversion read and wrote."""

    mcap_path: str
    rrd_path: str
    messages: int = 0  # MCAP messages read (all channels)
    logged: int = 0  # messages that produced Rerun rows
    unchanged_skipped: int = 0  # grids/circle sets identical to the previous one
    ignored: int = 0  # decodable but nothing to draw (clock, diagnostics, other robots, ...)
    quarantined: int = 0  # messages on the quarantine channel, skipped
    unknown_keys: int = 0  # topics with no registered message type
    decode_errors: int = 0
    robots: list[str] = field(default_factory=list)
    per_topic: dict[str, int] = field(default_factory=dict)
    first_log_time_ns: int | None = None  # earliest log time seen
    last_log_time_ns: int | None = None  # latest log time seen
    elapsed_s: float = 0.0  # wall time of the conversion

    @property
    def duration_s(self) -> float:
        """Span of the recording's log times, s."""
        if self.first_log_time_ns is None or self.last_log_time_ns is None:
            return 0.0
        return (self.last_log_time_ns - self.first_log_time_ns) / 1e9


def _robots_in(topics: Sequence[str]) -> list[str]:
    found: set[str] = set()
    for topic in topics:
        try:
            found.add(keys.parse(topic).robot)
        except keys.KeyExprError:
            continue
    return sorted(found)


def mcap_to_rrd(
    mcap_path: str | Path,
    rrd_path: str | Path | None = None,
    progress: bool = True,
    *,
    robot: str | None = None,
) -> ConvertStats:
    """Convert `mcap_path` to `rrd_path` (default: beside it, suffix `.rrd`); return the stats.

    `robot` limits the conversion to one robot id; by default every robot in the file is drawn
    under its own `/<robot>/...` entities, and the blueprint shows each in a tab.
    """
    src = Path(mcap_path)
    dst = Path(rrd_path) if rrd_path is not None else src.with_suffix(".rrd")
    if not src.is_file():
        raise ConvertError(f"{src}: no such MCAP file")
    stats = ConvertStats(mcap_path=str(src), rrd_path=str(dst))
    t0 = time.perf_counter()
    with src.open("rb") as fh:
        reader: McapReader | NonSeekingReader
        try:
            reader = make_reader(fh)
            summary = reader.get_summary()
        except _READ_ERRORS as exc:
            # No readable summary: a recorder killed mid-write. Read it front to back.
            fh.seek(0)
            reader = NonSeekingReader(fh)
            summary = None
            try:
                next(iter(reader.iter_messages(log_time_order=False)))
            except StopIteration:
                pass
            except _READ_ERRORS:
                raise ConvertError(f"{src}: not a readable MCAP file: {exc}") from None
            fh.seek(0)
            reader = NonSeekingReader(fh)
        total: int | None = None
        topics: list[str] = []
        if summary is not None:
            topics = [ch.topic for ch in summary.channels.values()]
            if summary.statistics is not None:
                total = summary.statistics.message_count
        robots = [robot] if robot is not None else _robots_in(topics)
        dst.parent.mkdir(parents=True, exist_ok=True)
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"{src.stem}")
        rec.set_sinks(rr.FileSink(dst))
        # The wall clock of the conversion means nothing to the viewer; sim_time and step do.
        rec.set_log_time_enabled(False)
        rec.set_log_tick_enabled(False)
        mappers: dict[str, RerunMapper] = {}
        body = stack_robot()

        def mapper_for(r: str) -> RerunMapper | None:
            if robot is not None and r != robot:
                return None
            m = mappers.get(r)
            if m is None:
                # The recording does not carry the robot's body: draw the stack's footprint.
                m = mappers[r] = RerunMapper(
                    rec,
                    r,
                    footprint_radius_m=body.footprint_radius_m,
                    sole_m=(body.envelope.sole_length_m, body.envelope.sole_width_m),
                    batch_rows=BATCH_ROWS,
                )
                if not robots:  # robots found while reading (no summary): lay out the first
                    robots.append(r)
                    rec.send_blueprint(blueprint(r))
            return m

        if robots:
            rec.send_blueprint(blueprint(robots[0]) if len(robots) == 1 else _tabs(robots))
        for r in list(robots):
            mapper_for(r)
        routes: dict[str, tuple[type[Message] | None, RerunMapper | None]] = {}
        bar = tqdm(total=total, unit="msg", desc=f"{src.name} -> {dst.name}", disable=not progress)
        try:
            # File order is the recorder's receive order (what the live bridge sees); sorting by
            # log time through mcap's heap would cost more than the whole mapping.
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                stats.messages += 1
                bar.update(1)
                t = message.log_time
                if stats.first_log_time_ns is None or t < stats.first_log_time_ns:
                    stats.first_log_time_ns = t
                if stats.last_log_time_ns is None or t > stats.last_log_time_ns:
                    stats.last_log_time_ns = t
                topic = channel.topic
                stats.per_topic[topic] = stats.per_topic.get(topic, 0) + 1
                if topic.startswith(QUARANTINE_PREFIX):
                    stats.quarantined += 1
                    continue
                route = routes.get(topic)
                if route is None:
                    route = routes[topic] = _route(topic, mapper_for)
                tp, m = route
                if tp is None:
                    stats.unknown_keys += 1
                    continue
                if m is None:
                    stats.ignored += 1
                    continue
                try:
                    msg = codec.from_json(tp, message.data, topic)
                except codec.ProtoDecodeError:
                    stats.decode_errors += 1
                    continue
                try:
                    done = m.log(topic, msg)
                except ValueError:  # a message that cannot be drawn (e.g. bad array shape)
                    stats.decode_errors += 1
                    continue
                stats.logged += int(done)
        except _READ_ERRORS as exc:
            # A recorder killed mid-write leaves a truncated tail; keep what was converted.
            bar.write(f"{src}: stopped at a damaged record after {stats.messages} messages: {exc}")
        finally:
            bar.close()
            for m in mappers.values():
                m.flush()
            rec.flush()
            rec.disconnect()
    stats.robots = sorted(mappers)
    stats.unchanged_skipped = sum(m.stats.unchanged_skipped for m in mappers.values())
    stats.ignored += sum(m.stats.ignored for m in mappers.values())
    stats.elapsed_s = time.perf_counter() - t0
    return stats


def _route(
    topic: str, mapper_for: Callable[[str], RerunMapper | None]
) -> tuple[type[Message] | None, RerunMapper | None]:
    """(message type or None if unknown, the mapper drawing it or None) for one topic."""
    try:
        tp = keys.type_for_key(topic)
        robot = keys.parse(topic).robot
    except keys.KeyExprError:
        return None, None
    m = mapper_for(robot)
    return tp, (m if m is not None and m.handles(topic) else None)


def _tabs(robots: Sequence[str]) -> rrb.Blueprint:
    tabs = [blueprint(r).root_container for r in robots]
    return rrb.Blueprint(rrb.Tabs(*tabs), collapse_panels=True)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m services.viz.convert", description=__doc__.split("\n")[0]
    )
    p.add_argument("mcap", help="footpath MCAP recording")
    p.add_argument("-o", "--output", help="output .rrd (default: beside the MCAP)")
    p.add_argument("--robot", help="convert only this robot id")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    try:
        stats = mcap_to_rrd(args.mcap, args.output, progress=not args.no_progress, robot=args.robot)
    except ConvertError as exc:
        print(f"convert: error: {exc}", file=sys.stderr)
        return 1
    share = f" ({100 * stats.elapsed_s / stats.duration_s:.1f}% of it)" if stats.duration_s else ""
    print(
        f"wrote {stats.rrd_path}: {stats.logged} of {stats.messages} messages drawn, "
        f"{stats.unchanged_skipped} unchanged grids skipped, {stats.decode_errors} undecodable, "
        f"{stats.quarantined} quarantined; recording {stats.duration_s:.1f} s, "
        f"converted in {stats.elapsed_s:.2f} s{share}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
