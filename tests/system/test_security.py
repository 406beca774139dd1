"""The security profile of deploy/secure: mutual TLS on every link and access control by role.

Two real secure routers (deploy/secure/router.json5 on free loopback ports, the second dialling
the first over TLS) with footpath clients using the committed per-role session configs and the
certificates `make certs` writes. The tests show that velocity commands from the controller
cross both routers to a stand-in for the simulator while a rogue member's (valid certificate, CN
"rogue") never arrive, that only the cli and planner roles get goals and paths through (also
as answers to a late joiner's query), that a rogue stays a working member on open topics, and
that a client without a certificate, with a certificate from another CA, or speaking plain TCP
cannot join at all. One test checks the ACL itself: every footpath Topic is either guarded for
its roles or open to every member, so a new producer cannot slip through unnoticed; the last
one runs the profile over the three network-namespace hosts (skipped without root/ip netns).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from proto import codec, graph, keys
from proto.arrays import Array
from proto.messages import Path as PathMsg
from proto.messages import PositionGoal, VelocityCommand
from services.runtime import netns
from services.runtime.config import ConfigError, RuntimeConfig
from services.runtime.node import Node
from tests.support import ROOT, free_port, python_process, stop_process, wait_for

pytestmark = pytest.mark.slow

SECURE = ROOT / "deploy" / "secure"
CERTS = SECURE / "certs"
ROLE_CVX = {"controller": 0.5, "rogue": -1.0}  # who sent a command, told apart by its vx
WARMUP_VX = 0.25  # the controller's commands sent until the first one arrives (not counted)


@pytest.fixture(scope="module", autouse=True)
def certs() -> Path:
    """The profile's certificates, made by the same script as `make certs` when absent."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed: the profile's certificates cannot be made")
    subprocess.run([str(SECURE / "make_certs.sh"), str(CERTS)], check=True, capture_output=True)
    return CERTS


@pytest.fixture(scope="module", autouse=True)
def at_repo_root() -> Iterator[None]:
    """Certificate paths in the session configs are relative to the repository root."""
    before = Path.cwd()
    os.chdir(ROOT)
    try:
        yield
    finally:
        os.chdir(before)


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@contextlib.contextmanager
def secure_router(
    tmp: Path, name: str, connect: tuple[str, ...] = (), tweak: dict[str, Any] | None = None
) -> Iterator[str]:
    """A router from deploy/secure/router.json5 on a free port (endpoints rewritten only)."""
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    cfg = netns.derive_router_config(
        SECURE / "router.json5", tmp / f"{name}.json5", listen=[ep], connect=connect
    )
    if tweak:  # only the control router of the no-certificate test changes more than endpoints
        tree = json.loads(cfg.read_text())
        tree["transport"]["link"]["tls"].update(tweak.get("tls", {}))
        tree["access_control"].update(tweak.get("access_control", {}))
        cfg.write_text(json.dumps(tree))
    proc = python_process(["-m", "services.runtime.router", "--config", str(cfg)])
    try:
        wait_for(lambda: _listening(port) or proc.poll() is not None, 15, f"router {name}")
        assert proc.poll() is None, proc.stdout.read().decode() if proc.stdout else ""
        yield ep
    finally:
        stop_process(proc)


@pytest.fixture(scope="module")
def routers(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, str]]:
    """Router A, and router B dialling A over mutual TLS (CN "router" both ways)."""
    tmp = tmp_path_factory.mktemp("secure")
    with secure_router(tmp, "a") as a, secure_router(tmp, "b", connect=(a,)) as b:
        yield a, b


def _acl() -> dict[str, Any]:
    tree = json.loads(str(zenoh.Config.from_file(str(SECURE / "router.json5"))))
    acl: dict[str, Any] = tree["access_control"]
    return acl


def _covered(rule: dict[str, Any], key: str) -> bool:
    return any(zenoh.KeyExpr(k).includes(zenoh.KeyExpr(key)) for k in rule["key_exprs"])


# The topics only some roles may publish, as declared with the topics (`proto.keys`).
GUARDED = {t: set(t.publishers) for t in keys.TOPICS if t.publishers}


def test_every_topic_is_either_guarded_or_open_to_members() -> None:
    """The ACL names topics by producer: a new Topic must land in exactly one group."""
    acl = _acl()
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: set(s.get("cert_common_names") or ()) for s in acl["subjects"]}
    granted: dict[str, set[str]] = {}  # rule id -> common names it is granted to
    for policy in acl["policies"]:
        for rid in policy["rules"]:
            for sid in policy["subjects"]:
                granted.setdefault(rid, set()).update(subjects[sid] or {"*"})
    open_rule = rules["publish_open_topics"]
    assert granted["publish_open_topics"] == {"*"}
    for topic in keys.TOPICS:
        key = topic.key()
        if topic in GUARDED:
            assert not _covered(open_rule, key), f"{key} is guarded but open to every member"
            holders = {cn for rid, r in rules.items() if _covered(r, key) for cn in granted[rid]}
            publishers = holders - {"router", "*"}
            assert publishers == GUARDED[topic], key
        else:
            assert _covered(open_rule, key), f"{key}: add its producer to publish_open_topics"
    for service in (n.name for n in graph.NODES):
        assert _covered(open_rule, keys.diagnostics(service).key())
        assert _covered(open_rule, keys.alive_key("digit", service))


def role_runtime(role: str, ep: str) -> RuntimeConfig:
    return RuntimeConfig(
        connect=(ep,), zenoh_config=str(SECURE / f"client-{role}.json5"), diagnostics_period_s=0.2
    )


@contextlib.contextmanager
def spinning(node: Node) -> Iterator[Node]:
    """Run `node`'s loop on a thread (its handlers then run there) for the block."""
    thread = threading.Thread(target=node.spin, daemon=True)
    thread.start()
    try:
        yield node
    finally:
        node.stop()
        thread.join(5)


def path_msg(goal_id: str) -> PathMsg:
    return PathMsg(
        goal_id=goal_id, planner="astar", waypoints=Array.from_numpy(np.zeros((1, 2)), "<f8")
    )


def test_only_the_controller_drives_and_only_cli_or_planner_command(
    routers: tuple[str, str],
) -> None:
    a, b = routers
    cmds: list[float] = []
    goals: list[str] = []
    paths: list[str] = []
    diag_from: set[str] = set()
    # The simulator stand-in sits on router B; the controller on A, rogues on both.
    with (
        Node("sim_standin", role_runtime("sim", b)) as sim,
        Node("controller", role_runtime("controller", a)) as ctl,
        Node("cli", role_runtime("cli", b)) as cli,
        Node("planner", role_runtime("planner", a)) as planner,
        Node("rogue", role_runtime("rogue", a)) as rogue_a,
        Node("rogue", role_runtime("rogue", b)) as rogue_b,
    ):
        sim.subscribe(keys.CMD_VEL, lambda m, k: cmds.append(m.vx), mode="queue")
        sim.subscribe(keys.GOAL, lambda m, k: goals.append(m.goal_id), mode="queue")
        sim.subscribe(keys.PATH, lambda m, k: paths.append(m.goal_id), mode="queue")
        sim.subscribe(keys.diagnostics("rogue"), lambda m, k: diag_from.add(m.service))
        ctl_pub = ctl.publisher(keys.CMD_VEL, express=True)
        rogue_cmd = [r.publisher(keys.CMD_VEL, express=True) for r in (rogue_a, rogue_b)]
        rogue_goal = [r.publisher(keys.GOAL) for r in (rogue_a, rogue_b)]
        rogue_path = [r.publisher(keys.PATH) for r in (rogue_a, rogue_b)]
        cli_goal = cli.publisher(keys.GOAL)
        planner_path = planner.publisher(keys.PATH)
        with spinning(sim), spinning(rogue_a), spinning(rogue_b):
            # Connected through both routers: the controller's commands arrive.
            def ctl_arrived() -> bool:
                ctl_pub.put(VelocityCommand(vx=WARMUP_VX))
                return WARMUP_VX in cmds

            wait_for(ctl_arrived, 15, "a controller command across routers A and B", poll_s=0.05)
            # The rogues are members: their diagnostics (an open topic) do reach the simulator.
            wait_for(lambda: "rogue" in diag_from, 10, "rogue diagnostics on an open topic")

            n = 100
            cmds.clear()
            for i in range(n):
                for pub in rogue_cmd:
                    pub.put(VelocityCommand(vx=ROLE_CVX["rogue"]))
                for pub in rogue_goal:
                    pub.put(PositionGoal(goal_id=f"rogue{i}", x=9.0, y=9.0))
                for pub in rogue_path:
                    pub.put(path_msg(f"rogue{i}"))
                ctl_pub.put(VelocityCommand(vx=ROLE_CVX["controller"]))
                cli_goal.put(PositionGoal(goal_id=f"cli{i}", x=1.0, y=2.0))
                planner_path.put(path_msg(f"planner{i}"))
                time.sleep(0.002)
            wait_for(
                lambda: cmds.count(ROLE_CVX["controller"]) >= n and len(goals) >= n,
                10,
                "every controller command and cli goal",
            )
            wait_for(lambda: len(paths) >= n, 10, "every planner path")
            time.sleep(0.3)  # rogue samples sent alongside would have arrived by now
    rogue_cmds = cmds.count(ROLE_CVX["rogue"])
    print(
        f"\nsecurity: controller commands delivered {cmds.count(ROLE_CVX['controller'])}/{n}, "
        f"rogue commands sent {2 * n}, delivered {rogue_cmds}; rogue goals/paths sent "
        f"{2 * n}/{2 * n}, delivered {sum(g.startswith('rogue') for g in goals)}/"
        f"{sum(p.startswith('rogue') for p in paths)}"
    )
    assert rogue_cmds == 0
    assert cmds.count(ROLE_CVX["controller"]) == n
    assert sorted(goals) == sorted(f"cli{i}" for i in range(n))
    assert sorted(paths) == sorted(f"planner{i}" for i in range(n))


def test_a_rogue_cannot_answer_a_late_joiner_for_the_path(routers: tuple[str, str]) -> None:
    a, b = routers
    answers: list[str] = []
    key = keys.PATH.key()

    def ask(viz: Node) -> bool:
        # Every reply, not a consolidated one: the forged and the real answer share the key.
        for reply in viz.session.get(key, timeout=0.5, consolidation=zenoh.ConsolidationMode.NONE):
            if reply.ok is not None:
                answers.append(codec.decode_as(PathMsg, reply.ok.payload.to_bytes(), key).goal_id)
        return "real" in answers

    with (
        Node("rogue", role_runtime("rogue", a)) as rogue,
        Node("viz", role_runtime("viz", b)) as viz,
    ):
        # The rogue serves a forged latest path first, the planner a real one afterwards: once
        # the real answer crosses the routers, the earlier forged one had every chance to.
        rogue.publisher(keys.PATH, latched=True).put(path_msg("forged"))
        with Node("planner", role_runtime("planner", a)) as planner:
            planner.publisher(keys.PATH, latched=True).put(path_msg("real"))
            wait_for(lambda: ask(viz), 10, "the planner's latest path", poll_s=0.05)
            ask(viz)
    assert "forged" not in answers


def _open(role: str, ep: str, **tls: Any) -> zenoh.Session:
    """A client session from deploy/secure/client-<role>.json5 with some TLS settings changed."""
    conf = zenoh.Config.from_file(str(SECURE / f"client-{role}.json5"))
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    for k, v in tls.items():
        conf.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
    return zenoh.open(conf)


NO_CERT = {"connect_certificate": None, "connect_private_key": None, "enable_mtls": False}


def test_a_client_without_a_certificate_cannot_join(
    routers: tuple[str, str], tmp_path: Path
) -> None:
    a, _ = routers
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        _open("rogue", a, **NO_CERT)
    # Control: the very same client joins a TLS router that does not demand client
    # certificates, so the refusal above is the profile's mutual TLS at work.
    lax = {"tls": {"enable_mtls": False}, "access_control": {"enabled": False}}
    with secure_router(tmp_path, "lax", tweak=lax) as ep:
        session = _open("rogue", ep, **NO_CERT)
        try:
            assert session.info.routers_zid()
        finally:
            session.close()


def test_a_certificate_from_another_ca_cannot_join(routers: tuple[str, str]) -> None:
    a, _ = routers
    # CN "controller", the most privileged name, but signed by a CA the routers do not trust.
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        _open(
            "controller",
            a,
            connect_certificate=str(CERTS / "intruder.pem"),
            connect_private_key=str(CERTS / "intruder-key.pem"),
        )
    # The real controller certificate joins the same router.
    session = _open("controller", a)
    try:
        assert session.info.routers_zid()
    finally:
        session.close()


def test_plain_tcp_cannot_join(routers: tuple[str, str]) -> None:
    a, _ = routers
    plain = a.replace("tls/", "tcp/", 1)
    with (
        pytest.raises(ConfigError, match="cannot open a zenoh session"),
        Node("rogue", RuntimeConfig(connect=(plain,))),
    ):
        pass


# ------------------------------------------------------------------------- several hosts
def _probe(hosts: netns.Hosts, host: str, role: str, *extra: str) -> subprocess.Popen[str]:
    return hosts.python(
        host,
        [
            "-m",
            "services.runtime.netns",
            "probe",
            "--connect",
            netns.endpoint(host, "tls"),
            "--zenoh-config",
            str(SECURE / f"client-{role}.json5"),
            *extra,
        ],
    )


def test_profile_across_three_hosts(tmp_path: Path) -> None:
    """netns.sh up --secure: TLS routers on sim/nav/rec; rogue commands on rec never reach sim."""
    reason = netns.netns_unavailable()
    if reason is not None:
        pytest.skip(reason)
    hosts = netns.Hosts(netns.own_prefix("fps"), tmp_path)
    procs: list[subprocess.Popen[str]] = []
    try:
        hosts.up(secure=True)
        sim = _probe(hosts, "sim", "sim", "--watch-alive", "intruder")
        procs.append(sim)
        lines: list[dict[str, Any]] = []

        def read() -> None:
            assert sim.stdout is not None
            lines.extend(json.loads(ln) for ln in sim.stdout if ln.startswith("{"))

        threading.Thread(target=read, daemon=True).start()
        wait_for(lambda: any(e["event"] == "ready" for e in lines), 15, "sim probe ready")
        procs.append(_probe(hosts, "nav", "controller", "--cmd-vel-hz", "50", "--cmd-vx", "0.5"))
        rogue_args = ("--cmd-vel-hz", "50", "--cmd-vx", "-1.0", "--service", "intruder")
        procs.append(_probe(hosts, "rec", "rogue", *rogue_args))
        # The rogue on rec is a member: its liveliness token crosses to sim.
        wait_for(lambda: any(e["event"] == "alive" for e in lines), 15, "rogue's token on sim")
        wait_for(
            lambda: sum(e["event"] == "cmd_vel" for e in lines) >= 50,
            20,
            "controller commands from nav on sim",
        )
        time.sleep(0.5)
        vx = [e["vx"] for e in lines if e["event"] == "cmd_vel"]
        print(
            f"\nsecurity over 3 hosts: sim got {vx.count(0.5)} controller, {vx.count(-1.0)} rogue"
        )
        assert vx.count(-1.0) == 0 and vx.count(0.5) >= 50
    finally:
        for p in procs:
            stop_process(p)  # type: ignore[arg-type]
        hosts.down()
