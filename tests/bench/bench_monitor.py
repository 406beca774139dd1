"""Collision monitor benchmark: time per check against the current scan (median, p99).

1. Scans from the real simulator (`sim.core.Simulator`, default `SimConfig`: 360 beams, 20 m,
   1 cm noise) at poses in the office and in the 1000-pole forest, and a synthetic 1000-beam
   scan of a cluttered room: per check, `services.monitor.core.check_command` alone on the
   scan's points, and the whole check as the node runs it (ranges to `base` points, then the
   check), for a straight, a curved and a backward-sideways command. The issue's bar is
   p99 <= 2 ms per check.
2. The approach action's time to collision against the method of Nav2's collision monitor
   (`nav2_collision_monitor`: the footprint simulated forward in fixed time steps, here every
   point against every step in one numpy array operation, 20 ms steps over 3 s), on the same
   scans: its cost, and how far its time to collision lies from the exact one (Nav2's is a
   multiple of its step).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from proto.robot import RobotSpec
from services.monitor.core import MonitorConfig, ScanPoints, check_command, ranges_to_points
from sim.core import SimConfig, Simulator
from sim.world import load_world
from tests.bench.harness import Report

POSES = {
    "office": [(2.0, 2.0, 1.57), (10.5, 7.0, 0.0), (17.5, 11.5, 3.0)],
    "forest": [(1.5, 1.5, 0.8), (11.0, 9.0, 0.0), (15.0, 15.0, 2.0)],
}
COMMANDS = {
    "straight 0.8 m/s": (0.8, 0.0, 0.0),
    "arc 0.5 m/s, 0.4 rad/s": (0.5, 0.0, 0.4),
    "back-side (-0.3, 0.2) m/s, -0.3 rad/s": (-0.3, 0.2, -0.3),
}
STOP_DISTANCE_M = 0.4  # a walking stop: one or two steps
CHECKS = 3000  # timed checks per row
SYNTHETIC_BEAMS = 1000
NAV2_STEP_S = 0.02
NAV2_HORIZON_S = 3.0
BAR_P99_S = 2e-3

SPEC = RobotSpec()
CFG = MonitorConfig()


def _timed(
    fn: Callable[[], object], n: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Wall and thread CPU time of each of n calls after a warm-up, s. The CPU time leaves out
    the slices the scheduler gives other processes mid-call on a shared machine."""
    for _ in range(20):
        fn()
    wall, cpu = np.empty(n), np.empty(n)
    for i in range(n):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        fn()
        wall[i] = time.perf_counter() - t0
        cpu[i] = time.thread_time() - c0
    return wall, cpu


def _us(samples: npt.NDArray[np.float64]) -> str:
    """`median / p99` in µs."""
    return f"{np.median(samples) * 1e6:.1f} / {np.percentile(samples, 99) * 1e6:.1f}"


def _whole(
    ranges: npt.NDArray[np.float32],
    angle_min_rad: float,
    increment_rad: float,
    range_min_m: float,
    range_max_m: float,
    vx: float,
    vy: float,
    wz: float,
) -> object:
    """One check as the node runs it per scan: ranges to `base` points, then the gate."""
    sp = ranges_to_points(
        ranges, angle_min_rad, increment_rad, range_min_m, range_max_m, SPEC.mounts.lidar
    )
    return check_command(sp.points, vx, vy, wz, STOP_DISTANCE_M, SPEC, CFG)


def _nav2_ttc(pts: npt.NDArray[np.float64], vx: float, vy: float, wz: float) -> float:
    """Nav2's approach: the first fixed time step at which a point lies inside the footprint
    (the pose integrated step by step, as its `projectState`); inf within the horizon."""
    n = round(NAV2_HORIZON_S / NAV2_STEP_S)
    x = y = th = 0.0
    xs, ys = np.empty(n), np.empty(n)
    for k in range(n):
        x += (vx * math.cos(th) - vy * math.sin(th)) * NAV2_STEP_S
        y += (vx * math.sin(th) + vy * math.cos(th)) * NAV2_STEP_S
        th += wz * NAV2_STEP_S
        xs[k], ys[k] = x, y
    d2 = (pts[None, :, 0] - xs[:, None]) ** 2 + (pts[None, :, 1] - ys[:, None]) ** 2
    hit = np.flatnonzero((d2 <= SPEC.footprint_radius_m**2).any(axis=1))
    return (hit[0] + 1) * NAV2_STEP_S if len(hit) else math.inf


def _scans() -> list[tuple[str, str, npt.NDArray[np.float32], float, float, float, float]]:
    """(world, pose, ranges, angle_min, increment, range_min, range_max) per scan."""
    c = SimConfig()
    out = []
    for name, poses in POSES.items():
        world = load_world(name)
        for pose in poses:
            sim = Simulator(world, c, start=pose)
            out.append(
                (
                    f"{name} ({world.obstacle_count} obstacles)",
                    f"({pose[0]:g}, {pose[1]:g})",
                    sim.scan(),
                    float(sim.scan_angles[0]),
                    2 * math.pi / c.lidar_beams,
                    c.lidar_range_min_m,
                    c.lidar_range_max_m,
                )
            )
    # A cluttered room seen by a 1000-beam scanner: walls 2-6 m away, boxes and legs nearer,
    # a few dropouts.
    rng = np.random.default_rng(7)
    a = np.linspace(-math.pi, math.pi, SYNTHETIC_BEAMS, endpoint=False)
    r = 4.0 + 1.5 * np.sin(2 * a) + 0.5 * np.cos(5 * a)
    near = rng.random(SYNTHETIC_BEAMS) < 0.3
    r[near] = rng.uniform(0.5, 2.0, int(near.sum()))
    r[rng.random(SYNTHETIC_BEAMS) < 0.02] = np.nan
    out.append(
        ("synthetic", f"{SYNTHETIC_BEAMS} beams", r.astype(np.float32), -math.pi,
         2 * math.pi / SYNTHETIC_BEAMS, 0.1, 20.0)
    )  # fmt: skip
    return out


def run(report: Report) -> None:
    scans = _scans()
    mount = SPEC.mounts.lidar
    rows = []
    nav2_rows = []
    worst_p99 = worst_cpu_p99 = 0.0
    all_whole: list[npt.NDArray[np.float64]] = []
    for world, pose, ranges, a0, inc, rmin, rmax in scans:
        sp: ScanPoints = ranges_to_points(ranges, a0, inc, rmin, rmax, mount)
        for label, (vx, vy, wz) in COMMANDS.items():
            res = check_command(sp.points, vx, vy, wz, STOP_DISTANCE_M, SPEC, CFG)
            alone, _ = _timed(
                functools.partial(check_command, sp.points, vx, vy, wz, STOP_DISTANCE_M, SPEC, CFG),
                CHECKS,
            )
            whole, whole_cpu = _timed(
                functools.partial(_whole, ranges, a0, inc, rmin, rmax, vx, vy, wz), CHECKS
            )
            worst_p99 = max(worst_p99, float(np.percentile(whole, 99)))
            worst_cpu_p99 = max(worst_cpu_p99, float(np.percentile(whole_cpu, 99)))
            all_whole.append(whole)
            ttc = res.time_to_collision_s
            rows.append(
                [
                    world,
                    pose,
                    f"{len(sp.points)} / {len(ranges)}",
                    label,
                    res.action,
                    f"{res.scale:.2f}",
                    f"{ttc:.3f}" if math.isfinite(ttc) else "never",
                    f"{res.clearance_m:.2f}",
                    _us(alone),
                    _us(whole),
                    f"{np.percentile(whole_cpu, 99) * 1e6:.1f}",
                ]
            )
            peer, _ = _timed(functools.partial(_nav2_ttc, sp.points, vx, vy, wz), 200)
            t_nav2 = _nav2_ttc(sp.points, vx, vy, wz)
            if math.isfinite(ttc) and ttc <= NAV2_HORIZON_S:
                err = f"{(t_nav2 - ttc) * 1e3:+.1f}" if math.isfinite(t_nav2) else "missed"
            else:
                far = "never" if not math.isfinite(ttc) else f"beyond {NAV2_HORIZON_S:g} s"
                err = f"both none ({far})" if not math.isfinite(t_nav2) else "spurious"
            nav2_rows.append(
                [
                    world,
                    pose,
                    label,
                    f"{ttc:.3f}" if math.isfinite(ttc) else "never",
                    f"{t_nav2:.3f}" if math.isfinite(t_nav2) else "none",
                    err,
                    _us(alone),
                    _us(peer),
                    f"{np.median(peer) / np.median(alone):.1f}×",
                ]
            )
    report.heading("Time per check against the current scan")
    report.note(
        f"Robot: Digit's footprint ({SPEC.footprint_radius_m} m) and limits; default "
        f"`MonitorConfig` (stop margin {CFG.stop_margin_m} m, slowdown margin "
        f"{CFG.slowdown_margin_m} m at {CFG.slowdown_factor}×, time before collision "
        f"{CFG.time_before_collision_s} s); the walker's stopping distance {STOP_DISTANCE_M} m. "
        f"Each row times {CHECKS} checks one by one after a warm-up (the numba kernel loaded "
        "from its cache); median / p99 in µs. *Check* is `check_command` on the scan's points; "
        "*whole* adds turning the ranges into `base` points (REP 117 filtering and the mount "
        "offset), as the node does per scan; its thread CPU time leaves out what other "
        "processes took of the core mid-call."
    )
    pooled = np.concatenate(all_whole)
    p99 = float(np.percentile(pooled, 99))
    over = float(np.mean(pooled > BAR_P99_S)) * 100
    report.note(
        f"Whole check over all {len(pooled)} timed checks: median "
        f"{np.median(pooled) * 1e6:.1f} µs, p99 {p99 * 1e6:.1f} µs (bar "
        f"{BAR_P99_S * 1e3:.0f} ms: {'within' if p99 <= BAR_P99_S else 'OVER'}); "
        f"{over:.2f} % of checks took longer than {BAR_P99_S * 1e3:.0f} ms. Worst row's p99: "
        f"{worst_p99 * 1e3:.3f} ms wall, {worst_cpu_p99 * 1e3:.3f} ms thread CPU (a wall p99 "
        "far above the CPU one is the scheduler giving the core to another process mid-call)."
    )
    report.table(
        [
            "scan",
            "pose",
            "points / beams",
            "command",
            "action",
            "scale",
            "time to collision s",
            "clearance m",
            "check µs (median / p99)",
            "whole µs (median / p99)",
            "whole CPU p99 µs",
        ],
        rows,
    )
    report.heading("Approach: exact time to collision vs Nav2's fixed-step forward simulation")
    report.note(
        f"The peer is Nav2's method (`nav2_collision_monitor`'s APPROACH: the pose stepped "
        f"forward every {NAV2_STEP_S * 1e3:.0f} ms up to {NAV2_HORIZON_S:g} s, the first step "
        "with a point inside the footprint), written in numpy over all points and steps at once; "
        "it gives the time only, not the zones. Error = Nav2's time minus the exact one, ms "
        "(late by up to a step, or a grazing contact missed between steps). Timing of ours: "
        "`check_command` (all three actions, exact time to collision over every point, no "
        "horizon); of the peer: its time to collision alone, 200 calls; median / p99 µs, "
        "ratio = peer ÷ ours, medians."
    )
    report.table(
        [
            "scan",
            "pose",
            "command",
            "ours s",
            "Nav2 method s",
            "error ms",
            "ours µs",
            "peer µs",
            "ratio",
        ],
        nav2_rows,
    )
