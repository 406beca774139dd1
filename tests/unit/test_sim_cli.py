"""`footpath worlds`: lists the shipped worlds, reports a broken world file by file and line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from services.cli import main


def test_worlds_check_lists_every_shipped_world(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["worlds", "--check", "--json", "office", "maze"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["world"] for r in rows] == ["office", "maze"]
    assert all(r["goal_reachable"] for r in rows)


def test_a_broken_world_file_fails_with_file_and_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "broken.toml"
    bad.write_text('[robot]\nx = 1.0\ny = 1.0\n[[box]]\ncenter = [2.0, "a"]\nsize = [1.0, 1.0]\n')
    assert main(["worlds", str(bad), "corridor"]) == 1
    captured = capsys.readouterr()
    assert f"{bad}:5:" in captured.err
    assert captured.out.startswith("corridor:")


def test_an_unreachable_goal_fails_the_check(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    walled = tmp_path / "walled.toml"
    walled.write_text(
        "[robot]\nx = 0.0\ny = 0.0\n[goal]\nx = 4.0\ny = 0.0\n"
        "[[wall]]\nstart = [2.0, -5.0]\nend = [2.0, 5.0]\n"
    )
    assert main(["worlds", "--check", str(walled)]) == 1
    assert "UNREACHABLE" in capsys.readouterr().out
