"""Benchmark harness: warm-up, repeats, median/min/max, ratios against a named peer.

A benchmark module `tests/bench/bench_<room>.py` defines `run(report: Report) -> None`; it times
callables with `measure`, and adds tables comparing ours with a peer measured in the same run
(`ratio`). `python -m tests.bench [ROOM ...]` runs them and writes `tests/bench/results/<room>.md`
plus the combined `BENCHMARKS.md` at the repo root, with the machine noted.
"""

from __future__ import annotations

import glob
import os
import platform
import shutil
import statistics
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

RESULTS_DIR = Path(__file__).resolve().parent / "results"
NATIVE_DIR = Path(__file__).resolve().parent / "native"  # C++ peers; built into build/ (ignored)


@dataclass(frozen=True)
class Stats:
    """Wall times of repeated runs, in seconds."""

    samples: tuple[float, ...]

    @property
    def median(self) -> float:
        return statistics.median(self.samples)

    @property
    def min(self) -> float:
        return min(self.samples)

    @property
    def max(self) -> float:
        return max(self.samples)

    def ms(self) -> str:
        """`median (min–max) ms`."""
        return f"{self.median * 1e3:.3f} ({self.min * 1e3:.3f}–{self.max * 1e3:.3f})"


def measure(
    fn: Callable[[], Any], repeat: int = 7, warmup: int = 1, max_seconds: float = 30.0
) -> Stats:
    """Time `fn()` `repeat` times after `warmup` untimed calls (stops early past `max_seconds`)."""
    for _ in range(warmup):
        fn()
    samples: list[float] = []
    t_end = time.perf_counter() + max_seconds
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
        if time.perf_counter() > t_end and len(samples) >= 3:
            break
    return Stats(tuple(samples))


def ratio(ours: Stats, peer: Stats) -> str:
    """How many times faster ours is than the peer (median ÷ median), e.g. `3.2×`."""
    return f"{peer.median / ours.median:.2f}×"


def machine() -> str:
    load = os.getloadavg()
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"{time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}; {os.cpu_count()} CPUs ({cpu}); "
        f"Python {platform.python_version()}; "
        f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"
    )


@dataclass
class Report:
    """Markdown sections written by one benchmark module."""

    room: str
    parts: list[str] = field(default_factory=list)

    def heading(self, text: str) -> None:
        self.parts.append(f"### {text}\n")

    def note(self, text: str) -> None:
        self.parts.append(text.strip() + "\n")

    def table(self, headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
        lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
        lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
        self.parts.append("\n".join(lines) + "\n")

    def markdown(self) -> str:
        return f"## {self.room}\n\nMeasured {machine()}.\n\n" + "\n".join(self.parts)

    def write(self) -> Path:
        RESULTS_DIR.mkdir(parents=True, exist_ok=True)
        out = RESULTS_DIR / f"{self.room}.md"
        out.write_text(self.markdown())
        return out


def apt_install(packages: Sequence[str]) -> None:
    """Install Debian packages a native peer needs (root only; the bench's set-up step)."""
    if os.geteuid() != 0:
        raise RuntimeError(f"native peer needs {' '.join(packages)}: apt-get install them as root")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    subprocess.run(
        ["apt-get", "install", "-y", "--no-install-recommends", *packages],
        check=True,
        env=env,
        stdout=subprocess.DEVNULL,
    )


def native_ompl_peer() -> tuple[Path, str]:
    """The compiled `native/ompl_peer.cpp` (built on first use or when the source changed)
    and the version of Debian's OMPL it links (libompl-dev, installed via apt-get if absent)."""
    if shutil.which("g++") is None or not glob.glob("/usr/include/ompl-*/ompl"):
        apt_install(["g++", "libompl-dev"])
    include = sorted(glob.glob("/usr/include/ompl-*"))[-1]
    version = (
        subprocess.run(
            ["dpkg-query", "-W", "-f=${Version}", "libompl-dev"],
            check=False,
            capture_output=True,
            text=True,
        ).stdout.strip()
        or Path(include).name
    )
    src = NATIVE_DIR / "ompl_peer.cpp"
    exe = NATIVE_DIR / "build" / "ompl_peer"
    if not exe.exists() or exe.stat().st_mtime < src.stat().st_mtime:
        exe.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(
            [
                "g++",
                "-O2",
                "-std=c++17",
                f"-I{include}",
                "-I/usr/include/eigen3",
                str(src),
                "-o",
                str(exe),
                "-lompl",
            ],
            check=True,
        )
    return exe, version
