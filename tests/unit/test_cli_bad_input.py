"""Bad input from users: every command exits non-zero with one line naming the problem."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.support import ROOT, SHARED_DATA

ARENA = SHARED_DATA / "movingai" / "arena.map"


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("bad")
    (d / "bad.yaml").write_text("image: nothere.pgm\nresolution: abc\n")
    (d / "noimage.yaml").write_text("image: nothere.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    (d / "rows.map").write_text("type octile\nheight 2\nwidth 3\nmap\n...\n..\n")
    (d / "bad.toml").write_text("[robot]\nx = 'one'\n")
    (d / "bad.mcap").write_bytes(bytes(range(256)) * 2)  # not an MCAP file at all
    return d


CASES = [
    (["map", "/nonexistent.yaml"], "no such map file"),
    (["map", "{bad}/bad.yaml"], "resolution"),
    (["map", "{bad}/noimage.yaml"], "nothere.pgm"),
    (["map", "{bad}/rows.map"], "row"),
    (["plan", "--map", "/nonexistent.map", "--start", "0,0", "--goal", "1,1"], "no such map file"),
    (
        ["plan", "--map", "{arena}", "--start", "1,1", "--goal", "2,2", "--planner", "teleport"],
        "invalid choice: 'teleport'",
    ),
    (["plan", "--map", "{arena}", "--start", "nan,0", "--goal", "1,1"], "finite"),
    (["mission", "--world", "/nonexistent.toml"], "no such world file"),
    (["mission", "--world", "{bad}/bad.toml"], "bad.toml:2"),
    (["mission", "--planner", "nope"], "invalid choice: 'nope'"),
    (["mission", "--goal", "1"], "X,Y"),
    (["goal", "abc", "1"], "abc"),
    (["goal", "1", "inf"], "finite"),
    (["replay", "/nonexistent.mcap"], "no such recording"),
    (["replay", "{bad}/bad.mcap", "--speed", "-3"], "speed"),
    (["info", "/nonexistent.mcap"], "no such recording"),
    (["info", "{bad}/bad.mcap"], "bad.mcap"),
    (["worlds", "--check", "{bad}/bad.toml"], "bad.toml:2"),
    (["status", "--wait", "x"], "wait"),
]


@pytest.mark.parametrize(
    ("args", "fragment"), CASES, ids=[" ".join(a[:2]) + f" #{i}" for i, (a, _) in enumerate(CASES)]
)
def test_bad_input_exits_non_zero_with_one_clear_line(
    args: list[str], fragment: str, bad_files: Path
) -> None:
    if any("{arena}" in a for a in args) and not ARENA.exists():
        pytest.skip(f"shared data {ARENA} is absent")
    argv = [a.format(bad=bad_files, arena=ARENA) for a in args]
    out = subprocess.run(
        [sys.executable, "-m", "services", *argv],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    text = (out.stderr + out.stdout).strip()
    assert out.returncode != 0, text
    assert "Traceback" not in text
    assert len(text.splitlines()) == 1, text
    assert fragment in text, text
