"""The `footpath` command: help on every subcommand, one-line errors for bad arguments."""

from __future__ import annotations

import subprocess
import sys

import pytest

from services.cli import build_parser
from tests.support import ROOT


def subcommands() -> list[str]:
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return sorted(action.choices)  # type: ignore[arg-type]


def footpath(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_top_level_help_lists_every_subcommand() -> None:
    out = footpath("--help")
    assert out.returncode == 0
    for name in subcommands():
        assert name in out.stdout


@pytest.mark.parametrize("name", subcommands())
def test_each_subcommand_has_help_and_a_one_line_error_for_a_bad_argument(name: str) -> None:
    helped = footpath(name, "--help")
    assert helped.returncode == 0 and "usage:" in helped.stdout
    bad = footpath(name, "--no-such-option")
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0
    # argparse names the unknown option, or first the required arguments still missing
    assert "no-such-option" in bad.stderr or "required" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_unknown_subcommand_is_one_line() -> None:
    out = footpath("teleport")
    assert out.returncode == 2 and out.stderr.strip().count("\n") == 0
