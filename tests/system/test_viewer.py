"""The Rerun view of a real mission as a user sees it: served, opened in headless Chromium.

A lockstep office mission is recorded and converted to `.rrd`, served with
`rerun --serve-web` on loopback, and opened in Debian's `chromium` (installed with apt-get when
missing: the test set-up brings what it needs) on its software rasteriser. The browser is driven
over the DevTools protocol on a pipe (`--remote-debugging-pipe`, no extra packages), with real
waiting: a screenshot every `POLL_S` until the map view shows the grid, the path, the robot and
the goal by their colours, or `DEADLINE_S` passes. Set FOOTPATH_SAVE_SCREENSHOT=1 to store the
final screenshot as docs/viewer.png. The browser part is slow (minutes on a 2-core machine), so
it runs only with FOOTPATH_BROWSER_TEST=1, which `make test-slow` sets; the Foxglove export of
the same mission runs in `make test`.
"""

from __future__ import annotations

import base64
import json
import os
import select
import shutil
import subprocess
import time
import urllib.parse
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from services.export import cli as export_cli
from services.stack.mission import MissionReport, run_mission
from services.viz import mapping
from tests.support import ROOT, free_port
from tests.unit.test_foxglove_export import fetch_official_schemas, read_back, validate

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1200)]

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
    "--disable-gpu-watchdog",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)
WIDTH, HEIGHT = 1600, 1000  # CSS pixels of the page
POLL_S = 20.0  # wall seconds between screenshots
DEADLINE_S = 600.0  # the software rasteriser ingests a 7 MB recording in minutes
# The map view in the default blueprint: the left 3/5 of the window above the events row,
# as fractions of the screenshot (x0, y0, x1, y1).
MAP_REGION = (0.005, 0.06, 0.59, 0.68)


def _rgb(c: tuple[int, ...]) -> tuple[int, int, int]:
    return c[0], c[1], c[2]


# What must be drawn (pixel counts in the map region within a tolerance of the palette).
EXPECTED: dict[str, tuple[tuple[int, int, int], int, int]] = {
    # name: (colour, tolerance per channel, least pixel count)
    "safety layer (grid)": (_rgb(mapping.PURPLE), 50, 5000),
    "obstacles (grid)": (_rgb(mapping.RED), 60, 300),
    "path": (_rgb(mapping.PATH_GREEN), 45, 150),
    "robot and trajectory": (_rgb(mapping.ROBOT_BLUE), 45, 40),
    "goal": (_rgb(mapping.GOAL_ORANGE), 45, 20),
}


def _ensure_chromium() -> str:
    found = shutil.which("chromium")
    if found:
        return found
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        pytest.skip("no chromium, and no root apt-get to install it (apt-get install chromium)")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    subprocess.run(["apt-get", "update", "-qq"], check=True, env=env, timeout=600)
    subprocess.run(
        ["apt-get", "install", "-y", "-qq", "chromium"], check=True, env=env, timeout=900
    )
    found = shutil.which("chromium")
    assert found, "apt-get installed chromium but it is not on PATH"
    return found


class Browser:
    """Headless Chromium driven over the DevTools protocol on a pipe (fds 3 and 4)."""

    def __init__(self, exe: str, profile: Path) -> None:
        to_r, self._to_w = os.pipe()
        self._from_r, from_w = os.pipe()

        def child() -> None:  # put the pipe ends where --remote-debugging-pipe expects them
            a, b = os.dup(to_r), os.dup(from_w)
            os.dup2(a, 3)
            os.dup2(b, 4)

        # preexec_fn only duplicates descriptors (async-signal-safe), so threads do not matter.
        self.proc = subprocess.Popen(
            [exe, *CHROMIUM_FLAGS, "--remote-debugging-pipe", f"--user-data-dir={profile}",
             f"--window-size={WIDTH},{HEIGHT}", "about:blank"],
            preexec_fn=child, close_fds=False,  # noqa: PLW1509
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        os.close(to_r)
        os.close(from_w)
        self._buf = b""
        self._id = 0
        target = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        self.session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})[
            "sessionId"
        ]
        self.call(
            "Emulation.setDeviceMetricsOverride",
            {"width": WIDTH, "height": HEIGHT, "deviceScaleFactor": 1, "mobile": False},
            self.session,
        )

    def call(
        self,
        method: str,
        params: dict[str, Any],
        session: str | None = None,
        timeout_s: float = 180.0,
    ) -> dict[str, Any]:
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self._to_w, json.dumps(msg).encode() + b"\0")
        end = time.monotonic() + timeout_s
        while True:
            while b"\0" in self._buf:
                line, self._buf = self._buf.split(b"\0", 1)
                reply = json.loads(line)
                if reply.get("id") == self._id:
                    assert "error" not in reply, f"{method}: {reply['error']}"
                    return dict(reply["result"])
            ready, _, _ = select.select([self._from_r], [], [], max(0.0, end - time.monotonic()))
            assert ready, f"chromium did not answer {method} within {timeout_s} s"
            chunk = os.read(self._from_r, 1 << 20)
            assert chunk, "chromium closed its DevTools pipe"
            self._buf += chunk

    def screenshot(self) -> bytes:
        data = self.call("Page.captureScreenshot", {"format": "png"}, self.session)["data"]
        return base64.b64decode(data)

    def close(self) -> None:
        self.proc.kill()  # the browser's helper processes exit with it
        self.proc.wait(10)
        os.close(self._to_w)
        os.close(self._from_r)


def colour_counts(png: bytes) -> dict[str, int]:
    """Pixels of each `EXPECTED` colour inside the map region of a screenshot."""
    decoded = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert decoded is not None, "the screenshot is not a PNG"
    img = decoded[:, :, ::-1].astype(int)
    h, w, _ = img.shape
    x0, y0, x1, y1 = MAP_REGION
    region = img[int(y0 * h) : int(y1 * h), int(x0 * w) : int(x1 * w)]
    counts = {}
    for name, (rgb, tol, _least) in EXPECTED.items():
        counts[name] = int((np.abs(region - np.array(rgb)).max(axis=2) <= tol).sum())
    background = np.array([255, 255, 255])  # the viewer's light theme behind an empty view
    counts["not background"] = int((np.abs(region - background).max(axis=2) > 20).sum())
    counts["pixels"] = region.shape[0] * region.shape[1]
    return counts


def missing(counts: dict[str, int]) -> list[str]:
    out = [n for n, (_c, _t, least) in EXPECTED.items() if counts[n] < least]
    if counts["not background"] < 0.3 * counts["pixels"]:
        out.append("a non-blank map")
    return out


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> MissionReport:
    run_dir = tmp_path_factory.mktemp("viewer_mission")
    report = run_mission("office", None, lockstep=True, map_mode="static", run_dir=run_dir)
    assert report.success, report.json()
    assert report.rrd and Path(report.rrd).is_file()
    return report


@pytest.fixture
def served(mission: MissionReport) -> Iterator[str]:
    """The mission's .rrd served by `rerun --serve-web`; yields the viewer URL."""
    grpc, web = free_port(), free_port()
    rerun = ROOT / ".venv" / "bin" / "rerun"
    exe = str(rerun) if rerun.exists() else "rerun"
    proc = subprocess.Popen(
        [exe, "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc),
         "--web-viewer-port", str(web), str(mission.rrd)],
        start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        end = time.monotonic() + 60
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=5) as r:
                    if r.status == 200:
                        break
            except OSError:
                pass
            assert proc.poll() is None, "rerun --serve-web exited"
            assert time.monotonic() < end, "the web viewer did not come up in 60 s"
            time.sleep(0.5)
        source = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc}/proxy", safe="")
        yield f"http://127.0.0.1:{web}/?url={source}"
    finally:
        # The server ignores SIGTERM (its wrapper passes it on, the binary does not stop).
        os.killpg(proc.pid, 9)
        proc.wait(10)


@pytest.mark.skipif(
    not os.environ.get("FOOTPATH_BROWSER_TEST"),
    reason="minutes on the software rasteriser: run by `make test-slow` (FOOTPATH_BROWSER_TEST=1)",
)
def test_the_map_view_shows_grid_path_robot_and_goal_in_a_real_browser(
    served: str, tmp_path: Path
) -> None:
    browser = Browser(_ensure_chromium(), tmp_path / "profile")
    try:
        browser.call("Page.navigate", {"url": served}, browser.session)
        end = time.monotonic() + DEADLINE_S
        while True:
            time.sleep(POLL_S)
            png = browser.screenshot()
            counts = colour_counts(png)
            if not missing(counts) or time.monotonic() > end:
                break
    finally:
        browser.close()
    (tmp_path / "viewer.png").write_bytes(png)
    assert not missing(counts), (
        f"the map view lacks {missing(counts)} after {DEADLINE_S:.0f} s: {counts} "
        f"(screenshot {tmp_path / 'viewer.png'})"
    )
    if os.environ.get("FOOTPATH_SAVE_SCREENSHOT"):
        (ROOT / "docs").mkdir(exist_ok=True)
        (ROOT / "docs" / "viewer.png").write_bytes(png)


def test_foxglove_export_of_the_mission_is_valid(mission: MissionReport, tmp_path: Path) -> None:
    official = fetch_official_schemas()
    out = tmp_path / "foxglove.mcap"
    stats = export_cli.export_foxglove(mission.mcap, out, progress=False)
    got = read_back(out)
    assert len(got) == stats.foxglove_total
    for _topic, name, _encoding, message in got:
        validate(official, name, message)
    kinds = {name for _t, name, _e, _m in got}
    want = {"Grid", "FrameTransforms", "PoseInFrame", "PosesInFrame", "SceneUpdate", "LaserScan"}
    assert {f"foxglove.{k}" for k in want} <= kinds
