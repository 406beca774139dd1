"""Recorder benchmarks: sustained 1 KB throughput with zero loss, and 1 MB grid write rate.

Ours is the whole recorder: a real `python -m services.recorder` process on a real router, fed
by `services.recorder.loadgen` in a third process (1 KB laser scans, congestion control BLOCK),
each sample decoded strictly, re-encoded as JSON and written to a zstd MCAP. The peers write the
same JSON payloads, pre-encoded, in this process: the `mcap` package's own `Writer` (the
ceiling for any recorder that writes this file format in Python) and `foxglove-sdk`'s MCAP
writer (a Rust core behind `foxglove.open_mcap` + `Channel.log`; it sets log time only, not
publish time or sequence, so it cannot write the recorder's format itself). In-process, the
recorder's writer also runs with the plain library path (`patched_chunks=False`:
`Writer.add_message` and the library's chunks at zstd level 3) beside its patched chunk
writer, to show what the patch earns. All run in the same session, in turns.

Throughput = samples / (first sample received .. last sample written), from the recorder's
JSON summary and the file's log times; zero loss = every sent sample is in the file.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from mcap.writer import CompressionType, Writer

from proto import codec, keys
from proto.arrays import Array
from proto.messages import Diagnostics, Header, OccupancyGrid
from services.recorder import loadgen
from services.recorder.node import FileThread
from services.recorder.reader import iter_raw
from services.recorder.writer import RunWriter
from services.runtime.node import open_session
from tests import support
from tests.bench.harness import Report, Stats

N_SCANS = 150_000
OFFERED_HZ = 50_000
N_GRIDS = 40


def _raw_writer_rate(payloads: list[bytes], n: int, path: Path) -> float:
    """Messages per second the plain mcap Writer (zstd, default chunks) takes in."""
    m = len(payloads)
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
        ch = w.register_channel(topic="t", message_encoding="json", schema_id=sid)
        t0 = time.perf_counter()
        for i in range(n):
            w.add_message(ch, log_time=i, publish_time=i, data=payloads[i % m], sequence=i)
        w.finish()
        f.flush()
        os.fsync(f.fileno())  # as the recorder does when it closes a file
        dt = time.perf_counter() - t0
    return n / dt


def _foxglove_rate(payloads: list[bytes], n: int, path: Path) -> float:
    """Messages per second foxglove-sdk's MCAP writer (zstd, its defaults) takes in."""
    ctx = foxglove.Context()
    w = foxglove.open_mcap(
        path,
        allow_overwrite=True,
        context=ctx,
        writer_options=MCAPWriteOptions(compression=MCAPCompression.Zstd),
    )
    schema = foxglove.Schema(name="s", encoding="jsonschema", data=b"{}")
    ch = foxglove.Channel("t", schema=schema, message_encoding="json", context=ctx)
    m = len(payloads)
    t0 = time.perf_counter()
    for i in range(n):
        ch.log(payloads[i % m], log_time=i)
    w.close()
    with open(path, "rb") as f:
        os.fsync(f.fileno())
    return n / (time.perf_counter() - t0)


class _Watch:
    """The recorder's `messages` figure from its diagnostics."""

    def __init__(self, endpoint: str) -> None:
        self.session = open_session(support.runtime_for(endpoint))
        self.messages = -1.0
        self.sub = self.session.declare_subscriber(keys.diagnostics("recorder").key(), self._on)

    def _on(self, sample: Any) -> None:
        d = codec.decode_as(Diagnostics, sample.payload.to_bytes())
        self.messages = d.values.get("messages", -1.0)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def _recorder_run(
    endpoint: str, out: Path, profile: str, count: int, rate_hz: float, *settings: str
) -> dict:
    watch = _Watch(endpoint)
    try:
        return _recorder_run_watched(endpoint, out, profile, count, rate_hz, watch, settings)
    finally:
        watch.close()


def _recorder_run_watched(
    endpoint: str,
    out: Path,
    profile: str,
    count: int,
    rate_hz: float,
    watch: _Watch,
    settings: tuple[str, ...],
) -> dict:
    extra = [a for st in settings for a in ("--set", st)]
    rec = support.python_process(
        ["-m", "services.recorder", "--connect", endpoint, "--set", f'path="{out}"',
         "--set", 'summary="json"', "--set", "runtime.diagnostics_period_s=0.25",
         "--set", 'exclude=["footpath/*/recorder/diagnostics"]', *extra]
    )  # fmt: skip
    assert rec.stdout is not None
    first = rec.stdout.readline().decode()
    if not first.startswith("recorder: writing"):
        raise RuntimeError(f"recorder did not start: {first!r}")
    gen = support.python_process(
        ["-m", "services.recorder.loadgen", "--connect", endpoint, "--profile", profile,
         "--count", str(count), "--rate-hz", str(rate_hz)]
    )  # fmt: skip
    gen_out, _ = gen.communicate(timeout=300)
    if gen.returncode != 0:
        raise RuntimeError(f"loadgen failed: {gen_out.decode()[-500:]}")
    sent = json.loads(gen_out.decode().strip().splitlines()[-1])
    n_sent = sum(sent["sent"].values())
    # The recorder's diagnostics count what it has written (its own diagnostics are left out
    # of the file here, so the count is the load generator's samples only).
    try:
        support.wait_for(lambda: watch.messages >= n_sent, 300, "the recorder to write all")
    except AssertionError:
        support.stop_process(rec, timeout_s=30)
        tail = rec.stdout.read().decode(errors="replace")[-1500:]
        raise RuntimeError(
            f"{profile}: the recorder wrote {watch.messages:.0f} of {n_sent}; it said: {tail}"
        ) from None
    support.stop_process(rec, timeout_s=300)
    summary = json.loads(rec.stdout.read().decode().strip().splitlines()[-1])
    key = next(iter(sent["sent"]))
    times = [r.log_time_ns for r in iter_raw(out, [key])]
    span_s = (summary["last_written_ns"] - times[0]) / 1e9
    return {
        "sent": sent["sent"][key],
        "recorded": len(times),
        "lost": summary["lost"] + sent["sent"][key] - len(times),
        "max_backlog": summary["max_backlog"],
        "rate": len(times) / span_s,
        "cpu_us": summary["busy_cpu_s"] / max(1, len(times)) * 1e6,
        "send_rate": sent["sent"][key] / sent["seconds"],
        "mb": out.stat().st_size / 1e6,
    }


def _grid_like(i: int, side: int = 1000) -> np.ndarray:
    """Occupancy-like cells: free space, obstacle blobs, an unknown border."""
    rng = np.random.default_rng(i)
    g = np.zeros((side, side), np.int8)
    for _ in range(60):
        x, y = rng.integers(0, side - 40, 2)
        w, h = rng.integers(5, 40, 2)
        g[y : y + h, x : x + w] = 100
    g[:30, :] = -1
    g[:, :30] = -1
    return g


CPU: dict[int, list[float]] = {}  # id(fn) -> CPU seconds of each timed call


def _alternate(*fns: Callable[[], None], repeat: int) -> list[Stats]:
    """Time each of `fns` in turns (after one warm-up each), so load changes hit all alike.

    Wall times are returned; CPU times (this process, all threads) land in `CPU`.
    """
    for fn in fns:
        fn()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeat):
        for fn, out in zip(fns, times, strict=True):
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
            CPU.setdefault(id(fn), []).append(time.process_time() - c0)
    return [Stats(tuple(t)) for t in times]


def _cpu_us(fn: Callable[[], None], n: int) -> str:
    return f"{Stats(tuple(CPU[id(fn)])).median / n * 1e6:.2f}"


def run(report: Report) -> None:
    tmp = Path(tempfile.mkdtemp(prefix="bench_recorder_"))
    scans = [loadgen.scan_message(i, loadgen.STAMP0_NS + i) for i in range(1000)]
    scan_json = [codec.to_json(m) for m in scans]
    scan_packed = [codec.encode(m) for m in scans]
    report.note(
        f"1 KB messages: `LaserScan` with {loadgen.SCAN_BEAMS} float32 beams "
        f"({len(scan_packed[0])} B msgpack on the wire, {len(scan_json[0])} B JSON in "
        "the file). Processes: router, recorder, load generator, all on this machine. The raw "
        "Writer's rate is taken right before and after each recorder run (their mean is the "
        "row's peer), because the shared machine's load changes from minute to minute."
    )

    def raw_rate() -> tuple[float, float]:
        """The raw mcap Writer's and foxglove-sdk's rates, taken one after the other."""
        return (
            _raw_writer_rate(scan_json, 100_000, tmp / "raw_scan.mcap"),
            _foxglove_rate(scan_json, 50_000, tmp / "fox_scan.mcap"),
        )

    with support.router() as endpoint:
        raw0 = raw_rate()
        paced = _recorder_run(endpoint, tmp / "paced.mcap", "scan", N_SCANS, OFFERED_HZ)
        raw1 = raw_rate()
        # the headline row: the median (by rate) of three flat-out runs of the default recorder
        flats = [
            _recorder_run(endpoint, tmp / f"flat{k}.mcap", "scan", N_SCANS, 0) for k in range(3)
        ]
        flat = sorted(flats, key=lambda r: r["rate"])[1]
        raw2 = raw_rate()
        flat_loop = _recorder_run(
            endpoint, tmp / "flat_loop.mcap", "scan", N_SCANS, 0, "file_thread=false"
        )
        raw3 = raw_rate()
        grids_e2e = _recorder_run(endpoint, tmp / "grids.mcap", "grid", N_GRIDS, 0)

    def mean(a: tuple[float, float], b: tuple[float, float]) -> tuple[float, float]:
        return (a[0] + b[0]) / 2, (a[1] + b[1]) / 2

    report.heading("Sustained 1 KB throughput, zero loss (recorder process vs raw mcap Writer)")
    rows = []
    for name, r, (peer_rate, fox_rate) in (
        ("offered 50 000 msg/s", paced, mean(raw0, raw1)),
        ("offered flat out (median of 3 runs)", flat, mean(raw1, raw2)),
        ("offered flat out, file_thread=false", flat_loop, mean(raw2, raw3)),
    ):
        rows.append([
            name, f"{r['send_rate']:,.0f}", f"{r['sent']:,}", f"{r['recorded']:,}", r["lost"],
            f"{r['max_backlog']:,}", f"{r['rate']:,.0f}", f"{r['cpu_us']:.1f}",
            f"{1e6 / r['cpu_us']:,.0f}", f"{peer_rate:,.0f}", f"{r['rate'] / peer_rate:.2f}",
            f"{fox_rate:,.0f}", f"{r['rate'] / fox_rate:.2f}",
        ])  # fmt: skip
    report.table(
        ["run", "sent msg/s", "sent", "in file", "lost", "max backlog", "recorded msg/s",
         "recorder CPU µs/msg", "msg/s per CPU-s", "raw mcap Writer msg/s", "ours / raw",
         "foxglove-sdk msg/s", "ours / foxglove"],
        rows,
    )  # fmt: skip
    flat_raw = mean(raw1, raw2)[0]
    lossless = paced["lost"] == 0 and all(r["lost"] == 0 for r in flats)
    ok = lossless and flat["rate"] >= 50_000
    at_raw = lossless and flat["rate"] >= flat_raw
    all_rates = ", ".join(f"{r['rate']:,.0f}" for r in flats)
    report.note(
        f"Goal ≥ the raw mcap Writer's rate with no loss: **{'met' if at_raw else 'NOT met'}** "
        f"({flat['rate'] / flat_raw:.2f}× its {flat_raw:,.0f} msg/s). "
        f"Goal ≥ 50 000 msg/s recorded with no loss: **{'met' if ok else 'NOT met'}** in this run "
        f"(flat out, median of three runs: {flat['rate']:,.0f} msg/s; the runs: {all_rates} "
        f"msg/s; lost: {sum(r['lost'] for r in flats)}). `max backlog` = most "
        "samples queued in the recorder at once: small when the recorder keeps up with the "
        "offered rate, about the whole run when it does not. `recorder CPU µs/msg` is the CPU "
        "time of all the recorder's threads from its first sample to its exit, per message: "
        "unlike wall-clock rates it does not depend on what else the shared machine runs, and "
        "`msg/s per CPU-s` is the rate one free core would give."
    )

    # The recorder's per-sample work without Zenoh: msgpack in -> strict decode -> JSON -> MCAP.
    n_small = 100_000
    counter = iter(range(10**9))

    def ours_small() -> None:
        w = RunWriter(tmp / f"small_{next(counter)}.mcap")
        for i in range(n_small):
            w.write(keys.SCAN.key(), scan_packed[i % 1000], 1 + i)
        w.close()

    def peer_small() -> None:
        _raw_writer_rate(scan_json, n_small, tmp / "raw_small.mcap")

    def plain_small() -> None:
        w = RunWriter(tmp / f"small_{next(counter)}.mcap", patched_chunks=False)
        for i in range(n_small):
            w.write(keys.SCAN.key(), scan_packed[i % 1000], 1 + i)
        w.close()

    def fox_small() -> None:
        _foxglove_rate(scan_json, n_small, tmp / "fox_small.mcap")

    def ours_threaded() -> None:
        w = RunWriter(tmp / f"small_{next(counter)}.mcap")
        files = FileThread(w)
        for i in range(n_small):
            files.put(w.prepare(keys.SCAN.key(), scan_packed[i % 1000], 1 + i))
        files.finish()
        w.close()

    s_ours, s_thr, s_plain, s_peer, s_fox = _alternate(
        ours_small, ours_threaded, plain_small, peer_small, fox_small, repeat=3
    )
    report.heading("1 KB messages in-process: the recorder's writer vs the raw mcap Writer")

    def small_row(label: str, st: Stats, fn: Callable[[], None]) -> list[str]:
        return [label, f"{n_small / st.median:,.0f}", f"{st.median / n_small * 1e6:.2f}",
                _cpu_us(fn, n_small), f"{s_peer.median / st.median:.2f}×"]  # fmt: skip

    report.table(
        ["path", "msg/s", "µs per message", "CPU µs per message", "ours vs raw (wall)"],
        [
            small_row("ours: RunWriter.write (decode + JSON + MCAP + fsync), one thread",
                      s_ours, ours_small),
            small_row("ours: prepare on this thread, append on a FileThread", s_thr,
                      ours_threaded),
            small_row("ours with the plain library writer (patched_chunks=false), one thread",
                      s_plain, plain_small),
            small_row("raw mcap Writer, JSON pre-encoded (+ fsync)", s_peer, peer_small),
            small_row("foxglove-sdk MCAP writer, JSON pre-encoded (zstd, + fsync)", s_fox,
                      fox_small),
        ],
    )  # fmt: skip
    report.note(
        "What the patched chunk writer earns (same recorder work, only the MCAP side differs): "
        f"{s_plain.median / s_ours.median:.2f}× the plain library writer's speed, one thread."
    )

    # 1 MB grids: our writer path in-process, beside the raw Writer taking the same grids
    # pre-encoded as JSON.
    grid_msgs = [
        OccupancyGrid(
            header=Header(stamp_ns=1 + i, seq=i),
            data=Array.from_numpy(_grid_like(i)),
        )
        for i in range(8)
    ]
    packed = [codec.encode(g) for g in grid_msgs]
    as_json = [codec.to_json(g) for g in grid_msgs]
    mb = len(packed[0]) / 1e6

    def ours() -> None:
        w = RunWriter(tmp / f"grid_{next(counter)}.mcap")
        for i in range(N_GRIDS):
            w.write(keys.GRID.key(), packed[i % len(packed)], 1 + i)
        w.close()

    def peer() -> None:
        _raw_writer_rate(as_json, N_GRIDS, tmp / "raw_grid.mcap")

    def plain() -> None:
        w = RunWriter(tmp / f"grid_{next(counter)}.mcap", patched_chunks=False)
        for i in range(N_GRIDS):
            w.write(keys.GRID.key(), packed[i % len(packed)], 1 + i)
        w.close()

    def fox() -> None:
        _foxglove_rate(as_json, N_GRIDS, tmp / "fox_grid.mcap")

    g_ours, g_plain, g_peer, g_fox = _alternate(ours, plain, peer, fox, repeat=5)
    report.heading("1 MB occupancy grids: MCAP write rate")
    per = N_GRIDS
    report.table(
        ["path", "grids/s", "MB/s (msgpack in)", "ms per grid", "CPU ms per grid",
         "ours vs raw (wall)"],
        [
            ["ours: RunWriter.write (decode + JSON + MCAP + fsync)", f"{per / g_ours.median:.0f}",
             f"{per * mb / g_ours.median:.0f}", f"{g_ours.median / per * 1e3:.2f}",
             f"{float(_cpu_us(ours, per)) / 1e3:.2f}", f"{g_peer.median / g_ours.median:.2f}×"],
            ["ours, plain library writer (patched_chunks=false)", f"{per / g_plain.median:.0f}",
             f"{per * mb / g_plain.median:.0f}", f"{g_plain.median / per * 1e3:.2f}",
             f"{float(_cpu_us(plain, per)) / 1e3:.2f}", f"{g_peer.median / g_plain.median:.2f}×"],
            ["raw mcap Writer, JSON pre-encoded (+ fsync)", f"{per / g_peer.median:.0f}",
             f"{per * mb / g_peer.median:.0f}", f"{g_peer.median / per * 1e3:.2f}",
             f"{float(_cpu_us(peer, per)) / 1e3:.2f}", "1.00×"],
            ["foxglove-sdk MCAP writer, JSON pre-encoded (zstd, + fsync)",
             f"{per / g_fox.median:.0f}", f"{per * mb / g_fox.median:.0f}",
             f"{g_fox.median / per * 1e3:.2f}", f"{float(_cpu_us(fox, per)) / 1e3:.2f}",
             f"{g_peer.median / g_fox.median:.2f}×"],
            ["ours end to end: recorder process, loadgen flat out",
             f"{grids_e2e['rate']:.0f}", f"{grids_e2e['rate'] * mb:.0f}",
             f"{1e3 / grids_e2e['rate']:.2f}", f"{grids_e2e['cpu_us'] / 1e3:.2f}",
             f"lost {grids_e2e['lost']}"],
        ],
    )  # fmt: skip
    report.note(
        f"Grids are {mb:.2f} MB int8 (1000×1000, occupancy-like); {N_GRIDS} per timed run; "
        "in-process rows are medians of runs taken in turns. The JSON form is base64 "
        "(1.33× the bytes), which is most of the difference to the raw Writer."
    )
    shutil.rmtree(tmp, ignore_errors=True)
