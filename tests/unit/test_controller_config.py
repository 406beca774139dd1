"""The controller's `[controller]` table: nested tables, overrides and clear errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.controller.node import ControllerConfig, main
from services.runtime.config import ConfigError, load_config


def test_nested_tables_and_overrides(tmp_path: Path) -> None:
    stack = tmp_path / "stack.toml"
    stack.write_text(
        "[controller]\n"
        'controller = "heading_pd"\n'
        "rate_hz = 10.0\n"
        "[controller.heading_pd]\n"
        "kp = 2.0\n"
        "[controller.gate]\n"
        "stop_cost = 254\n"
    )
    cfg = load_config(ControllerConfig, stack, ["pursuit.max_speed_mps=0.3"], table="controller")
    assert cfg.controller == "heading_pd" and cfg.rate_hz == 10.0
    assert cfg.heading_pd.kp == 2.0 and cfg.heading_pd.v0_mps == 0.4  # the rest are defaults
    assert cfg.gate.stop_cost == 254
    assert cfg.pursuit.max_speed_mps == 0.3
    assert cfg.follower().heading_pd == cfg.heading_pd


def test_bad_settings_name_the_field(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="stop_cost"):
        load_config(ControllerConfig, None, ["gate.stop_cost=300"], table="controller")
    with pytest.raises(ConfigError, match="bogus"):
        load_config(ControllerConfig, None, ["pursuit.bogus=1"], table="controller")
    with pytest.raises(ConfigError, match="controller"):
        load_config(ControllerConfig, None, ["controller=mpc"], table="controller")


def test_main_exits_2_on_a_bad_setting(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--set", "rate_hz=0"]) == 2
    assert "rate_hz must be positive" in capsys.readouterr().err
