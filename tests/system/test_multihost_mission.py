"""A whole mission over three hosts, with the simulator's cable cut half-way and plugged back.

`services.stack.multihost.start_services` runs the simulator on host sim; mapper, planner and
controller on host nav; the recorder on host rec (network namespaces, one Zenoh router each,
joined by TCP; live mapping, real time). A watcher on host sim sends the office's default goal
and prints what it sees there. Mid-way, sim's cable is cut for 3 s: no velocity command reaches
the simulator, its 0.5 s watchdog stops the robot, and the robot stays put until the cable is
back; then the mission resumes and reaches the goal with no contact. The recording made on
host rec is complete: the poses it misses are those published during the outage (and at most
one in a thousand dropped under congestion, as real-time sensor samples may be), and no velocity
command is missing.
Needs root and `ip netns`; skips with the reason otherwise.
"""

from __future__ import annotations

import itertools
import math
import os
import signal
import time
from pathlib import Path

import pytest

from proto.messages import Odometry, VelocityCommand
from services.recorder.reader import iter_records, read_info
from services.runtime import netns
from services.stack import multihost
from sim.core import SimConfig
from tests.support import JsonLines, pid_stopped, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

CUT_S = 3.0  # how long sim's cable stays unplugged
WATCHDOG_S = SimConfig().watchdog_s


def _poses(w: JsonLines, after: float = 0.0) -> list[dict[str, float]]:
    return [e for e in list(w.events) if e["event"] == "pose" and e["t"] > after]


def test_mission_over_three_hosts_stops_on_a_cut_cable_and_resumes(tmp_path: Path) -> None:
    reason = netns.netns_unavailable()
    if reason is not None:
        pytest.skip(reason)
    run = tmp_path / "run"
    run.mkdir()
    with netns.Hosts(netns.own_prefix("fpm"), tmp_path / "hosts") as hosts:
        pids = multihost.start_services(hosts, run, world="office", map_mode="live")
        watcher = JsonLines(
            hosts.python(
                "sim", ["-m", "services.stack.multihost", "watch", "--connect",
                        netns.endpoint("sim")]
            )
        )  # fmt: skip
        try:
            wait_for(lambda: watcher.first("goal", 0.0) is not None, 120, "the goal sent")
            t_goal = watcher.first("goal", 0.0)
            assert t_goal is not None
            x0, y0 = _poses(watcher)[0]["x"], _poses(watcher)[0]["y"]

            def under_way() -> bool:
                p = _poses(watcher, t_goal)
                return bool(p) and math.hypot(p[-1]["x"] - x0, p[-1]["y"] - y0) > 1.5

            wait_for(under_way, 90, "the robot walking towards the goal")  # fmt: skip

            t_cut_wall_ns = time.time_ns()
            t_cut = time.monotonic()
            hosts.cut("sim")
            t_cut_done = time.monotonic()
            time.sleep(CUT_S)
            t_restore = time.monotonic()
            hosts.restore("sim")
            t_restore_wall_ns = time.time_ns()
            wait_for(lambda: watcher.first("status", t_restore) is not None or _reached(watcher),
                     60, "controller status from nav again after the restore")  # fmt: skip
            wait_for(lambda: _reached(watcher), 150, "the goal reached after the restore")
        finally:
            watcher.stop()
            os.kill(pids["recorder"], signal.SIGTERM)  # finish the file before the hosts go
            wait_for(lambda: pid_stopped(pids["recorder"]), 30, "the recorder to finish")

    events = list(watcher.events)
    contacts = [e for e in events if e["event"] == "contact"]
    before = [p for p in _poses(watcher) if p["t"] <= t_cut]
    during = [p for p in _poses(watcher, t_cut) if p["t"] <= t_restore]
    v0 = before[-1]["vx"]
    assert v0 > 0.2, f"the robot was not walking at the cut ({v0:.2f} m/s)"
    # A command sent just before the cut may still be on its way through sim's router.
    late_cmds = [e for e in events if e["event"] == "cmd_vel"
                 and t_cut_done + 0.05 < e["t"] <= t_restore]  # fmt: skip
    trace = (
        f"{len(during)} poses on sim during the cut, vx {[round(p['vx'], 2) for p in during][::25]}"
    )
    braking = _first([p["t"] for p in during if p["vx"] < v0 - 0.05], f"no braking: {trace}")
    # At rest: from the first pose after which it stays still until the restore (a biped's
    # forward speed can dip to nothing mid-step before its last stopping step).
    moving = [p["t"] for p in during if abs(p["vx"]) >= 0.05]
    at_rest = _first(
        [p["t"] for p in during if abs(p["vx"]) < 0.02 and p["t"] > max(moving, default=0.0)],
        f"never at rest: {trace}",
    )
    still = [p for p in during if p["t"] > at_rest + 0.1]
    moving_again = _first(
        [p["t"] for p in _poses(watcher, t_restore) if p["vx"] > 0.1],
        "not moving after the restore",
    )

    # The recording on host rec: complete; the poses it misses fell in the outage, but for the
    # rare one dropped under congestion (a sensor topic drops rather than block in real time,
    # `proto.keys.Topic.drops`); velocity commands, reliable, cross nav-rec whole.
    mcap = run / "recording.mcap"
    info = read_info(mcap)
    poses: list[tuple[int, Odometry]] = []
    cmd_seqs: list[int] = []
    for k, lt, _, m in iter_records(mcap):
        if k.endswith("/sim/pose"):
            assert isinstance(m, Odometry)
            poses.append((lt, m))
        elif k.endswith("/controller/cmd_vel"):
            assert isinstance(m, VelocityCommand)
            cmd_seqs.append(m.header.seq)
    cmd_gaps = [(a, b) for a, b in itertools.pairwise(cmd_seqs) if b != a + 1]
    missing_outside = 0
    gaps_outside: list[tuple[float, int]] = []  # (s after the cut, poses missing)
    for (lt_a, a), (lt_b, b) in itertools.pairwise(poses):
        gap = b.header.seq - a.header.seq - 1
        in_outage = lt_a >= t_cut_wall_ns - 200_000_000 and lt_b <= t_restore_wall_ns + 10**10
        if gap > 0 and not in_outage:
            missing_outside += gap
            gaps_outside.append((round((lt_a - t_cut_wall_ns) / 1e9, 2), gap))
    missing_total = poses[-1][1].header.seq - poses[0][1].header.seq + 1 - len(poses)

    print(
        f"\nmultihost mission: cut at {v0:.2f} m/s; braking after {braking - t_cut:.2f} s, at rest "
        f"after {at_rest - t_cut:.2f} s (watchdog {WATCHDOG_S} s + braking at "
        f"{SimConfig().robot.max_accel_mps2} m/s²); moving again "
        f"{moving_again - t_restore:.2f} s after "
        f"the restore; goal reached {(_reached_t(watcher) or 0) - t_goal:.1f} s after it was sent; "
        f"{len(contacts)} contacts; recording {info.messages} messages, poses missing "
        f"{missing_total} ({missing_outside} outside the {CUT_S:.0f} s outage), velocity "
        f"commands {len(cmd_seqs)} ({len(cmd_gaps)} gaps)"
    )
    assert _reached(watcher)
    assert contacts == []
    assert late_cmds == [], f"{len(late_cmds)} velocity commands crossed a cut cable"
    # The watchdog trips 0.5 s after the last command (which left before the cut), and a biped
    # cannot stop dead: the cylinder brakes at its acceleration limit, the stepping walker
    # finishes its step and takes the steps its capture point needs (up to two more).
    cfg = SimConfig()
    braking_s = (
        v0 / cfg.robot.max_accel_mps2
        if cfg.walker == "cylinder"
        else 3 * cfg.robot.stepping.step_period_s
    )
    assert braking - t_cut <= WATCHDOG_S + 0.2
    assert at_rest - t_cut <= WATCHDOG_S + braking_s + 0.3
    # ... and it stayed at rest for the rest of the outage.
    assert still and still[-1]["t"] - still[0]["t"] >= 1.0, "the robot was not still while cut off"
    assert moving_again - t_restore <= 5.0
    assert info.complete
    assert missing_outside <= len(poses) // 1000, (
        f"{missing_outside} poses missing outside the outage: (s after the cut, missing) "
        f"{gaps_outside}"
    )
    assert cmd_seqs and cmd_gaps == [], f"velocity commands lost on nav-rec: {cmd_gaps}"
    assert info.crc_problems == []
    assert missing_total > 0, "no pose was missed on rec: the cut did not cut"


def _reached(w: JsonLines) -> bool:
    return _reached_t(w) is not None


def _reached_t(w: JsonLines) -> float | None:
    return next(
        (e["t"] for e in list(w.events) if e["event"] == "status" and e["state"] == "reached"),
        None,
    )


def _first(times: list[float], failure: str) -> float:
    assert times, failure
    return times[0]
