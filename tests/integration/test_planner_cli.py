"""`footpath plan`: stable JSON names, seed determinism across processes, scenarios, failures."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from services import cli
from tests.support import ROOT


def _plan_here(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, dict[str, Any]]:
    """The command in this process (cheap); `_plan` runs it as a separate process."""
    code = cli.main(["plan", *args, "--json"])
    return code, json.loads(capsys.readouterr().out)


def _plan(*args: str) -> tuple[int, dict[str, Any]]:
    proc = subprocess.run(
        [sys.executable, "-m", "services", "plan", *args, "--json"],
        check=False,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    return proc.returncode, json.loads(proc.stdout)


def _map(tmp_path: Path) -> Path:
    occ = np.zeros((60, 80), np.int8)  # 8 m x 6 m at 0.1 m
    occ[:45, 38:42] = 100  # a wall with a gap at the top
    path = tmp_path / "wall.npy"
    np.save(path, occ)
    return path


def test_single_query_json_and_seed_determinism(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    m = str(_map(tmp_path))
    common = ["--map", m, "--resolution", "0.1", "--start", "1,1", "--goal", "7,1"]
    code, astar = _plan_here(
        capsys, *common, "--planner", "astar", "--png", str(tmp_path / "a.png")
    )
    assert code == 0 and astar["status"] == "ok"
    for name in ("cost", "length_m", "waypoints", "planning_time_ms", "iterations"):
        assert name in astar
    assert astar["waypoints"][0] == [1.0, 1.0] and astar["waypoints"][-1] == [7.0, 1.0]
    assert astar["min_clearance_m"] > 0.0 and (tmp_path / "a.png").stat().st_size > 0
    # two separate processes with the same seed and iteration budget plan the same path
    runs = [
        _plan(
            *common,
            "--planner",
            "rrtstar",
            "--seed",
            "4",
            "--max-iterations",
            "3000",
            "--time-limit",
            "60",
        )
        for _ in range(2)
    ]
    assert all(code == 0 for code, _ in runs)
    assert runs[0][1]["waypoints"] == runs[1][1]["waypoints"]
    assert runs[0][1]["min_clearance_m"] >= 0.35


def test_failure_prints_status_and_exits_nonzero(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    m = str(_map(tmp_path))
    args = ("--map", m, "--resolution", "0.1", "--start", "1,1", "--goal", "4,1")
    code, out = _plan_here(capsys, *args)
    assert code == 1 and out["status"] == "goal_in_collision" and out["message"]


def test_scenarios_json(shared_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out = _plan_here(capsys, "--scen", str(shared_data / "movingai" / "arena.map.scen"))
    assert code == 0
    assert out["scenarios"] == out["matched"] == 160
    assert out["max_abs_error"] < 1e-4 and out["median_ms"] > 0
