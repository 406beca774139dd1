"""footpath over three hosts made with network namespaces, one Zenoh router each, joined by TCP.

`deploy/multihost/netns.sh` makes the hosts sim / nav / rec and starts their routers; the echo
service (stand-in for the planner) runs on nav through `run_stack.sh`; probes on sim and rec
publish goals and print what crosses, stamped with the machine-wide monotonic clock. The tests
show goals and paths crossing the hosts, and that unplugging sim's cable stops delivery at once,
lets sim notice the far service is gone within about the routers' 0.5 s lease, and that
replugging it resumes delivery. Needs root and `ip netns`; skips with the reason otherwise.
"""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.runtime import netns
from tests.support import ROOT, JsonLines, pid_stopped, wait_for

Probe = JsonLines

pytestmark = pytest.mark.slow

RUN_STACK = ROOT / "deploy" / "multihost" / "run_stack.sh"
GOALS_HZ = 20.0


def start_probe(hosts: netns.Hosts, host: str, *extra: str) -> Probe:
    args = ["-m", "services.runtime.netns", "probe", "--connect", netns.endpoint(host), *extra]
    probe = Probe(hosts.python(host, args))
    wait_for(lambda: probe.first("ready", 0.0) is not None, 15, f"probe on {host} ready")
    return probe


@pytest.fixture(scope="module")
def hosts(tmp_path_factory: pytest.TempPathFactory) -> Iterator[netns.Hosts]:
    reason = netns.netns_unavailable()
    if reason is not None:
        pytest.skip(reason)
    h = netns.Hosts(netns.own_prefix("fpt"), tmp_path_factory.mktemp("hosts"))
    try:
        h.up()
        yield h
    finally:
        h.down()


@pytest.fixture(scope="module")
def echo_on_nav(hosts: netns.Hosts) -> Iterator[int]:
    """The echo service started on host nav by run_stack.sh (its pid)."""
    done = subprocess.run(
        [str(RUN_STACK), "--bg", "nav", "services.runtime.echo"],
        env=hosts.env,
        capture_output=True,
        text=True,
        timeout=20,
        check=True,
    )
    pid = int(done.stdout.strip())
    yield pid
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGTERM)


@pytest.fixture(scope="module")
def probes(hosts: netns.Hosts, echo_on_nav: int) -> Iterator[dict[str, Probe]]:
    """A goal publisher on sim and a listener on rec, both watching the echo service's token."""
    sim = start_probe(hosts, "sim", "--goals-hz", str(GOALS_HZ), "--watch-alive", "echo")
    rec = start_probe(hosts, "rec", "--watch-alive", "echo")
    try:
        yield {"sim": sim, "rec": rec}
    finally:
        sim.stop()
        rec.stop()


def test_each_host_runs_its_own_router_on_its_address(hosts: netns.Hosts) -> None:
    for host in netns.HOSTS:
        ns = hosts.namespace(host)
        out = subprocess.run(
            ["ip", "netns", "exec", ns, "ss", "-Hltn", f"sport = :{netns.PORT}"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        assert f"{netns.address(host)}:{netns.PORT}" in out, (host, out, hosts.router_log(host))
    # The caller's own namespace gained no 10.77.0.0/24 address.
    assert (
        "10.77.0."
        not in subprocess.run(
            ["ip", "-br", "addr"], capture_output=True, text=True, check=True
        ).stdout
    )


def test_goals_and_paths_cross_three_hosts(probes: dict[str, Probe]) -> None:
    sim, rec = probes["sim"], probes["rec"]
    # Goal on sim -> router sim -> router nav -> echo -> path back to sim and on to rec.
    wait_for(lambda: len(sim.times("path")) >= 10, 20, "paths from nav on sim")
    wait_for(lambda: len(rec.times("path")) >= 10, 10, "paths from nav on rec")
    assert sim.first("alive", 0.0) is not None, "sim never saw the echo service's token"
    assert rec.first("alive", 0.0) is not None, "rec never saw the echo service's token"
    sent = {e["goal_id"] for e in sim.events if e["event"] == "goal"}
    echoed = {e["goal_id"] for e in sim.events if e["event"] == "path"}
    assert echoed <= sent and len(echoed) >= 10


def test_cut_stops_delivery_far_side_notices_restore_resumes(
    hosts: netns.Hosts, probes: dict[str, Probe]
) -> None:
    sim, rec = probes["sim"], probes["rec"]
    wait_for(lambda: len(sim.times("path")) >= 5, 20, "paths flowing before the cut")

    t_cut0 = time.monotonic()
    hosts.cut("sim")
    t_cut = time.monotonic()
    wait_for(lambda: sim.first("gone", t_cut0) is not None, 5, "sim noticing echo is gone")
    t_gone = sim.first("gone", t_cut0)
    assert t_gone is not None
    time.sleep(1.0)  # a quiet second: any path now would have crossed a cut cable
    t_restore0 = time.monotonic()
    # 0.25 s of grace: a path that arrived just before the cut may be stamped a little later
    # by a probe whose loop waited for the CPU on this shared machine.
    late = sim.times("path", after=t_cut + 0.25)
    lost_goals = len(sim.times("goal", after=t_cut))
    # nav and rec are still joined: rec keeps seeing the echo service.
    assert rec.first("gone", t_cut0) is None

    hosts.restore("sim")
    t_restore = time.monotonic()
    wait_for(lambda: sim.first("alive", t_restore0) is not None, 10, "echo alive again on sim")
    wait_for(lambda: sim.first("path", t_restore0) is not None, 10, "paths again on sim")
    t_alive = sim.first("alive", t_restore0)
    t_path = sim.first("path", t_restore0)
    assert t_alive is not None and t_path is not None
    # Outside the outage nothing is lost: every goal sent from the first one that came back
    # until shortly before the cut, and from the first path after the restore on, comes back.
    wait_for(lambda: bool(sim.times("goal", after=t_path + 1.0)), 10, "a second of goals")
    goal_t = {e["goal_id"]: e["t"] for e in list(sim.events) if e["event"] == "goal"}

    def window(t0: float, t1: float) -> set[str]:
        return {g for g, t in goal_t.items() if t0 <= t <= t1}

    after = window(t_path, t_path + 1.0)
    wait_for(lambda: after <= echoed(sim), 10, "the paths of goals sent after the restore")
    # Goals sent before the routers had learnt of the echo service are lost too (start-up,
    # not the outage): count from the first goal that came back.
    t_first = min(goal_t[g] for g in echoed(sim) if g in goal_t)
    outside = window(t_first, t_cut0 - 0.25) | after
    lost_outside = len(outside - echoed(sim))

    detect_s = t_gone - t_cut0
    print(
        f"\nmultihost: cut->gone {detect_s:.3f} s (lease 0.5 s); restore->alive "
        f"{t_alive - t_restore:.3f} s, restore->first path {t_path - t_restore:.3f} s; "
        f"goals sent into the cut: {lost_goals}, paths delivered across it: {len(late)}; "
        f"goals outside the outage {len(outside)}, lost {lost_outside}"
    )
    assert lost_outside == 0
    assert late == [], f"{len(late)} paths crossed a cut cable"
    assert lost_goals >= GOALS_HZ * 0.5  # the publisher kept going, so there was traffic to stop
    assert detect_s <= 1.5, f"the far side noticed the cut after {detect_s:.2f} s"
    assert t_alive - t_restore <= 5.0


def echoed(probe: Probe) -> set[str]:
    return {e["goal_id"] for e in list(probe.events) if e["event"] == "path"}


def test_down_stops_processes_and_removes_namespaces(hosts: netns.Hosts, tmp_path: Path) -> None:
    other = netns.Hosts(netns.own_prefix("fpd"), tmp_path)
    try:
        other.up()
        names = [other.namespace(h) for h in (*netns.HOSTS, "hub")]
        pids = subprocess.run(
            ["ip", "netns", "pids", names[0]], capture_output=True, text=True, check=True
        ).stdout.split()
        assert pids, "no router runs on the sim host"
    finally:
        other.down()
    listed = subprocess.run(
        ["ip", "netns", "list"], check=True, capture_output=True, text=True
    ).stdout
    assert not any(n in listed.split() for n in names)
    for pid in pids:
        # Dead processes linger as zombies until init reaps them: those count as stopped.
        wait_for(functools.partial(pid_stopped, int(pid)), 2, f"router {pid} to stop after down")
