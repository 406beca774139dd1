"""Fixtures shared by the system tests."""

from __future__ import annotations

import pytest

from services.stack.mission import MissionReport, run_mission


@pytest.fixture(scope="session")
def office_live_mission(tmp_path_factory: pytest.TempPathFactory) -> MissionReport:
    """One lockstep live-map A* mission on the office, recorded and converted to .rrd: the run
    whose recording is checked for every key, that the bit-exact test repeats and that replay
    --verify checks every service against (run once, it is the same run for all three)."""
    run_dir = tmp_path_factory.mktemp("office_live") / "run"
    return run_mission(
        "office",
        None,
        planner="astar",
        lockstep=True,
        map_mode="live",
        run_dir=run_dir,
        timeout_s=300,
        convert_rrd=True,
    )
