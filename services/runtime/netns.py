"""Several hosts on one machine: network namespaces, per-host router configs, and a bus probe.

`deploy/multihost/netns.sh` makes the hosts (sim 10.77.0.1, nav 10.77.0.2, rec 10.77.0.3); this
module is its Python side, for tests and for deriving router configs:

    python -m services.runtime.netns secure-router-config --host sim --out FILE
    python -m services.runtime.netns router-config --base F --listen EP [--connect EP ...] --out F
    python -m services.runtime.netns probe --connect EP [--goals-hz 20] [--watch-alive echo]

`secure-router-config` merges the TLS + access-control router of `deploy/secure/router.json5`
with one host's endpoints, lease and retry settings from `deploy/multihost/router-<host>.json5`
(tcp endpoints become tls ones), so the access-control rules live in one file only. Certificate
paths are made absolute, so the result works from any directory.

`probe` is a footpath client that shows what crosses the network: it publishes `PositionGoal`s
and `VelocityCommand`s at given rates, and prints one JSON line per event (`ready`, `goal`,
`path` with its goal id, `alive`/`gone` for liveliness tokens, `cmd_vel` with its vx) stamped
with `time.monotonic()`, which is the same clock in every namespace of the machine, so a test
can time events across hosts.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

from proto import keys
from proto.messages import Path as PathMsg
from proto.messages import PositionGoal, VelocityCommand
from services.runtime.config import DEFAULT_ZENOH_CONFIG, REPO_ROOT, ConfigError, RuntimeConfig
from services.runtime.node import Node

HOSTS: tuple[str, ...] = ("sim", "nav", "rec")
ADDRESS: dict[str, str] = {"sim": "10.77.0.1", "nav": "10.77.0.2", "rec": "10.77.0.3"}
PORT = 7447
NETNS_SH = REPO_ROOT / "deploy" / "multihost" / "netns.sh"
MULTIHOST_DIR = REPO_ROOT / "deploy" / "multihost"
SECURE_ROUTER = REPO_ROOT / "deploy" / "secure" / "router.json5"

# Certificate and key settings of `transport/link/tls` that name files.
_TLS_FILE_FIELDS = (
    "root_ca_certificate",
    "listen_certificate",
    "listen_private_key",
    "connect_certificate",
    "connect_private_key",
)


class NetnsError(RuntimeError):
    """Namespaces could not be made, driven or removed (netns.sh failed)."""


class RouterConfigError(ValueError):
    """A router config to derive from is missing or malformed."""


def netns_unavailable() -> str | None:
    """Why network namespaces cannot be used here (None when they can)."""
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns), and this runs as a normal user"
    if shutil.which("ip") is None:
        return "iproute2 ('ip') is not installed"
    probe = f"fpprobe{os.getpid()}"
    made = subprocess.run(
        ["ip", "netns", "add", probe], check=False, capture_output=True, text=True
    )
    if made.returncode != 0:
        return f"'ip netns add' fails here: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], check=False, capture_output=True)
    return None


def address(host: str) -> str:
    if host not in ADDRESS:
        raise NetnsError(f"unknown host {host!r} (hosts: {', '.join(HOSTS)})")
    return ADDRESS[host]


def endpoint(host: str, proto: str = "tcp") -> str:
    """The router endpoint of `host`, e.g. tcp/10.77.0.1:7447."""
    return f"{proto}/{address(host)}:{PORT}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def reap_stale(tag: str) -> list[str]:
    """Take down hosts `<tag><pid>-*` whose creating process is gone; returns their prefixes.

    A test run killed before its cleanup leaves its namespaces behind; the next run removes them
    (only those of dead processes, so concurrent runs keep theirs).
    """
    listed = subprocess.run(
        ["ip", "netns", "list"], check=False, capture_output=True, text=True
    ).stdout
    pattern = re.compile(rf"^{re.escape(tag)}(\d+)-(sim|nav|rec|hub)$")
    pids = {
        int(m.group(1)) for line in listed.splitlines() if (m := pattern.match(line.split()[0]))
    }
    stale = [f"{tag}{pid}" for pid in sorted(pids) if not _alive(pid)]
    for prefix in stale:
        Hosts(prefix).down()
    return stale


def own_prefix(tag: str) -> str:
    """A namespace prefix of this process (`<tag><pid>`), after reaping dead runs' hosts."""
    reap_stale(tag)
    return f"{tag}{os.getpid()}"


class Hosts:
    """The three hosts of netns.sh under one prefix; `with Hosts(...)` always tears them down."""

    def __init__(self, prefix: str = "fp", run_dir: Path | None = None) -> None:
        self.prefix = prefix
        self.run_dir = run_dir or REPO_ROOT / "runs" / "multihost" / prefix
        self.env = dict(
            os.environ,
            FOOTPATH_NETNS_PREFIX=prefix,
            FOOTPATH_RUN_DIR=str(self.run_dir),
            FOOTPATH_PYTHON=sys.executable,
        )

    def namespace(self, host: str) -> str:
        """`<prefix>-<host>`; host "hub" is the namespace holding the bridge."""
        if host != "hub":
            address(host)
        return f"{self.prefix}-{host}"

    def _sh(self, *args: str) -> str:
        done = subprocess.run(
            [str(NETNS_SH), *args],
            check=False,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        if done.returncode != 0:
            raise NetnsError(f"netns.sh {' '.join(args)} failed: {done.stderr.strip()}")
        return done.stdout

    def up(self, *, secure: bool = False, routers: bool = True) -> None:
        opts = (["--secure"] if secure else []) + ([] if routers else ["--no-routers"])
        self._sh("down")  # a previous run killed before its cleanup leaves namespaces behind
        self._sh("up", *opts)

    def down(self) -> None:
        self._sh("down")

    def cut(self, host: str) -> None:
        """Unplug `host`'s cable: nothing reaches it or leaves it until `restore`."""
        self._sh("cut", host)

    def restore(self, host: str) -> None:
        self._sh("restore", host)

    def router_log(self, host: str) -> str:
        log = self.run_dir / f"router-{host}.log"
        return log.read_text(errors="replace") if log.exists() else ""

    def python(self, host: str, args: Sequence[str]) -> subprocess.Popen[str]:
        """Start `python <args>` inside `host` from the repo root, stdout+stderr piped as text."""
        return subprocess.Popen(
            ["ip", "netns", "exec", self.namespace(host), sys.executable, *args],
            cwd=REPO_ROOT,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )

    def __enter__(self) -> Hosts:
        try:
            self.up()
        except BaseException:
            self.down()  # a half-made set (say, one router failed) is removed too
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.down()


# ------------------------------------------------------------------------- router configs
def _load(path: Path) -> dict[str, Any]:
    try:
        tree: dict[str, Any] = json.loads(str(zenoh.Config.from_file(str(path))))
    except Exception as exc:  # zenoh raises ZError for a missing or malformed file
        raise RouterConfigError(f"router config {path}: {exc}") from None
    return tree


def derive_router_config(
    base: Path,
    out: Path,
    *,
    listen: Sequence[str],
    connect: Sequence[str] = (),
    template: Path | None = None,
) -> Path:
    """Write `base` with new endpoints (and absolute certificate paths) to `out`.

    With `template`, its lease, keep-alive, retry and open-timeout settings are taken too (the
    multi-host timing lives in the plain per-host configs only).
    """
    tree = _load(base)
    tree["listen"]["endpoints"] = list(listen)
    tree["connect"]["endpoints"] = list(connect)
    if template is not None:
        tmpl = _load(template)
        tree["connect"]["retry"] = tmpl["connect"]["retry"]
        tree["transport"]["unicast"]["open_timeout"] = tmpl["transport"]["unicast"]["open_timeout"]
        for k in ("lease", "keep_alive"):
            tree["transport"]["link"]["tx"][k] = tmpl["transport"]["link"]["tx"][k]
    tls = tree["transport"]["link"]["tls"]
    for k in _TLS_FILE_FIELDS:
        if tls.get(k):
            tls[k] = str((REPO_ROOT / tls[k]).resolve())
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(tree, indent=1))
    zenoh.Config.from_file(str(out))  # what we wrote must load
    return out


def secure_router_config(host: str, out: Path) -> Path:
    """The TLS + access-control router for `host`, dialling the same hosts as the plain one."""
    plain = MULTIHOST_DIR / f"router-{host}.json5"
    tmpl = _load(plain)
    connect = [ep.replace("tcp/", "tls/", 1) for ep in tmpl["connect"]["endpoints"]]
    return derive_router_config(
        SECURE_ROUTER, out, listen=[endpoint(host, "tls")], connect=connect, template=plain
    )


# ------------------------------------------------------------------------- probe
class JsonPrinter:
    """JSON lines on stdout from any thread, stamped with the machine-wide monotonic clock."""

    def __init__(self) -> None:
        self._lock = threading.Lock()

    def __call__(self, event: str, **fields: Any) -> None:
        line = json.dumps({"t": time.monotonic(), "event": event, **fields})
        with self._lock:
            print(line, flush=True)


def probe(
    rt: RuntimeConfig,
    *,
    goals_hz: float = 0.0,
    cmd_vel_hz: float = 0.0,
    cmd_vx: float = 0.1,
    watch_alive: Sequence[str] = (),
    duration_s: float | None = None,
    service: str = "probe",
) -> None:
    """Publish goals/commands at the given rates and print what arrives, until stopped."""
    emit = JsonPrinter()
    with Node(service, rt) as node:
        sent = {"goal": 0, "cmd": 0}

        def on_path(msg: PathMsg, key: str) -> None:
            emit("path", goal_id=msg.goal_id, key=key)

        def on_cmd(msg: VelocityCommand, key: str) -> None:
            emit("cmd_vel", seq=msg.header.seq, vx=msg.vx)

        node.subscribe(keys.PATH, on_path, mode="queue")
        node.subscribe(keys.CMD_VEL, on_cmd, mode="queue")
        goal_pub = node.publisher(keys.GOAL)
        cmd_pub = node.publisher(keys.CMD_VEL, express=True)

        def send_goal(now_ns: int) -> None:
            sent["goal"] += 1
            goal_id = f"g{sent['goal']}"
            goal_pub.put(PositionGoal(goal_id=goal_id, x=float(sent["goal"]), y=0.0))
            emit("goal", goal_id=goal_id)

        def send_cmd(now_ns: int) -> None:
            sent["cmd"] += 1
            cmd_pub.put(VelocityCommand(vx=cmd_vx))

        if goals_hz > 0:
            node.every(1.0 / goals_hz, send_goal, wall=True)
        if cmd_vel_hz > 0:
            node.every(1.0 / cmd_vel_hz, send_cmd, wall=True)

        def on_token(sample: zenoh.Sample) -> None:
            kind = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
            emit(kind, key=str(sample.key_expr))

        watchers = [
            node.session.liveliness().declare_subscriber(
                keys.alive_key(node.robot, service), on_token, history=True
            )
            for service in watch_alive
        ]
        emit("ready", zid=str(node.session.zid()))
        try:
            node.spin(timeout_s=duration_s)
        finally:
            for w in watchers:
                w.undeclare()


# ------------------------------------------------------------------------- CLI
def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.runtime.netns", description=__doc__)
    sub = parser.add_subparsers(dest="cmd", required=True)
    sec = sub.add_parser("secure-router-config", help="TLS + ACL router config of one host")
    sec.add_argument("--host", required=True, choices=HOSTS)
    sec.add_argument("--out", required=True, type=Path)
    der = sub.add_parser("router-config", help="a router config with other endpoints")
    der.add_argument("--base", required=True, type=Path)
    der.add_argument("--listen", action="append", required=True)
    der.add_argument("--connect", action="append", default=[])
    der.add_argument("--out", required=True, type=Path)
    prb = sub.add_parser("probe", help="publish goals and print what crosses the bus")
    prb.add_argument("--connect", action="append", required=True)
    prb.add_argument(
        "--zenoh-config",
        default=str(DEFAULT_ZENOH_CONFIG),
        help="session json5, e.g. deploy/secure/client-ROLE.json5 (default: plain tcp client)",
    )
    prb.add_argument("--goals-hz", type=float, default=0.0)
    prb.add_argument("--cmd-vel-hz", type=float, default=0.0)
    prb.add_argument("--cmd-vx", type=float, default=0.1, help="m/s; tells senders apart")
    prb.add_argument("--watch-alive", action="append", default=[], metavar="SERVICE")
    prb.add_argument("--duration-s", type=float, default=None)
    prb.add_argument("--service", default="probe", help="name of its liveliness token")
    args = parser.parse_args(argv)
    try:
        if args.cmd == "secure-router-config":
            print(secure_router_config(args.host, args.out))
        elif args.cmd == "router-config":
            print(
                derive_router_config(args.base, args.out, listen=args.listen, connect=args.connect)
            )
        else:
            rt = RuntimeConfig(connect=tuple(args.connect), zenoh_config=args.zenoh_config)
            probe(
                rt,
                goals_hz=args.goals_hz,
                cmd_vel_hz=args.cmd_vel_hz,
                cmd_vx=args.cmd_vx,
                watch_alive=args.watch_alive,
                duration_s=args.duration_s,
                service=args.service,
            )
    except (RouterConfigError, NetnsError, ConfigError) as exc:
        print(f"netns: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
