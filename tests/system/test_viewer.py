"""The Rerun view of a real mission as a user sees it: served, opened in headless Chromium.

A lockstep static-map office mission is recorded and converted to `.rrd`, served as
`make view` serves it (`services.viz.serve`: the file over HTTP, `rerun --serve-web` for the
viewer page), and opened in Debian's `chromium` (installed with apt-get when missing: the test
set-up brings what it needs) on its software rasteriser. The browser is driven over the
DevTools protocol on a pipe (`--remote-debugging-pipe`, no extra packages), with real waiting:
screenshots one after another until two in a row show the same map view with the grid, the
costs, the path, the robot and the goal by their colours (the view has settled), or
`DEADLINE_S` passes. Set FOOTPATH_SAVE_SCREENSHOT=1 to store the final screenshot as
docs/viewer.png. The browser part takes minutes (the viewer ingests the recording while it draws
every frame in software), so it runs only with FOOTPATH_BROWSER_TEST=1, which
`make test-slow` sets; the same mission's Foxglove export, checked against Foxglove's schemas,
runs in `make test`.
"""

from __future__ import annotations

import base64
import json
import os
import select
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from services.export import cli as export_cli
from services.stack.mission import MissionReport, run_mission
from services.viz import mapping
from services.viz.serve import Served
from tests.support import ROOT, free_port
from tests.unit.test_foxglove_export import fetch_official_schemas, read_back, validate

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1500)]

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
# Wall seconds for the page to load the recording and settle: minutes on the software
# rasteriser, many more when other work shares the cores.
DEADLINE_S = 900.0
# The map view in the default blueprint: the left 3/5 of the window above the events row,
# as fractions of the screenshot (x0, y0, x1, y1).
MAP_REGION = (0.005, 0.06, 0.59, 0.68)


def _hue(c: tuple[int, ...]) -> int:
    """OpenCV's hue (0..179) of an RGB colour."""
    px = np.array([[c[:3]]], np.uint8)
    return int(cv2.cvtColor(px, cv2.COLOR_RGB2HSV)[0, 0, 0])


# What must be drawn: pixels of each palette hue in the map region. By hue, not exact colour:
# the cost grid is drawn translucent over the occupancy image, and lines are anti-aliased.
EXPECTED: dict[str, tuple[int, int]] = {
    # name: (hue, least pixel count)
    "safety layer (costs)": (_hue(mapping.PURPLE), 5000),
    "obstacles": (_hue(mapping.RED), 300),
    "path": (_hue(mapping.PATH_GREEN), 150),
    "robot and trajectory": (_hue(mapping.ROBOT_BLUE), 100),
    "goal": (_hue(mapping.GOAL_ORANGE), 20),
}
HUE_TOL = 8  # of 180; the nearest palette hues (robot blue, cyan) are further apart
MIN_SATURATION = 90  # of 255: the faint graded-cost band and grey unknown cells are below it


def map_region(png: bytes) -> npt.NDArray[np.uint8]:
    """The map view's pixels (RGB) of a screenshot."""
    decoded = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert decoded is not None, "the screenshot is not a PNG"
    h, w, _ = decoded.shape
    x0, y0, x1, y1 = MAP_REGION
    return np.ascontiguousarray(decoded[int(y0 * h) : int(y1 * h), int(x0 * w) : int(x1 * w), ::-1])


def colour_counts(region: npt.NDArray[np.uint8]) -> dict[str, int]:
    """Pixels of each `EXPECTED` hue in a map region, and how many are not background."""
    hsv = cv2.cvtColor(region, cv2.COLOR_RGB2HSV).astype(int)
    hue, vivid = hsv[:, :, 0], (hsv[:, :, 1] >= MIN_SATURATION) & (hsv[:, :, 2] >= 60)
    counts = {}
    for name, (want, _least) in EXPECTED.items():
        d = np.abs(hue - want)
        d = np.minimum(d, 180 - d)  # hue is an angle: red sits at both ends
        counts[name] = int((vivid & (d <= HUE_TOL)).sum())
    background = np.array([255, 255, 255])  # the viewer's light theme behind an empty view
    counts["not background"] = int((np.abs(region.astype(int) - background).max(axis=2) > 20).sum())
    counts["pixels"] = region.shape[0] * region.shape[1]
    return counts


def missing(counts: dict[str, int]) -> list[str]:
    out = [n for n, (_h, least) in EXPECTED.items() if counts[n] < least]
    if counts["not background"] < 0.3 * counts["pixels"]:
        out.append("a non-blank map")
    return out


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


class DevToolsError(RuntimeError):
    """Chromium answered a DevTools call with an error."""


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
                    if "error" in reply:
                        raise DevToolsError(f"{method}: {reply['error']}")
                    return dict(reply["result"])
            ready, _, _ = select.select([self._from_r], [], [], max(0.0, end - time.monotonic()))
            assert ready, f"chromium did not answer {method} within {timeout_s} s"
            chunk = os.read(self._from_r, 1 << 20)
            assert chunk, "chromium closed its DevTools pipe"
            self._buf += chunk

    def screenshot(self, timeout_s: float = 60.0) -> bytes:
        end = time.monotonic() + timeout_s
        while True:
            try:
                data = self.call("Page.captureScreenshot", {"format": "png"}, self.session)
                return base64.b64decode(data["data"])
            except DevToolsError as exc:
                # Between a navigation's start and its commit there is no page to capture.
                if "Not attached to an active page" not in str(exc) or time.monotonic() > end:
                    raise
                time.sleep(0.5)

    def close(self) -> None:
        self.proc.kill()  # the browser's helper processes exit with it
        self.proc.wait(10)
        os.close(self._to_w)
        os.close(self._from_r)


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> MissionReport:
    run_dir = tmp_path_factory.mktemp("viewer_mission")
    report = run_mission("office", None, lockstep=True, map_mode="static", run_dir=run_dir)
    assert report.success, report.json()
    assert report.rrd and Path(report.rrd).is_file()
    return report


@pytest.fixture
def served(mission: MissionReport) -> Iterator[str]:
    """The mission's .rrd served as `make view` serves it; yields the viewer URL."""
    with Served(mission.rrd, port=free_port(), data_port=free_port()) as s:
        s.wait_ready()
        yield s.url


@pytest.mark.skipif(
    not os.environ.get("FOOTPATH_BROWSER_TEST"),
    reason="minutes on the software rasteriser: run by `make test-slow` (FOOTPATH_BROWSER_TEST=1)",
)
def test_the_map_view_shows_grid_path_robot_and_goal_in_a_real_browser(
    served: str, tmp_path: Path
) -> None:
    browser = Browser(_ensure_chromium(), tmp_path / "profile")
    previous: npt.NDArray[np.uint8] | None = None
    try:
        browser.call("Page.navigate", {"url": served}, browser.session)
        end = time.monotonic() + DEADLINE_S
        while True:
            # No sleep: a screenshot waits for the page's next frame, which is slow while the
            # viewer ingests the recording and quick once it has settled.
            png = browser.screenshot()
            region = map_region(png)
            counts = colour_counts(region)
            settled = previous is not None and np.array_equal(region, previous)
            if (settled and not missing(counts)) or time.monotonic() > end:
                break
            previous = region
    finally:
        browser.close()
    (tmp_path / "viewer.png").write_bytes(png)
    assert not missing(counts), (
        f"the map view lacks {missing(counts)} after {DEADLINE_S:.0f} s: {counts} "
        f"(screenshot {tmp_path / 'viewer.png'})"
    )
    assert settled, f"the map view still changed after {DEADLINE_S:.0f} s"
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
