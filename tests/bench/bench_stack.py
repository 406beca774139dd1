"""Mission suite: the whole stack in lockstep over several worlds, goals and planners.

For every mission: success, contacts, the walked trajectory's least clearance, walked length
÷ the A* optimum on the known map (8-connected, weight 0, so a lower bound up to grid
discretisation), and the real-time factor (simulated ÷ wall seconds). While each mission runs,
the resident memory and CPU time of every process of the stack are sampled once a second
(VmRSS and utime + stime from /proc); the breakdown gives each process's peak RSS, the peak of
their sum, and each process's CPU seconds over all missions with its share of the stack's
CPU time: where memory and time go.
"""

from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path

from services.planner.astar import AStarGrid, AStarOptions, occupancy_to_costs
from services.stack.launch import load_world
from services.stack.mission import run_mission
from services.stack.supervise import Stack
from tests.bench.harness import Report

MISSIONS: list[tuple[str, tuple[float, float] | None, str, str]] = [
    ("office", None, "astar", "live"),
    ("office", (8.0, 3.0), "astar", "live"),
    ("office", None, "rrtstar", "static"),
    ("maze", None, "astar", "live"),
    ("maze", None, "rrtstar", "static"),
    ("forest", None, "astar", "live"),
    ("forest", None, "rrtstar", "static"),
    ("corridor", None, "astar", "live"),
    # Obstacles 0.1-0.45 m high across the route, below the 2D lidar's plane.
    ("warehouse", None, "astar", "live"),
    ("warehouse", None, "rrtstar", "static"),
    ("storeroom", None, "astar", "live"),
    ("storeroom", None, "rrtstar", "static"),
]
MARGIN_M = 0.35
RES_M = 0.05


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (0 when it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def astar_optimum_m(world_name: str, goal: tuple[float, float] | None) -> float:
    """Shortest 8-connected path keeping the margin on the world's own grid."""
    world = load_world(world_name)
    gx, gy = goal if goal is not None else world.goal
    dist, (ox, oy) = world.distance_field(RES_M, MARGIN_M + 2 * RES_M)
    costs = occupancy_to_costs(dist < MARGIN_M)

    def cell(x: float, y: float) -> tuple[int, int]:
        return int((x - ox) / RES_M), int((y - oy) / RES_M)

    grid = AStarGrid(costs, AStarOptions(weight=0.0, escape_start=True))
    path = grid.plan(cell(*world.start[:2]), cell(gx, gy))
    return path.length * RES_M


def run(report: Report) -> None:
    rows = []
    peak_by_proc: dict[str, float] = {}
    cpu_by_proc: dict[str, float] = {}  # CPU seconds over all missions
    rtfs: list[float] = []
    peak_total = 0.0
    successes = contacts = 0
    for world, goal, planner, map_mode in MISSIONS:
        samples: list[dict[str, float]] = []
        cpu: dict[str, float] = {}  # process -> CPU seconds at its latest sample
        done = threading.Event()

        def sample(
            stack: Stack,
            samples: list[dict[str, float]] = samples,
            cpu: dict[str, float] = cpu,
            done: threading.Event = done,
        ) -> None:
            while not done.is_set():
                try:
                    infos = stack.rpc().supervisor.getAllProcessInfo()
                except Exception:
                    return
                pids = {i["name"]: i["pid"] for i in infos if i["pid"]}
                if stack.proc:
                    pids["supervisord"] = stack.proc.pid
                samples.append({name: rss_mb(pid) for name, pid in pids.items()})
                for name, pid in pids.items():
                    cpu[name] = max(cpu.get(name, 0.0), cpu_s(pid))
                done.wait(1.0)

        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.monotonic()
            watcher: list[threading.Thread] = []

            def during(stack: Stack, watcher: list[threading.Thread] = watcher) -> None:
                t = threading.Thread(target=sample, args=(stack,), daemon=True)
                watcher.append(t)
                t.start()

            r = run_mission(
                world,
                goal,
                planner=planner,
                map_mode=map_mode,
                lockstep=True,
                timeout_s=300,
                run_dir=Path(tmp),
                convert_rrd=False,
                during=during,
            )
            done.set()
            for t in watcher:
                t.join(5)
            wall = time.monotonic() - t0
        optimum = astar_optimum_m(world, goal)
        successes += r.success
        contacts += r.contacts
        for snap in samples:
            for name, mb in snap.items():
                peak_by_proc[name] = max(peak_by_proc.get(name, 0.0), mb)
            peak_total = max(peak_total, sum(snap.values()))
        for name, sec in cpu.items():
            cpu_by_proc[name] = cpu_by_proc.get(name, 0.0) + sec
        rtf = r.time_s / r.wall_time_s if r.wall_time_s > 0 else float("nan")
        if r.time_s > 0:  # a mission that starts at its goal has no real-time factor
            rtfs.append(rtf)
        rows.append(
            [
                world,
                f"{goal}" if goal else "default",
                planner,
                map_mode,
                "yes" if r.success else f"no ({r.reason})",
                r.contacts,
                f"{r.min_clearance_m:.3f}",
                f"{r.walked_length_m:.2f}",
                f"{optimum:.2f}",
                f"{r.walked_length_m / optimum:.3f}",
                f"{r.time_s:.1f}",
                f"{rtf:.1f}×",
                f"{wall:.0f}",
            ]
        )
    report.note(__doc__ or "")
    report.heading(f"Missions: {successes}/{len(MISSIONS)} succeeded, {contacts} contacts")
    report.table(
        [
            "world",
            "goal",
            "planner",
            "map",
            "success",
            "contacts",
            "min clearance (m)",
            "walked (m)",
            "A* optimum (m)",
            "walked ÷ optimum",
            "simulated (s)",
            "real-time factor",
            "stack wall (s)",
        ],
        rows,
    )
    report.heading("Per process: resident memory (peak over the missions) and CPU time")
    cpu_total = sum(cpu_by_proc.values()) or 1.0
    report.table(
        ["process", "peak RSS (MB)", "CPU s (all missions)", "share of the stack's CPU"],
        [
            [k, f"{v:.0f}", f"{cpu_by_proc.get(k, 0.0):.1f}",
             f"{100 * cpu_by_proc.get(k, 0.0) / cpu_total:.0f}%"]
            for k, v in sorted(peak_by_proc.items())
        ]
        + [["**whole stack (peak of the sum)**", f"**{peak_total:.0f}**",
            f"**{cpu_total:.1f}**", "100%"]],
    )  # fmt: skip
    print(
        "[bench] stack breakdown: "
        + ", ".join(
            f"{k} {v:.0f} MB / {cpu_by_proc.get(k, 0.0):.1f} CPU s"
            for k, v in sorted(peak_by_proc.items())
        ),
        flush=True,
    )
    slowest = min(rtfs) if rtfs else float("nan")
    report.note(
        "Target: 100% success, 0 contacts, whole stack under 1.5 GB resident. "
        f"Measured: {successes}/{len(MISSIONS)}, {contacts} contacts, {peak_total:.0f} MB. "
        f"Issue 19's bars, every lockstep mission ≥ 50× real time and the whole stack ≤ 500 MB: "
        f"{'met' if slowest >= 50 else 'NOT met'} (slowest {slowest:.1f}×), "
        f"{'met' if peak_total <= 500 else 'NOT met'} ({peak_total:.0f} MB)."
    )
