"""Simulator benchmark: simulated seconds per wall second on `forest`, and ray cost per scan.

1. Ray casting: one 360-beam 2D scan (and one 16 x 360 3D sweep) at several poses in the
   1000-pole forest and in the office, our `RayCaster` (a numba kernel running MuJoCo's own
   ray-geom tests on the obstacles along each beam's azimuth) against the peer: one plain
   full-range `mj_multiRay` call over the same model (the straightforward use, and the exact
   same ranges; the tests check equality, and this table does too).
2. The walker's cost per 10 ms physics step, in-process in the forest (1000 poles) at a
   constant command: the stepping walker (the biped model's update, posing the robot's nine
   MuJoCo bodies, `mj_kinematics` + `mj_collision`) against the cylinder (one `mj_step` with
   its servos), and the stepping walker's parts timed alone.
3. Throughput of the core, in-process, walking the forest trail with the goto walker: physics
   at 100 Hz, pose at 100 Hz, 2D lidar at 10 Hz, (a) bare core calls, (b) plus building and
   encoding the Odometry / LaserScan messages as the node does, for both walkers; the peer
   row is the same loop with single-call `mj_multiRay` ray casting.
4. The real process: `python -m sim --world forest --speed 1e6` on a router, publishing pose
   at 100 Hz and scans at 10 Hz over Zenoh, with the stepping walker and every sensor on
   (`cloud_enabled`, `depth_enabled`), and the cylinder likewise for comparison; simulated
   seconds per wall second are read off the Clock messages a subscriber receives. The issue's
   target is 50x real time.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np
import zenoh

from proto import codec, keys
from proto.arrays import Array
from proto.messages import Header, LaserScan, Odometry, Pose3D
from services.runtime.node import Node
from sim.core import RayCaster, SimConfig, Simulator, WalkerKind
from sim.walker import GotoTarget, GotoWalker
from sim.world import load_world
from tests import support
from tests.bench.harness import Report, Stats, ratio

TARGET_X = 50.0
TRAIL = [(7.0, 11.0), (15.0, 7.0), (21.0, 19.0), (13.0, 24.0), (28.5, 28.5)]
POSES = {
    "forest": [(1.5, 1.5, 0.8), (11.0, 9.0, 0.0), (15.0, 15.0, 2.0), (21.0, 19.0, -1.0)],
    "office": [(2.0, 2.0, 1.57), (10.5, 7.0, 0.0), (17.5, 11.5, 3.0)],
}


def _cast_stats(
    sim: Simulator, caster: RayCaster, cloud: bool, repeat: int
) -> tuple[Stats, Stats, bool]:
    """(ours, peer, same ranges) for one sensor of `sim` at its current pose, timed in
    alternation so that bursts of load from other processes hit both alike."""
    site = sim._cloud_site if cloud else sim._lidar_site
    origin = sim._sensor_origin(site)
    dirs = sim._world_dirs(sim._cloud_dirs_body if cloud else sim._scan_dirs_body)
    caster.cast(sim.data, origin, dirs)  # the kernel is compiled (or loaded) once
    ours: list[float] = []
    peer: list[float] = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        caster.cast(sim.data, origin, dirs)
        t1 = time.perf_counter()
        caster.cast(sim.data, origin, dirs, reference=True)
        t2 = time.perf_counter()
        ours.append(t1 - t0)
        peer.append(t2 - t1)
    (d1, g1), (d2, g2) = (
        caster.cast(sim.data, origin, dirs),
        caster.cast(sim.data, origin, dirs, reference=True),
    )
    same = np.array_equal(d1, d2) and np.array_equal(g1, g2)
    return Stats(tuple(ours)), Stats(tuple(peer)), same


def _ms(st: Stats) -> str:
    return f"{st.min * 1e3:.3f} / {st.median * 1e3:.3f}"


def _ray_costs(report: Report) -> None:
    rows = []
    for name, poses in POSES.items():
        world = load_world(name)
        for pose in poses:
            sim = Simulator(world, SimConfig(), start=pose)
            ours, peer, same = _cast_stats(sim, sim.scan_caster, False, 80)
            c_ours, c_peer, c_same = _cast_stats(sim, sim.cloud_caster, True, 12)
            rows.append(
                [
                    f"{name} ({world.obstacle_count} obstacles)",
                    f"({pose[0]:g}, {pose[1]:g})",
                    _ms(ours),
                    _ms(peer),
                    f"{peer.min / ours.min:.2f}× / {ratio(ours, peer)}",
                    "yes" if same and c_same else "NO",
                    _ms(c_ours),
                    _ms(c_peer),
                    f"{c_peer.min / c_ours.min:.2f}× / {ratio(c_ours, c_peer)}",
                ]
            )
    report.heading("Ray casting cost per scan (2D: 360 beams, 20 m; 3D: 16 x 360 beams, 20 m)")
    report.note(
        "Times are min / median ms over alternating runs; on a loaded machine the min is the "
        "closer estimate of the uncontended cost. Ratios: peer ÷ ours, by min / by median."
    )
    report.table(
        [
            "world",
            "sensor at",
            "2D ours ms",
            "2D peer: one mj_multiRay ms",
            "ratio",
            "same ranges",
            "3D ours ms",
            "3D peer ms",
            "ratio",
        ],
        rows,
    )


def _walker_cost(report: Report) -> None:
    world = load_world("forest")
    repeat, n = 7, 400  # batches of 4 simulated seconds
    rows = []
    kinds: tuple[WalkerKind, ...] = ("stepping", "cylinder")
    for kind in kinds:
        sim = Simulator(world, SimConfig(walker=kind), start=(11.0, 9.0, 0.0))
        sim.set_command(0.5, 0.0, 0.1)
        sim.advance(sim.step_ns * 100)
        per_step: list[float] = []
        model_s: list[float] = []
        pose_s: list[float] = []
        for _ in range(repeat):
            sim.set_command(0.5, 0.0, 0.1)
            t0 = time.perf_counter()
            for _ in range(n):
                sim.advance(sim.step_ns)
            per_step.append((time.perf_counter() - t0) / n)
            if sim.biped is not None:
                b = sim.biped
                t0 = time.perf_counter()
                for _ in range(n):
                    b.step((0.5, 0.0, 0.1))
                model_s.append((time.perf_counter() - t0) / n)
                t0 = time.perf_counter()
                for _ in range(n):
                    sim._pose_robot()
                pose_s.append((time.perf_counter() - t0) / n)
        st = Stats(tuple(per_step))
        parts = (
            f"model {Stats(tuple(model_s)).median * 1e6:.1f} µs, bodies + kinematics + "
            f"collisions {Stats(tuple(pose_s)).median * 1e6:.1f} µs"
            if model_s
            else "one mj_step (servos, contacts)"
        )
        rows.append(
            [
                kind,
                f"{st.min * 1e6:.1f} / {st.median * 1e6:.1f}",
                f"{st.median * 100 * 1e3:.2f}",
                parts,
            ]
        )
    report.heading("The walker's cost per 10 ms physics step, forest (1000 poles), in-process")
    report.note("min / median over 7 batches of 400 steps; no sensors in the loop.")
    report.table(
        ["walker", "µs per step (min / median)", "ms per simulated s", "stepping's parts (median)"],
        rows,
    )


def _core_loop(
    seconds: float, encode: bool, reference: bool, kind: WalkerKind = "stepping"
) -> tuple[float, float]:
    """Walk the forest trail for `seconds` of simulated time; returns (wall, CPU) seconds."""
    sim = Simulator(load_world("forest"), SimConfig(walker=kind), start=(1.5, 1.5, 0.9))
    walker = GotoWalker()
    targets = list(TRAIL)
    walker.start(GotoTarget("t0", *targets.pop(0), None, 0.3, 0.3))
    steps = round(seconds * 100)
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(steps):
        cmd = walker.update(sim.pose(), sim.time_ns)
        if cmd is None and targets:
            walker.start(GotoTarget(f"t{k}", *targets.pop(0), None, 0.3, 0.3))
            cmd = walker.update(sim.pose(), sim.time_ns)
        if cmd is not None:
            sim.set_command(*cmd)
        sim.advance(10_000_000)
        p = sim.pose()
        if encode:
            codec.encode(
                Odometry(
                    header=Header(stamp_ns=sim.time_ns),
                    x=p.x,
                    y=p.y,
                    yaw=p.yaw,
                    vx=p.vx,
                    vy=p.vy,
                    wz=p.wz,
                )
            )
        if k % 10 == 9:
            ranges = sim.scan_exact(reference=True).astype(np.float32) if reference else sim.scan()
            if encode:
                x, y, z, yaw = sim.lidar_pose()
                codec.encode(
                    LaserScan(
                        header=Header(stamp_ns=sim.time_ns, frame_id="lidar"),
                        sensor_pose=Pose3D(x=x, y=y, z=z, yaw=yaw),
                        angle_min_rad=-math.pi,
                        angle_increment_rad=2 * math.pi / 360,
                        range_min_m=0.1,
                        range_max_m=20.0,
                        ranges=Array.from_numpy(ranges, "<f4"),
                    )
                )
    return time.perf_counter() - t0, time.process_time() - c0


def _throughput(report: Report) -> None:
    sim_s = 30.0
    loops: tuple[tuple[str, bool, bool, WalkerKind], ...] = (
        ("stepping core: physics + pose 100 Hz + scan 10 Hz", False, False, "stepping"),
        ("stepping core + Odometry/LaserScan messages encoded", True, False, "stepping"),
        ("cylinder core + messages encoded", True, False, "cylinder"),
        ("peer: stepping, encoded, one mj_multiRay per scan", True, True, "stepping"),
    )
    walls: dict[str, list[float]] = {label: [] for label, *_ in loops}
    cpus: dict[str, list[float]] = {label: [] for label, *_ in loops}
    for _ in range(3):  # interleaved, so a burst of load on the shared machine hits all alike
        for label, encode, reference, walker in loops:
            wall, cpu = _core_loop(sim_s, encode, reference, walker)
            walls[label].append(wall)
            cpus[label].append(cpu)
    rows = []
    results: dict[str, Stats] = {}
    for label, *_ in loops:
        st = results[label] = Stats(tuple(walls[label]))
        cpu_st = Stats(tuple(cpus[label]))
        rows.append(
            [
                label,
                f"{sim_s / st.median:.1f}x",
                f"{sim_s / st.max:.1f}x - {sim_s / st.min:.1f}x",
                f"{sim_s / st.median / TARGET_X:.2f}",
                f"{sim_s / cpu_st.median:.1f}x",
            ]
        )
    report.heading(
        f"Simulated seconds per wall second, in-process, forest trail walk "
        f"({sim_s:g} s simulated, 3 interleaved runs)"
    )
    report.table(
        ["loop", "median", "range", "÷ 50x target", "sim s per CPU s (load-independent)"], rows
    )
    ours = results["stepping core + Odometry/LaserScan messages encoded"]
    peer = results["peer: stepping, encoded, one mj_multiRay per scan"]
    report.note(
        f"Compiled ray casting makes the whole encoded loop {ratio(ours, peer)} faster than "
        "single-call casting."
    )


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (all its threads), from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _process(report: Report) -> None:
    rows = [_process_row(walker) for walker in ("stepping", "cylinder")]
    report.heading(
        "The `python -m sim` process, forest, as fast as possible, over Zenoh, every sensor on"
    )
    report.note(
        "2D lidar 10 Hz, 3D lidar 5 Hz, depth camera 10 Hz, pose 100 Hz "
        "(`--set cloud_enabled=true --set depth_enabled=true`)."
    )
    report.table(
        [
            "walker",
            "start-up to first Clock",
            "sim s per wall s",
            "÷ 50x target",
            "poses received per sim s",
            "scans received per sim s",
            "sim s per CPU s of the process",
        ],
        rows,
    )


def _process_row(walker: str) -> list[str]:
    with support.router() as ep:
        rt = support.runtime_for(ep, robot="bench")
        clocks: list[tuple[float, int]] = []
        poses = [0]
        scans = [0]
        with Node("bench_probe", rt) as node:
            node.subscribe(
                keys.CLOCK,
                lambda m, k: clocks.append((time.monotonic(), m.header.stamp_ns)),
                mode="queue",
            )
            # Poses and scans are only counted, undecoded, from FIFO channels drained between
            # clocks: the probe shares the two cores with the simulator and the router, and a
            # Python callback per sample (a thread hop and the GIL each) would slow both.
            fifos = [
                node.session.declare_subscriber(k.key("bench"), zenoh.handlers.FifoChannel(1 << 22))
                for k in (keys.POSE, keys.SCAN)
            ]

            def drain() -> None:
                for fifo, count in zip(fifos, (poses, scans), strict=True):
                    count[0] += sum(1 for _ in iter(fifo.try_recv, None))

            t_start = time.monotonic()
            proc = support.python_process(
                [
                    "-m",
                    "sim",
                    "--connect",
                    ep,
                    "--robot",
                    "bench",
                    "--world",
                    "forest",
                    "--speed",
                    "1e6",
                    "--set",
                    "start=[11.0, 9.0, 0.0]",
                    "--set",
                    "cloud_enabled=true",
                    "--set",
                    "depth_enabled=true",
                    "--set",
                    f'walker="{walker}"',
                ]
            )
            try:
                node.spin(until=lambda: bool(clocks), timeout_s=30)
                startup = time.monotonic() - t_start
                window = 10.0
                drain()
                p0, s0, n0 = poses[0], scans[0], len(clocks)
                cpu0 = _cpu_s(proc.pid)
                t_end = time.monotonic() + window
                while time.monotonic() < t_end:
                    node.spin(timeout_s=0.05)
                    drain()
                cpu1 = _cpu_s(proc.pid)
                n1 = len(clocks)
                drain()
            finally:
                support.stop_process(proc)
        (w0, t0), (w1, t1) = clocks[n0 - 1], clocks[n1 - 1]
        factor = (t1 - t0) / 1e9 / (w1 - w0)
        sim_window = (t1 - t0) / 1e9
        per_cpu = sim_window / max(cpu1 - cpu0, 1e-9)
        return [
            walker,
            f"{startup:.2f} s",
            f"{factor:.1f}x",
            f"{factor / TARGET_X:.2f}",
            f"{(poses[0] - p0) / sim_window:.1f}",
            f"{(scans[0] - s0) / sim_window:.1f}",
            f"{per_cpu:.1f}x",
        ]


def run(report: Report) -> None:
    report.note(__doc__ or "")
    _ray_costs(report)
    _walker_cost(report)
    _throughput(report)
    _process(report)
