"""`python -m tests.bench [ROOM ...]`: run benchmark modules, write results and BENCHMARKS.md."""

from __future__ import annotations

import importlib
import sys
import time
from pathlib import Path

from tests.bench.harness import RESULTS_DIR, Report

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


def main(argv: list[str]) -> int:
    rooms = argv or sorted(p.stem.removeprefix("bench_") for p in HERE.glob("bench_*.py"))
    failed = []
    for room in rooms:
        module = importlib.import_module(f"tests.bench.bench_{room}")
        report = Report(room)
        t0 = time.perf_counter()
        print(f"[bench] {room} ...", flush=True)
        try:
            module.run(report)
        except Exception as exc:  # one failing room must not hide the others' figures
            failed.append(room)
            report.note(f"**Benchmark failed:** `{type(exc).__name__}: {exc}`")
        path = report.write()
        print(
            f"[bench] {room} done in {time.perf_counter() - t0:.1f} s -> {path.relative_to(ROOT)}",
            flush=True,
        )
    sections = [p.read_text() for p in sorted(RESULTS_DIR.glob("*.md"))]
    (ROOT / "BENCHMARKS.md").write_text(
        "# footpath benchmarks\n\nWritten by `make bench`; every ratio compares implementations "
        "measured side by side in the same run (ratio > 1 means footpath is faster).\n\n"
        + "\n".join(sections)
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
