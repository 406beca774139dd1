"""`services.viz.serve` (what `make view` runs headless): the file over HTTP, the viewer page.

A real `rerun --serve-web` is started on a small converted recording; the page answers, the
file is served with the CORS header the page's fetch needs (and nothing else is), the server
stays idle with the file loaded, and closing it leaves no process behind.
"""

from __future__ import annotations

import os
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from services.viz.convert import mcap_to_rrd
from services.viz.serve import Served
from services.viz.synthetic import MissionSpec, write_mission
from tests.support import free_port

CLK_TCK = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process and its reaped children."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return sum(int(f) for f in fields[11:15]) / CLK_TCK


def _descendants(pid: int) -> list[int]:
    out = []
    for task in Path("/proc").glob("[0-9]*"):
        try:
            ppid = int(task.joinpath("stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid == pid:
            child = int(task.name)
            out += [child, *_descendants(child)]
    return out


@pytest.fixture(scope="module")
def rrd(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("serve")
    m = write_mission(d / "run.mcap", MissionSpec(duration_s=2.0, grid_cells=60, circles=5))
    return Path(mcap_to_rrd(m.path, d / "run.rrd", progress=False).rrd_path)


def test_the_file_is_served_with_cors_the_page_answers_and_nothing_is_left(rrd: Path) -> None:
    with Served(rrd, port=free_port(), data_port=free_port()) as s:
        s.wait_ready()
        assert "?url=http%3A%2F%2F127.0.0.1%3A" in s.url
        with urllib.request.urlopen(s.data_url, timeout=10) as r:
            assert r.headers["Access-Control-Allow-Origin"] == "*"
            assert r.read() == rrd.read_bytes()
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(s.data_url.rsplit("/", 1)[0] + "/etc/passwd", timeout=10)
        assert err.value.code == 404
        procs = [s.proc.pid, *_descendants(s.proc.pid)]
        # Idle with the file named: no gRPC server spinning (rerun's, given a file, would).
        before = sum(_cpu_s(p) for p in procs)
        time.sleep(3.0)
        busy = sum(_cpu_s(p) for p in procs) - before
        assert busy < 0.6, f"rerun used {busy:.2f} CPU s in 3 s with no viewer"
    time.sleep(0.2)
    alive = [p for p in procs if Path(f"/proc/{p}").exists()]
    zombies = [p for p in alive if Path(f"/proc/{p}/stat").read_text().split()[2] == "Z"]
    assert alive == zombies, f"processes left running: {alive}"
