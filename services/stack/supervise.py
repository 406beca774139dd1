"""Run a stack under supervisord: render its config, start it, wait for readiness, stop it.

supervisord restarts any process that exits while the stack is up (`autorestart`), keeps one
log per process in the run directory, and on SIGTERM/SIGINT stops every child with SIGTERM
(each footpath service exits 0 within 2 s). supervisord starts and stops processes by
group (`group_of`): the router first, then whatever records everything, then all services
together; they stop in the reverse order, so the recorder takes in the services' last
samples and the router goes last. `Stack` is a context manager around one supervisord
process; `footpath mission`, `make up` and the system tests all use it.

Beside `supervisord.conf`, `launch.json` records how each process was launched (its module
and arguments, the router endpoint written as `{endpoint}`), so a tool can start one of them
again with the same settings on another bus (`footpath replay --verify`).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import xmlrpc.client
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import msgspec
from supervisor.xmlrpc import SupervisorTransport

from proto import graph, keys
from services.runtime.config import REPO_ROOT, RuntimeConfig
from services.runtime.node import open_session
from services.stack.stackfile import ProcessSpec, StackFile

LAUNCH_NAME = "launch.json"  # the launch record, in the run directory
STACK_COPY_NAME = "stack.toml"  # the stack file as this run read it, in the run directory
LAUNCH_VERSION = 1
ENDPOINT_MARK = "{endpoint}"  # stands for the router endpoint in a launch record's arguments


class StackError(RuntimeError):
    """The stack could not start, or a service did not become ready in time."""


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on `host` that nothing listens on now (for a router of its own)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def stop_process(proc: subprocess.Popen[bytes], timeout_s: float = 5.0) -> int:
    """SIGTERM, then SIGKILL if it does not exit in time; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def _quote(arg: str) -> str:
    # supervisord splits `command` with shlex; quote anything with spaces or quotes.
    if arg and all(c.isalnum() or c in "-_./:=,[]" for c in arg):
        return arg
    return "'" + arg.replace("'", "'\"'\"'") + "'"


def command_for(stack: StackFile, proc: ProcessSpec, overrides: Sequence[str]) -> list[str]:
    """The full command line of one process."""
    cmd = [sys.executable, "-m", proc.module]
    if proc.service:
        cmd += ["--config", stack.path, "--connect", stack.endpoint]
        cmd += [arg for o in overrides for arg in ("--set", o)]
    else:
        cmd += ["--listen", stack.endpoint]
    return cmd + list(proc.args)


def group_of(proc: ProcessSpec) -> tuple[str, int]:
    """supervisord's group of a process and the group's priority (lower starts earlier and
    stops later). supervisord stops one group at a time, each at least a second (its poll),
    so there are only three: the bus, what records it, and every service."""
    if not proc.service:
        return "bus", 1  # the router
    spec = graph.node(proc.name)
    if spec is not None and spec.reads_everything:
        return "recording", 5  # the recorder: up before, and down after, what it records
    return "services", 10  # started together, stopped together


def render_supervisord(
    stack: StackFile,
    run_dir: Path,
    overrides: Mapping[str, Sequence[str]],
    skip: frozenset[str] = frozenset(),
) -> str:
    """supervisord.conf text for `stack`; `overrides[name]` are `--set` values for a process,
    and the processes named in `skip` are left out."""
    logs = run_dir / "logs"
    sock = run_dir / "supervisor.sock"
    lines = [
        "[supervisord]",
        "nodaemon=true",
        f"logfile={run_dir / 'supervisord.log'}",
        f"pidfile={run_dir / 'supervisord.pid'}",
        f"childlogdir={logs}",
        "loglevel=info",
        "",
        "[unix_http_server]",
        f"file={sock}",
        "",
        "[supervisorctl]",
        f"serverurl=unix://{sock}",
        "",
        "[rpcinterface:supervisor]",
        "supervisor.rpcinterface_factory = supervisor.rpcinterface:make_main_rpcinterface",
        "",
    ]
    env = f'PYTHONUNBUFFERED="1",PYTHONPATH="{REPO_ROOT}"'
    procs = [p for p in stack.processes if p.enabled and p.name not in skip]
    groups: dict[tuple[str, int], list[str]] = {}
    for proc in procs:
        groups.setdefault(group_of(proc), []).append(proc.name)
    for (group, priority), names in groups.items():
        lines += [f"[group:{group}]", f"programs={','.join(names)}", f"priority={priority}", ""]
    for proc in procs:
        cmd = " ".join(_quote(a) for a in command_for(stack, proc, overrides.get(proc.name, ())))
        lines += [
            f"[program:{proc.name}]",
            f"command={cmd}",
            f"directory={REPO_ROOT}",
            "autostart=true",
            "autorestart=true",
            f"startsecs={proc.startsecs}",
            "startretries=20",
            "stopsignal=TERM",
            "stopwaitsecs=5",
            "killasgroup=true",
            "stopasgroup=true",
            "redirect_stderr=true",
            f"stdout_logfile={logs / (proc.name + '.log')}",
            "stdout_logfile_maxbytes=20MB",
            f"environment={env}",
            "",
        ]
    return "\n".join(lines)


def launch_record(
    stack: StackFile,
    overrides: Mapping[str, Sequence[str]],
    skip: frozenset[str] = frozenset(),
) -> dict[str, Any]:
    """How every process of `stack` is launched: per process its module and its arguments
    after `python -m <module>`, with the router endpoint written as `ENDPOINT_MARK`."""
    procs = []
    for proc in (p for p in stack.processes if p.enabled and p.name not in skip):
        args = command_for(stack, proc, overrides.get(proc.name, ()))[3:]
        procs.append(
            {
                "name": proc.name,
                "module": proc.module,
                "service": proc.service,
                "args": [ENDPOINT_MARK if a == stack.endpoint else a for a in args],
            }
        )
    return {
        "version": LAUNCH_VERSION,
        "endpoint": stack.endpoint,
        "cwd": str(REPO_ROOT),
        "processes": procs,
    }


class Stack:
    """One supervised stack; `with Stack(stack, run_dir) as s:` starts it and stops it."""

    def __init__(
        self,
        stack: StackFile,
        run_dir: Path,
        overrides: Mapping[str, Sequence[str]] | None = None,
        skip: Sequence[str] = (),
    ) -> None:
        self.stack = stack
        self.run_dir = run_dir
        self.overrides = dict(overrides or {})
        self.skip = frozenset(skip)
        self.conf_path = run_dir / "supervisord.conf"
        self.launch_path = run_dir / LAUNCH_NAME
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def services(self) -> list[str]:
        procs = self.stack.processes
        return [p.name for p in procs if p.enabled and p.service and p.name not in self.skip]

    def runtime(self) -> RuntimeConfig:
        robot = self.stack.tables.get("runtime", {}).get("robot", keys.DEFAULT_ROBOT)
        return RuntimeConfig(robot=robot, connect=(self.stack.endpoint,))

    def start(self) -> None:
        (self.run_dir / "logs").mkdir(parents=True, exist_ok=True)
        # Every process reads a copy of the stack file kept with the run, so the launch record
        # (`replay --verify`) still describes this run after deploy/stack.toml is edited.
        snapshot = self.run_dir / STACK_COPY_NAME
        if Path(self.stack.path).resolve() != snapshot.resolve():
            shutil.copyfile(self.stack.path, snapshot)
            self.stack = msgspec.structs.replace(self.stack, path=str(snapshot))
        self.conf_path.write_text(
            render_supervisord(self.stack, self.run_dir, self.overrides, self.skip)
        )
        record = launch_record(self.stack, self.overrides, self.skip)
        self.launch_path.write_text(json.dumps(record, indent=1) + "\n")
        log = (self.run_dir / "supervisord.out").open("wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "supervisor.supervisord", "-c", str(self.conf_path)],
            cwd=REPO_ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # Ctrl-C in a terminal reaches us, and we stop it cleanly
        )

    def rpc(self) -> Any:
        """supervisord's XML-RPC interface over its unix socket."""
        transport = SupervisorTransport(None, None, f"unix://{self.run_dir / 'supervisor.sock'}")
        return xmlrpc.client.ServerProxy("http://127.0.0.1", transport=transport)

    def pid_of(self, name: str) -> int:
        proc = next(p for p in self.stack.processes if p.name == name)
        info: dict[str, Any] = self.rpc().supervisor.getProcessInfo(f"{group_of(proc)[0]}:{name}")
        return int(info["pid"])

    def states(self) -> dict[str, str]:
        return {p["name"]: p["statename"] for p in self.rpc().supervisor.getAllProcessInfo()}

    def alive(self, timeout_s: float = 0.5) -> set[str]:
        """Services whose liveliness token is present."""
        rt = self.runtime()
        with open_session(rt) as session:
            replies = session.liveliness().get(keys.alive_pattern(rt.robot), timeout=timeout_s)
            return {keys.parse(str(r.ok.key_expr)).producer for r in replies if r.ok is not None}

    def wait_ready(self, timeout_s: float, services: Sequence[str] | None = None) -> None:
        """Block until every service's liveliness token is up; raise `StackError` otherwise."""
        want = set(services or self.services)
        deadline = time.monotonic() + timeout_s
        seen: set[str] = set()
        while time.monotonic() < deadline:
            if self.proc is not None and self.proc.poll() is not None:
                raise StackError(
                    f"supervisord exited with {self.proc.returncode}; "
                    f"see {self.run_dir / 'supervisord.log'}"
                )
            try:
                seen = self.alive()
            except Exception:  # the router may not listen yet
                seen = set()
            if want <= seen:
                return
            time.sleep(0.2)
        missing = ", ".join(sorted(want - seen))
        raise StackError(
            f"services not alive after {timeout_s:.0f} s: {missing} "
            f"(logs in {self.run_dir / 'logs'})"
        )

    def stop(self, timeout_s: float = 20.0) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()

    def __enter__(self) -> Stack:
        self.start()
        return self

    def __exit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()
