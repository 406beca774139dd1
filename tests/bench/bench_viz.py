"""Benchmarks of the Rerun bridge (issue 8's bar).

1. MCAP -> .rrd conversion time as a share of the mission's duration (bar: < 10%), side by side
   with Rerun's own `rerun mcap convert` on the same file (which stores the JSON messages as raw
   blobs and draws nothing: a floor for reading the file, not a like-for-like mapping).
2. The live bridge as a real process behind a real router, fed a 1000x1000 grid at 2 Hz (every
   frame different) plus pose at 100 Hz: what it received, drew and dropped, and its CPU share.
3. Per-message cost of the mapping against the bare Rerun calls it makes (same stream, same sink).
"""

from __future__ import annotations

import os
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr

from proto import keys
from proto.arrays import Array
from proto.messages import Diagnostics, Header, OccupancyGrid, Odometry, Pose2D
from services.runtime.node import Node
from services.viz import mapping
from services.viz.convert import ConvertStats, mcap_to_rrd
from services.viz.synthetic import MissionSpec, write_mission
from tests import support
from tests.bench.harness import Report, measure, ratio
from tests.unit.test_viz_mapping import read_rrd

RERUN = Path(support.ROOT) / ".venv" / "bin" / "rerun"
TICKS_PER_S = os.sysconf("SC_CLK_TCK")


def _conversion(report: Report, work: Path) -> None:
    report.heading("MCAP -> .rrd conversion (bar: < 10% of the mission's duration)")
    rows = []
    for spec in (
        MissionSpec(duration_s=60.0, grid_cells=600, grid_hz=2.0),
        MissionSpec(duration_s=30.0, grid_cells=1000, grid_hz=2.0),
    ):
        src = work / f"mission_{spec.grid_cells}.mcap"
        mission = write_mission(src, spec)
        out = work / f"mission_{spec.grid_cells}.rrd"

        def ours(src: Path = src, out: Path = out) -> None:
            mcap_to_rrd(src, out, progress=False)

        def peer(src: Path = src) -> None:
            subprocess.run(
                [str(RERUN), "mcap", "convert", str(src), "-o", str(work / "peer.rrd")],
                check=True,
                capture_output=True,
            )

        t_ours = measure(ours, repeat=3, warmup=0)
        t_peer = measure(peer, repeat=3, warmup=1)
        n = sum(mission.expected.values())
        rows.append(
            [
                f"{spec.duration_s:.0f} s, grid {spec.grid_cells}² at {spec.grid_hz:g} Hz, "
                f"pose {spec.pose_hz:g} Hz, scan {spec.scan_hz:g} Hz ({n} msgs, "
                f"{src.stat().st_size / 1e6:.1f} MB)",
                t_ours.ms(),
                f"{100 * t_ours.median / spec.duration_s:.1f}%",
                f"{out.stat().st_size / 1e6:.1f} MB",
                t_peer.ms(),
                ratio(t_ours, t_peer),
            ]
        )
    report.table(
        [
            "synthetic mission (recorder layout)",
            "ours ms",
            "share of duration",
            ".rrd size",
            "`rerun mcap convert` ms (raw blobs, no mapping)",
            "ours vs peer",
        ],
        rows,
    )
    report.note(
        "The mission is `services.viz.synthetic` (every grid differs, so none is skipped as "
        "unchanged). The peer runs as a subprocess (its ~0.05 s start-up included) and only "
        "copies messages as blobs; a ratio below 1 means ours is slower than that floor."
    )
    _recorded(report, work)


def _sim_span_s(path: Path) -> float:
    """Span of the pose stamps (simulated time) in a footpath MCAP, s."""
    from mcap.reader import make_reader

    from proto import codec

    stamps: list[int] = []
    with path.open("rb") as fh:
        reader = make_reader(fh)
        topic = keys.POSE.key()
        for _s, _c, m in reader.iter_messages(topics=[topic], log_time_order=False):
            stamps.append(codec.from_json(Odometry, m.data, topic).header.stamp_ns)
    return (max(stamps) - min(stamps)) / 1e9 if stamps else 0.0


def _recorded(report: Report, work: Path) -> None:
    """$FOOTPATH_BENCH_MCAP, else the newest recording under runs/ (from a mission), if any."""
    chosen = os.environ.get("FOOTPATH_BENCH_MCAP")
    found = (
        [Path(chosen)]
        if chosen
        else sorted(
            (p for p in (support.ROOT / "runs").glob("**/*.mcap") if p.stat().st_size > 0),
            key=lambda p: p.stat().st_mtime,
        )
    )
    if not found:
        report.note("No recorded mission under `runs/` in this run; only synthetic ones measured.")
        return
    src = found[-1]
    box: list[ConvertStats] = []

    def ours() -> None:
        box.append(mcap_to_rrd(src, work / "recorded.rrd", progress=False))

    t = measure(ours, repeat=1, warmup=0, max_seconds=120)
    stats = box[-1]
    wall_span = stats.duration_s
    sim_span = _sim_span_s(src)
    report.table(
        [
            "recorded mission",
            "messages",
            "ours s",
            "share of simulated duration",
            "share of recording's wall span",
        ],
        [
            [
                f"`{src.name}` ({src.stat().st_size / 1e6:.0f} MB, "
                f"{sim_span:.0f} s simulated in {wall_span:.0f} s wall)",
                stats.messages,
                f"{t.median:.1f}",
                f"{100 * t.median / sim_span:.1f}%" if sim_span else "n/a",
                f"{100 * t.median / wall_span:.1f}%" if wall_span else "n/a",
            ]
        ],
    )
    report.note(
        "A lockstep mission runs faster than real time, so its recording spans less wall time "
        "than the mission it holds; at real time the two shares coincide."
    )


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS_PER_S  # utime + stime


def _live(report: Report, work: Path, seconds: float = 10.0) -> None:
    report.heading("Live bridge: 1000×1000 grid at 2 Hz + pose at 100 Hz (real processes)")
    out = work / "live.rrd"
    with support.router() as endpoint:
        rt = support.runtime_for(endpoint)
        proc = support.python_process(
            [
                "-m",
                "services.viz",
                "--connect",
                endpoint,
                "--set",
                f'rrd_path="{out}"',
                "--set",
                "runtime.diagnostics_period_s=0.5",
            ]
        )
        diags: list[Diagnostics] = []
        try:
            with Node("bench", rt) as node:
                node.subscribe(keys.diagnostics("viz"), lambda m, k: diags.append(m), mode="queue")
                poses = node.publisher(keys.POSE)
                grids = node.publisher(keys.GRID)
                pose_key, grid_key = keys.POSE.key(rt.robot), keys.GRID.key(rt.robot)

                def received(key: str) -> int:
                    return diags[-1].received.get(key, 0) if diags else 0

                deadline = time.monotonic() + 30
                while received(pose_key) == 0:  # until the bridge's subscriptions match
                    if time.monotonic() > deadline:
                        raise RuntimeError("the viz bridge never received a pose")
                    poses.put(Odometry(header=Header(stamp_ns=1), x=0.0, y=0.0, yaw=0.0))
                    node.spin_once(0.05)
                base = np.zeros((1000, 1000), np.int8)
                base[::10, :] = 100
                warm_pose, warm_grid = received(pose_key), received(grid_key)
                cpu0, wall0 = _cpu_s(proc.pid), time.monotonic()
                sent_pose = sent_grid = 0
                t0 = time.perf_counter()
                n_pose = int(seconds * 100)
                for i in range(n_pose):
                    target = t0 + i * 0.01
                    while (now := time.perf_counter()) < target:
                        node.spin_once(min(0.005, target - now))
                    stamp = 10_000_000_000 + i * 10_000_000
                    poses.put(
                        Odometry(header=Header(stamp_ns=stamp), x=0.005 * i, y=1.0, yaw=0.0, vx=0.5)
                    )
                    sent_pose += 1
                    if i % 50 == 0:  # 2 Hz, every frame different
                        g = base.copy()
                        g[i // 50, :] = 100
                        grids.put(
                            OccupancyGrid(
                                header=Header(stamp_ns=stamp),
                                resolution_m=0.03,
                                origin=Pose2D(),
                                data=Array.from_numpy(g, dtype="|i1"),
                            )
                        )
                        sent_grid += 1
                pub_wall = time.perf_counter() - t0
                node.spin(
                    until=lambda: (
                        received(pose_key) - warm_pose >= sent_pose
                        and received(grid_key) - warm_grid >= sent_grid
                    ),
                    timeout_s=10,
                )
                cpu1, wall1 = _cpu_s(proc.pid), time.monotonic()
                last = diags[-1]
        finally:
            code = support.stop_process(proc, timeout_s=20)
    got = read_rrd(out)
    p = mapping.EntityPaths(keys.DEFAULT_ROBOT)
    pose_rows = got[p.pose]["Points2D:positions"] - warm_pose  # warm-up poses were drawn too
    grid_rows = got[p.occupancy]["Image:buffer"]
    report.table(
        ["figure", "value"],
        [
            ["publishing window (wall)", f"{pub_wall:.2f} s for {seconds:.0f} s of traffic"],
            [
                "poses sent / received / drawn",
                f"{sent_pose} / {received_n(last, pose_key) - warm_pose} / {pose_rows}",
            ],
            [
                "grids sent / received / drawn",
                f"{sent_grid} / {received_n(last, grid_key) - warm_grid} / {grid_rows}",
            ],
            ["dropped in the rings (all keys)", str(sum(last.dropped.values()))],
            [
                "viz CPU over the window",
                f"{100 * (cpu1 - cpu0) / (wall1 - wall0):.0f}% of one core",
            ],
            ["viz exit code", str(code)],
            [".rrd written", f"{out.stat().st_size / 1e6:.1f} MB"],
        ],
    )
    report.note(
        "Keeping up means every pose and every (distinct) grid that arrived was drawn, with "
        "nothing overwritten in the bridge's rings; CPU is the bridge process's user+system "
        "time over the window, on this shared 2-core machine."
    )


def received_n(d: Diagnostics, key: str) -> int:
    return d.received.get(key, 0)


def _per_message(report: Report, work: Path) -> None:
    report.heading("Per-message logging cost: mapping vs the bare Rerun call (file sink)")
    rec = rr.RecordingStream("footpath_bench")
    rec.set_sinks(rr.FileSink(work / "per_message.rrd"))
    m = mapping.RerunMapper(rec, keys.DEFAULT_ROBOT)
    rng = np.random.default_rng(1)
    grids = [rng.choice(np.array([-1, 0, 100], np.int8), size=(1000, 1000)) for _ in range(4)]
    msgs = [OccupancyGrid(resolution_m=0.03, data=Array.from_numpy(g, dtype="|i1")) for g in grids]
    k = [0]

    def ours_grid() -> None:
        k[0] += 1
        m.log(keys.GRID.key(), msgs[k[0] % 4])

    def bare_grid() -> None:
        k[0] += 1
        rec.log("/bare/grid", rr.Image(grids[k[0] % 4].view(np.uint8)))

    pose = Odometry(header=Header(stamp_ns=1), x=1.0, y=2.0, yaw=0.3, vx=0.5)

    def ours_pose() -> None:
        for _ in range(100):
            m.log(keys.POSE.key(), pose)

    def bare_pose() -> None:
        for _ in range(100):
            rec.log("/bare/pose", rr.Points2D([[1.0, -2.0]]))

    tg, bg = measure(ours_grid, repeat=9), measure(bare_grid, repeat=9)
    tp, bp = measure(ours_pose, repeat=7), measure(bare_pose, repeat=7)
    rec.flush()
    rec.disconnect()
    report.table(
        ["message", "ours ms", "bare Rerun call ms", "ratio", "what ours logs"],
        [
            [
                "1000×1000 occupancy grid",
                tg.ms(),
                bg.ms(),
                ratio(tg, bg),
                "flip + grey LUT + Image + Transform3D (bare: Image of the raw bytes)",
            ],
            [
                "100 poses",
                tp.ms(),
                bp.ms(),
                ratio(tp, bp),
                "pose points+arrow, footprint, trajectory, 3 velocity scalars (bare: 1 point)",
            ],
        ],
    )


def run(report: Report) -> None:
    with tempfile.TemporaryDirectory(prefix="bench_viz_") as d:
        work = Path(d)
        _conversion(report, work)
        _live(report, work)
        _per_message(report, work)
