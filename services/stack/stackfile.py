"""The stack definition: one TOML file (`deploy/stack.toml`) listing the processes and their config.

The `[stack]` table says where the router listens and where runs are written; each
`[[process]]` entry names a service and the module that runs it; every service reads its own
`[<name>]` table and the shared `[runtime]` and `[robot]` tables from the same file
(`--config`); a bad `[robot]` table stops `load_stack`, before any process starts. A launch can
override any of it (`StackOverrides`), which is how `footpath mission` picks a world or lockstep
without editing the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import msgspec

from services.runtime.config import (
    DEFAULT_STACK,
    REPO_ROOT,
    ConfigError,
    convert,
    read_toml,
    robot_from_table,
)

__all__ = ["DEFAULT_STACK", "ProcessSpec", "StackFile", "StackSettings", "load_stack"]


class ProcessSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One supervised process."""

    name: str  # service name = its config table = its liveliness token
    module: str  # `python -m <module>`
    args: tuple[str, ...] = ()  # extra arguments after the standard ones
    service: bool = True  # a footpath service (takes --config/--connect); the router is not
    enabled: bool = True
    startsecs: int = 1  # seconds a process must stay up to count as started


class StackSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The `[stack]` table."""

    host: str = "127.0.0.1"
    port: int = 7447  # router port on `host`
    run_dir: str = "runs"  # recordings, converted .rrd files and logs, relative to the repo
    world: str = "office"  # simulator world name (sim/worlds) or file
    send_default_goal: bool = True  # `make up` sends the world's default goal once ready
    ready_timeout_s: float = 60.0


class StackFile(msgspec.Struct, frozen=True, kw_only=True):
    path: str
    stack: StackSettings
    processes: tuple[ProcessSpec, ...]
    tables: dict[str, Any]  # the raw file, for the services' own tables

    @property
    def endpoint(self) -> str:
        return f"tcp/{self.stack.host}:{self.stack.port}"

    def process(self, name: str) -> ProcessSpec:
        for p in self.processes:
            if p.name == name:
                return p
        raise ConfigError(f"{self.path}: no process named {name!r}")

    def run_dir(self) -> Path:
        p = Path(self.stack.run_dir)
        return p if p.is_absolute() else REPO_ROOT / p


def load_stack(path: str | Path = DEFAULT_STACK) -> StackFile:
    """Read and check a stack file; a problem is a `ConfigError` naming the file."""
    tree = read_toml(path)
    stack = convert(StackSettings, tree.get("stack", {}), f"{path} [stack]")
    robot_from_table(tree.get("robot", {}), str(path))  # a bad [robot] stops the launch here
    raw = tree.get("process", [])
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{path}: needs at least one [[process]] entry")
    procs = tuple(
        convert(ProcessSpec, p, f"{path} [[process]] #{i + 1}") for i, p in enumerate(raw)
    )
    names = [p.name for p in procs]
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: duplicate process names in {names}")
    return StackFile(path=str(path), stack=stack, processes=procs, tables=tree)
