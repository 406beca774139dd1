"""Configuration: a TOML file plus `--set key=value` overrides, validated into frozen Structs.

Every service describes its settings as a frozen `msgspec.Struct` with defaults. `load_config`
reads the TOML file (optional), applies dotted overrides (values parsed as TOML literals, so
`--set planner.weight=4` is an integer and `--set robot=r2` a string) and converts the result
strictly, so a typo or a wrong type is a `ConfigError` naming the file and the field. The
`[runtime]` table holds the settings every node shares (`RuntimeConfig`).

The `[robot]` table is the robot's body and limits (`proto.robot.RobotSpec`), the one place
they are given. `load_robot` reads it over Digit's defaults, a table at a time, so
`[robot.mounts.depth] z_m = 1.1` moves the depth camera up and keeps its pitch. A service
whose config has a `robot` field gets it from there (`load_config(..., robot=...)`); its own
table may not spell it.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, TypeVar

import msgspec

from proto.robot import DIGIT, RobotSpec

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_ZENOH_CONFIG = REPO_ROOT / "deploy" / "zenoh" / "session.json5"
DEFAULT_STACK = REPO_ROOT / "deploy" / "stack.toml"

C = TypeVar("C")


class ConfigError(ValueError):
    """A config file or override is missing, malformed or of the wrong type."""


class RuntimeConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Settings shared by every node."""

    robot: str = "digit"
    zenoh_config: str = str(DEFAULT_ZENOH_CONFIG)  # json5 session config
    mode: Literal["peer", "client"] = "client"
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)  # endpoints to connect to
    listen: tuple[str, ...] = ()  # endpoints to listen on (empty = none)
    clock: Literal["auto", "wall"] = "auto"  # auto: follow the simulator's clock when published
    diagnostics_period_s: float = 1.0  # wall seconds between diagnostics messages
    log_level: Literal["debug", "info", "warning", "error"] = "info"


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split `a.b=value` into (["a", "b"], value); the value is a TOML literal or a bare string."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like key=value")
    path, raw = text.split("=", 1)
    keys = [k.strip() for k in path.split(".")]
    if not all(keys):
        raise ConfigError(f"override {text!r} has an empty key")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # bare word: a string
    return keys, value


def _apply(tree: dict[str, Any], keys: Sequence[str], value: Any) -> None:
    node = tree
    for k in keys[:-1]:
        nxt = node.setdefault(k, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"cannot set {'.'.join(keys)}: {k!r} is not a table")
        node = nxt
    node[keys[-1]] = value


def read_toml(path: str | Path | None) -> dict[str, Any]:
    """The TOML file as a dict ({} for None); a missing or malformed file is a `ConfigError`."""
    if path is None:
        return {}
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file {p} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {p}: {exc}") from None


def convert(tp: type[C], tree: Mapping[str, Any], source: str = "config") -> C:
    """Strictly convert a dict into the config Struct `tp`, with a clear error."""
    try:
        return msgspec.convert(dict(tree), tp, strict=False)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def _merged(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """`base` with `over` laid on top, table by table (an inner table merges, a value replaces)."""
    out = dict(base)
    for k, v in over.items():
        b = out.get(k)
        out[k] = _merged(b, v) if isinstance(b, dict) and isinstance(v, dict) else v
    return out


def robot_from_table(table: Any, source: str = "config") -> RobotSpec:
    """The `RobotSpec` of a `[robot]` table (a dict), over Digit's defaults."""
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: [robot] must be a table")
    return convert(RobotSpec, _merged(msgspec.to_builtins(DIGIT), table), f"{source} [robot]")


def load_robot(path: str | Path | None = None, overrides: Sequence[str] = ()) -> RobotSpec:
    """The robot of `path`'s `[robot]` table plus overrides relative to it (`height_m=1.7`)."""
    tree = read_toml(path).get("robot", {})
    if not isinstance(tree, dict):
        raise ConfigError(f"{path}: [robot] must be a table")
    tree = dict(tree)
    for text in overrides:
        keys, value = parse_override(text)
        _apply(tree, keys, value)
    return robot_from_table(tree, str(path) if path else "overrides")


def stack_robot(path: str | Path = DEFAULT_STACK) -> RobotSpec:
    """The robot of the stack file, for the offline tools (`footpath map`, `plan`, `worlds`):
    they plan for the robot the stack runs. Digit's defaults when there is no such file."""
    return load_robot(path) if Path(path).exists() else DIGIT


def _has_robot_field(tp: type) -> bool:
    """Whether `tp` takes the robot's body (`[runtime] robot` is the robot's id, a string)."""
    if not (isinstance(tp, type) and issubclass(tp, msgspec.Struct)):
        return False
    return any(f.name == "robot" and f.type is RobotSpec for f in msgspec.structs.fields(tp))


def load_config(
    tp: type[C],
    path: str | Path | None = None,
    overrides: Sequence[str] = (),
    table: str | None = None,
    robot: RobotSpec | None = None,
) -> C:
    """Load `tp` from `path` (its `[table]` if given, else the top level) plus overrides.

    Overrides are dotted paths relative to the same table. When `tp` has a `robot` field it is
    `robot` (default: the file's `[robot]` table); the table itself may not set it.
    """
    tree = read_toml(path)
    if table is not None:
        sub = tree.get(table, {})
        if not isinstance(sub, dict):
            raise ConfigError(f"{path}: [{table}] must be a table")
        tree = dict(sub)
    else:
        tree = {k: v for k, v in tree.items() if k not in ("runtime", "robot")}
    for text in overrides:
        keys, value = parse_override(text)
        _apply(tree, keys, value)
    if _has_robot_field(tp):
        if "robot" in tree:
            where = f"[{table}]" if table else "the top level"
            raise ConfigError(
                f"{path or 'overrides'}: {where} sets 'robot', but the robot's figures live "
                "in the [robot] table (override them with --set robot.KEY=VALUE)"
            )
        tree["robot"] = msgspec.to_builtins(robot if robot is not None else load_robot(path))
    return convert(tp, tree, str(path) if path else "overrides")
