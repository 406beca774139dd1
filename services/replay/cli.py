"""`footpath replay RUN.mcap` and `footpath info RUN.mcap`.

    footpath replay RUN.mcap [--speed 1|2.5|max] [--loop] [--start S] [--end S]
                             [--include KEYEXPR ...] [--exclude KEYEXPR ...] [--robot NAME]
                             [--connect ENDPOINT] [--rrd OUT.rrd]
    footpath replay --verify SERVICE RUN.mcap [--launch FILE] [--timeout S] [--steps N]
    footpath info RUN.mcap [--json]

`replay` republishes the recording with its original spacing (or converts it to a Rerun `.rrd`
with `--rrd`, publishing nothing) and exits 0 at the end, or on Ctrl-C. A file cut off by a
crash is replayed up to its last complete chunk, with a note that it was truncated. `info`
prints channels, types, counts, rates, duration and quarantined samples.

`replay --verify SERVICE` runs SERVICE afresh on the inputs a lockstep recording holds, step by
step, and compares each output with the recorded one (`services.replay.verify`): it exits 0
when all match, 1 naming the first that differs (key, stamp, step, field), 2 when it cannot
verify (no `launch.json` beside the file, not a lockstep run, the service did not answer).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from types import FrameType
from typing import Any

from tqdm import tqdm

from proto import graph, keys
from services.recorder.reader import RecordingInfo, TruncatedRecording, read_info
from services.replay.player import Player, ReplayOptions
from services.replay.verify import VerifyError, VerifyOptions, summarize_notes, verify
from services.runtime.config import RuntimeConfig
from services.runtime.node import open_session


def _speed(text: str) -> float | None:
    if text == "max":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"speed must be a number or 'max', got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"speed must be positive, got {text!r}")
    return value


def _check_file(path: str) -> Path:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such recording")
    return p


def run_verify(args: argparse.Namespace) -> int:
    path = _check_file(args.file)
    if args.rrd:
        raise ValueError("--verify and --rrd do not go together")
    opts = VerifyOptions(timeout_s=args.timeout, max_steps=args.steps)
    bar = tqdm(
        unit="step",
        desc=f"verify {args.verify}",
        disable=True if args.no_progress else None,  # None: only on a terminal
        file=sys.stderr,
    )
    try:
        result = verify(
            args.verify,
            path,
            Path(args.launch) if args.launch else None,
            opts,
            on_step=lambda step: bar.update(),
        )
    except VerifyError as exc:
        bar.close()
        print(f"footpath replay --verify: error: {exc}", file=sys.stderr)
        return 2
    bar.close()
    for note in summarize_notes(result.notes):
        print(f"replay --verify {args.verify}: note: {note}", file=sys.stderr)
    if result.difference is not None:
        print(f"replay --verify {args.verify}: FAILED at {result.difference}")
        print(
            f"replay --verify {args.verify}: {result.outputs} outputs matched before it "
            f"({result.steps} steps); the service's log: {result.log_path}"
        )
        return 1
    per_key = ", ".join(f"{keys.parse(k).name} {n}" for k, n in sorted(result.per_key.items()))
    print(
        f"replay --verify {args.verify}: {result.steps} steps, {result.outputs} outputs "
        f"bit-exact ({per_key}) in {result.wall_s:.1f} s"
    )
    return 0


def run_replay(args: argparse.Namespace) -> int:
    if args.verify:
        return run_verify(args)
    path = _check_file(args.file)
    if args.rrd:
        from services.viz.convert import mcap_to_rrd  # noqa: PLC0415 (viz loads only when asked)

        mcap_to_rrd(path, args.rrd, progress=not args.no_progress)
        print(f"replay: wrote {args.rrd}")
        return 0
    opts = ReplayOptions(
        speed=args.speed,
        loop=args.loop,
        start_s=args.start,
        end_s=args.end,
        include=tuple(args.include or ()),
        exclude=tuple(args.exclude or ()),
        robot=args.robot,
        wait_match_s=args.wait,
    )
    connect = tuple(args.connect) if args.connect else RuntimeConfig().connect
    rt = RuntimeConfig(connect=connect)
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    session = open_session(rt)
    try:
        player = Player(session, path, opts)
        bar = tqdm(
            total=player.selected_messages * (1 if not opts.loop else 0) or None,
            unit="msg",
            desc=path.name,
            disable=True if args.no_progress else None,  # None: only on a terminal
            file=sys.stderr,
        )

        def truncated(t: TruncatedRecording) -> None:
            tqdm.write(f"replay: warning: {t}", file=sys.stderr)

        t0 = time.monotonic()
        stats = player.run(stop, on_message=lambda rec: bar.update(), on_truncated=truncated)
        bar.close()
        player.close()
    finally:
        session.close()
        for s, h in old.items():
            signal.signal(s, h)
    wall = time.monotonic() - t0
    late = f", worst lateness {stats.late_max_s * 1e3:.2f} ms" if opts.speed is not None else ""
    print(
        f"replay: published {stats.published} messages on {len(stats.per_key)} keys "
        f"in {wall:.2f} s ({stats.passes} pass{'es' if stats.passes != 1 else ''}){late}"
        + (" [file truncated]" if stats.truncated else "")
    )
    return 0


def _fmt_time(ns: int) -> str:
    if ns == 0:
        return "-"
    return time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(ns / 1e9)) + f".{ns % 10**9 // 10**6:03d}"


def format_info(info: RecordingInfo) -> str:
    state = "complete" if info.complete else f"TRUNCATED: {info.truncated}"
    lines = [
        f"file:        {info.path} ({info.size_bytes / 1e6:.2f} MB, {info.chunks} chunks, {state})",
        f"duration:    {info.duration_s:.3f} s ({_fmt_time(info.first_log_ns)} to "
        f"{_fmt_time(info.last_log_ns)} UTC)",
        f"messages:    {info.messages} on {len(info.channels)} channels, "
        f"{len(info.quarantined)} quarantined",
        "integrity:   " + ("; ".join(info.crc_problems) if info.crc_problems else "CRCs check out"),
        "channels:",
    ]
    w = max([len(c.topic) for c in info.channels] + [5])
    lines.append(f"  {'topic':<{w}}  {'type':<18} {'count':>9} {'rate Hz':>10} {'MB':>9}")
    for c in info.channels:
        lines.append(
            f"  {c.topic:<{w}}  {c.type_name:<18} {c.messages:>9} {c.rate_hz:>10.2f} "
            f"{c.bytes / 1e6:>9.3f}"
        )
    if info.quarantined:
        lines.append("quarantined samples (key, reason, count):")
        for (key, reason), n in Counter((q.key, q.reason) for q in info.quarantined).most_common():
            lines.append(f"  {key}  {reason}  x{n}")
    return "\n".join(lines)


def run_info(args: argparse.Namespace) -> int:
    info = read_info(_check_file(args.file))
    print(json.dumps(info.to_dict(), indent=2) if args.json else format_info(info))
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("replay", help="republish a recording onto the bus, or convert it to .rrd")
    p.add_argument("file", help="MCAP recording")
    p.add_argument(
        "--speed", type=_speed, default=1.0, help="playback speed factor, or 'max' (default 1)"
    )
    p.add_argument("--loop", action="store_true", help="start over at the end until Ctrl-C")
    p.add_argument("--start", type=float, default=0.0, metavar="S", help="skip the first S seconds")
    p.add_argument("--end", type=float, default=None, metavar="S", help="stop S seconds in")
    p.add_argument("--include", action="append", metavar="KEYEXPR", help="only these keys")
    p.add_argument("--exclude", action="append", metavar="KEYEXPR", help="not these keys")
    p.add_argument("--robot", default=None, help="republish under this robot id")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT")
    p.add_argument(
        "--wait", type=float, default=1.0, metavar="S",
        help="wait up to S seconds for a subscriber before sending (default 1)",
    )  # fmt: skip
    p.add_argument("--rrd", metavar="OUT.rrd", help="convert to a Rerun recording instead")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    v = p.add_argument_group("verification (a lockstep recording)")
    v.add_argument(
        "--verify", metavar="SERVICE", choices=graph.lockstep_participants(),
        help="run SERVICE afresh on its recorded inputs and compare its outputs to the bit",
    )  # fmt: skip
    v.add_argument(
        "--launch", metavar="FILE",
        help="the run's launch record (default: launch.json beside the recording)",
    )  # fmt: skip
    v.add_argument(
        "--timeout", type=float, default=30.0, metavar="S",
        help="wall seconds the service may take to answer one step (default 30)",
    )  # fmt: skip
    v.add_argument(
        "--steps", type=int, default=None, metavar="N", help="verify only the first N steps"
    )
    p.set_defaults(run=run_replay)

    q = sub.add_parser("info", help="channels, counts, rates and quarantine of a recording")
    q.add_argument("file", help="MCAP recording")
    q.add_argument("--json", action="store_true", help="print one JSON object")
    q.set_defaults(run=run_info)
