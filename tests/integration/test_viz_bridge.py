"""The live Rerun bridge with real Zenoh sessions and a real `python -m services.viz` process."""

from __future__ import annotations

import signal
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pyarrow as pa  # type: ignore[import-untyped]
import rerun as rr
import rerun.chunk as rrc

from proto import codec, keys
from proto.arrays import Array
from proto.messages import (
    Diagnostics,
    Header,
    OccupancyGrid,
    Odometry,
    Pose2D,
    VelocityCommand,
)
from proto.messages import Path as PathMsg
from services.runtime.config import RuntimeConfig
from services.runtime.node import Node
from services.viz import mapping
from services.viz.node import Bridge, VizConfig
from tests import support
from tests.unit.test_viz_mapping import read_rrd


def grid(k: int, n: int = 50) -> OccupancyGrid:
    g = np.zeros((n, n), np.int8)
    g[k % n, :] = 100
    return OccupancyGrid(
        header=Header(stamp_ns=1 + k),
        resolution_m=0.1,
        origin=Pose2D(x=-2.0, y=-2.0),
        data=Array.from_numpy(g, dtype="|i1"),
    )


def viz_process(endpoint: str, *sets: str) -> subprocess.Popen[bytes]:
    args = [
        "-m",
        "services.viz",
        "--connect",
        endpoint,
        "--set",
        "runtime.diagnostics_period_s=0.2",
    ]
    for s in sets:
        args += ["--set", s]
    return support.python_process(args)


def test_bridge_process_logs_the_live_stream_to_rrd(runtime: RuntimeConfig, tmp_path: Path) -> None:
    out = tmp_path / "live.rrd"
    proc = viz_process(runtime.connect[0], f'rrd_path="{out}"')
    diags: list[Diagnostics] = []
    sent_stamps: list[int] = []
    try:
        with Node("tester", runtime) as node:
            node.subscribe(keys.diagnostics("viz"), lambda m, k: diags.append(m), mode="queue")
            poses = node.publisher(keys.POSE)
            grids = node.publisher(keys.GRID)
            paths = node.publisher(keys.PATH)
            cmds = node.publisher(keys.CMD_VEL)
            pose_key = keys.POSE.key(runtime.robot)

            def received(key: str) -> int:
                return diags[-1].received.get(key, 0) if diags else 0

            # The bridge subscribes after its liveliness token appears: publish until it hears.
            k = 0
            deadline = time.monotonic() + 20
            while received(pose_key) == 0:
                assert time.monotonic() < deadline, "the bridge never received a pose"
                stamp = 1_000_000 + k
                poses.put(
                    Odometry(header=Header(stamp_ns=stamp), x=0.01 * k, vx=0.3, y=0.0, yaw=0.0)
                )
                sent_stamps.append(stamp)
                k += 1
                node.spin_once(0.02)
            for i in range(100):  # 1 s of pose at ~100 Hz
                stamp = 2_000_000_000 + i * 10_000_000
                poses.put(
                    Odometry(header=Header(stamp_ns=stamp), x=0.01 * i, y=1.0, vx=0.5, yaw=0.0)
                )
                sent_stamps.append(stamp)
                if i % 10 == 0:
                    cmds.put(VelocityCommand(header=Header(stamp_ns=stamp), vx=0.5))
                node.spin_once(0.01)
            for g in (grid(1), grid(1), grid(1), grid(2)):  # two distinct grids
                grids.put(g)
                node.spin_once(0.05)
            wps = Array.from_numpy(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 1.0]]))
            paths.put(PathMsg(header=Header(stamp_ns=3_000_000_000), waypoints=wps))
            grid_key = keys.GRID.key(runtime.robot)
            path_key = keys.PATH.key(runtime.robot)
            node.spin(
                until=lambda: received(grid_key) >= 2 and received(path_key) >= 1,
                timeout_s=15,
            )
            assert received(grid_key) >= 2, diags[-1] if diags else "no diagnostics"
    finally:
        code = support.stop_process(proc)
    log = proc.stdout.read().decode() if proc.stdout else ""
    assert code == 0, log
    got = read_rrd(out)
    p = mapping.EntityPaths(runtime.robot)
    pose_rows = got[p.pose]["Points2D:positions"]
    assert 0 < pose_rows <= len(sent_stamps)
    assert got[p.velocity("vx", "measured")]["Scalars:scalars"] == pose_rows
    assert 1 <= got[p.velocity("vx", "commanded")]["Scalars:scalars"] <= 10
    # identical grids are logged once; the ring may also drop a repeat before it is drawn
    assert got[p.occupancy]["Image:buffer"] == 2
    assert got[p.path]["LineStrips2D:strips"] == 1
    # rows are on the senders' clock: every logged stamp is one that was sent
    logged: list[int] = []
    for chunk in rrc.RrdReader(out).stream():
        if chunk.entity_path == p.pose and not chunk.is_static:
            b = chunk.to_record_batch()
            logged += b.column(b.schema.names.index("sim_time")).cast(pa.int64()).to_pylist()
    assert set(logged) <= set(sent_stamps)
    assert rrc.RrdReader(out).blueprints()


def test_slow_sink_drops_state_frames_instead_of_queueing(
    runtime: RuntimeConfig, tmp_path: Path
) -> None:
    out = tmp_path / "slow.rrd"
    cfg = VizConfig(rrd_path=str(out))
    # A robot of its own: the router keeps the latest grid of the tests before, which the
    # bridge would fetch and draw as well.
    runtime = support.runtime_for(runtime.connect[0], robot="slowsink")
    with Node("viz", runtime) as viz, Bridge(viz, cfg, sinks=[rr.FileSink(out)]) as bridge:
        sub = next(s for s in bridge.subscriptions if s.key_expr == keys.GRID.key(runtime.robot))
        with Node("mapper", runtime) as mapper:
            pub = mapper.publisher(keys.GRID)

            def heard_one() -> bool:
                # Until the bridge's subscription is matched, frames go nowhere.
                pub.put(grid(0))
                return len(sub._buf) > 0

            support.wait_for(heard_one, 10, "a first grid at the bridge")
            viz.spin_once(0.0)
            first = bridge.mapper.stats.logged.get(sub.key_expr, 0)
            assert first == 1
            # 30 distinct frames arrive while the bridge's loop is busy (not spinning)
            before = sub.dropped
            for k in range(1, 31):
                pub.put(grid(k))

            def newest_buffered() -> bool:
                return bool(sub._buf) and (
                    codec.decode_as(OccupancyGrid, sub._buf[-1][1]).header.stamp_ns == 31
                )

            support.wait_for(newest_buffered, 10, "the 30th frame in the ring")
            assert len(sub._buf) == 1  # a ring of one: the older 29 were overwritten
            assert sub.dropped - before >= 29
            viz.spin_once(0.0)
        logged = bridge.mapper.stats.logged.get(sub.key_expr, 0) - first
        assert logged == 1  # only the newest frame was drawn
        assert sub.latest is not None and sub.latest.header.stamp_ns == 31
    got = read_rrd(out)
    assert got[mapping.EntityPaths(runtime.robot).occupancy]["Image:buffer"] == 2


def listening_addresses(port: int) -> set[str]:
    """Local IPv4 addresses with a listening TCP socket on `port` (from /proc/net/tcp)."""
    found: set[str] = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, hexport = local.rsplit(":", 1)
            if int(hexport, 16) == port and state == "0A":  # LISTEN
                found.add(addr)
    return found


def test_serve_sink_listens_on_loopback_only(runtime: RuntimeConfig) -> None:
    port = support.free_port()
    proc = viz_process(runtime.connect[0], "serve=true", f"serve_port={port}")
    try:

        def up() -> bool:
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", port)) == 0

        support.wait_for(up, 20, f"viz gRPC server on port {port}")
        assert listening_addresses(port) == {"0100007F"}  # 127.0.0.1, nothing else
    finally:
        code = support.stop_process(proc)
    assert code == 0


def test_non_loopback_serve_is_refused_before_connecting() -> None:
    proc = support.python_process(
        ["-m", "services.viz", "--set", "serve=true", "--set", 'serve_bind="0.0.0.0"']
    )
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 2
    assert b"serve_bind" in out and b"allow_remote" in out


def rerun_binary() -> Path:
    import rerun_cli  # type: ignore[import-untyped]  # the binary shipped with rerun-sdk

    return Path(rerun_cli.__file__).parent / "rerun"


def test_connect_sink_streams_to_a_running_rerun_server(
    runtime: RuntimeConfig, tmp_path: Path
) -> None:
    port = support.free_port()
    saved = tmp_path / "saved.rrd"
    before = set((support.ROOT / "runs").glob("viz_*.rrd"))
    server = subprocess.Popen(
        [str(rerun_binary()), "--bind", "127.0.0.1", "--port", str(port), "--save", str(saved)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:

        def up() -> bool:
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", port)) == 0

        support.wait_for(up, 20, "rerun --save server")
        viz = viz_process(runtime.connect[0], f'connect="rerun+http://127.0.0.1:{port}/proxy"')
        try:
            with Node("tester", runtime) as node:
                poses = node.publisher(keys.POSE)
                p = mapping.EntityPaths(runtime.robot)

                def drawn() -> bool:
                    poses.put(Odometry(header=Header(stamp_ns=7), x=1.0, y=0.0, yaw=0.0))
                    node.spin_once(0.05)
                    try:
                        return read_rrd(saved)[p.pose]["Points2D:positions"] > 0
                    except Exception:  # the file is still being written
                        return False

                support.wait_for(drawn, 30, "a pose streamed through the server to its file")
        finally:
            assert support.stop_process(viz) == 0
    finally:
        server.send_signal(signal.SIGINT)
        try:
            server.wait(5)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
    # a connect sink alone writes no local file (the default one goes to runs/viz_*.rrd)
    assert set((support.ROOT / "runs").glob("viz_*.rrd")) == before
