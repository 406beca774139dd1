"""Runtime config loading (TOML + overrides into frozen structs) and the stack clock/timers."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

from services.runtime.clock import NS_PER_S, StackClock, Timer
from services.runtime.config import ConfigError, RuntimeConfig, load_config


class Gains(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    kp: float = 1.0
    kd: float = 0.1


class DemoConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    rate_hz: float = 20.0
    planner: str = "astar"
    gains: Gains = Gains()


def test_toml_table_and_overrides_load_into_a_frozen_config(tmp_path: Path) -> None:
    f = tmp_path / "stack.toml"
    f.write_text('[runtime]\nrobot = "r7"\n[demo]\nrate_hz = 10\n[demo.gains]\nkp = 2.5\n')
    cfg = load_config(DemoConfig, f, ["gains.kd=0.3", "planner=rrtstar"], table="demo")
    assert cfg == DemoConfig(rate_hz=10.0, planner="rrtstar", gains=Gains(kp=2.5, kd=0.3))
    with pytest.raises(AttributeError):
        cfg.rate_hz = 3.0  # type: ignore[misc]
    rt = load_config(RuntimeConfig, f, ['connect=["tcp/127.0.0.1:9"]'], table="runtime")
    assert rt.robot == "r7" and rt.connect == ("tcp/127.0.0.1:9",)


@pytest.mark.parametrize(
    ("text", "overrides", "fragment"),
    [
        ("[demo]\nrate_hz = 'fast'\n", [], "Expected `float`"),
        ("[demo]\nrte_hz = 1\n", [], "unknown field `rte_hz`"),
        ("[demo\n", [], "stack.toml"),
        ("", ["rate_hz"], "key=value"),
        ("", ["gains.kp=big"], "Expected `float`"),
    ],
)
def test_bad_config_is_a_config_error_naming_the_problem(
    tmp_path: Path, text: str, overrides: list[str], fragment: str
) -> None:
    f = tmp_path / "stack.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=fragment.replace("[", r"\[")):
        load_config(DemoConfig, f, overrides, table="demo")


def test_missing_config_file_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(DemoConfig, tmp_path / "nope.toml")


def test_clock_reads_wall_time_until_the_simulator_publishes_then_follows_it_exactly() -> None:
    clock = StackClock()
    assert not clock.is_sim and clock.now_ns() > 1_600_000_000 * NS_PER_S
    clock.update(5 * NS_PER_S)
    assert clock.is_sim and clock.now_ns() == 5 * NS_PER_S
    clock.update(4 * NS_PER_S)  # stale reading: ignored
    assert clock.now_ns() == 5 * NS_PER_S
    wall_only = StackClock(follow_sim=False)
    wall_only.update(5)
    assert not wall_only.is_sim


def test_timers_fire_once_per_period_of_stack_time_and_skip_missed_periods() -> None:
    clock = StackClock()
    fired: list[int] = []
    timer = Timer(NS_PER_S // 20, fired.append)
    clock.update(0)
    assert not timer.due(clock)  # first look phases the timer on the new source
    for step in range(1, 11):
        clock.update(step * NS_PER_S // 20)
        if timer.due(clock):
            timer.fire(clock)
    assert fired == [k * NS_PER_S // 20 for k in range(1, 11)]
    clock.update(20 * NS_PER_S)  # a long stall fires once, not a burst
    n = 0
    while timer.due(clock):
        timer.fire(clock)
        n += 1
    assert n == 1
