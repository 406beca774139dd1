"""The live Rerun bridge: subscribes to the stack's state and logs it with `RerunMapper`.

    python -m services.viz [--config STACK.toml] [--set rrd_path=runs/x.rrd]
                           [--set connect=rerun+http://127.0.0.1:9876/proxy]
                           [--set serve=true --set serve_port=9876]

Sinks (any combination, teed by one `RecordingStream`): save to `rrd_path`; stream to a running
viewer at `connect`; host a gRPC server on `serve_bind:serve_port` (loopback by default) that a
viewer joins with `rerun --connect rerun+http://127.0.0.1:PORT/proxy`. With no sink configured the
recording goes to `runs/viz_<UTC time>.rrd`.

The bridge only subscribes. Every key is a ring ("latest") subscription: the Zenoh threads only
copy payloads into a bounded ring, and decoding plus logging happen on the node's loop thread, so
when a sink is slow the oldest state frames are overwritten (and counted in diagnostics as
dropped) instead of queueing up. Time series (commands, controller status) get a deeper ring so
that a short stall loses no points; grids are re-logged only when they change. Besides the
mapping's `sim_time` and `step`, live rows carry Rerun's own wall-clock `log_time`.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import msgspec
import rerun as rr

from proto import keys
from proto.keys import Topic
from proto.messages import Message
from proto.robot import RobotSpec
from services.runtime.config import REPO_ROOT, ConfigError
from services.runtime.node import Node
from services.runtime.service import load_all, standard_parser
from services.viz.mapping import RerunMapper, blueprint

log = logging.getLogger("footpath.viz")

LOOPBACK = ("127.0.0.1", "::1", "localhost")

# State streams: only the newest frame matters. Series: keep a short history per drain.
STATE_TOPICS: tuple[Topic, ...] = (
    keys.GRID,
    keys.COSTMAP,
    keys.CIRCLES,
    keys.PATH,
    keys.FOOTSTEP_PLAN,
    keys.GOAL,
    keys.POSE,
    keys.SCAN,
    keys.GOTO,
    keys.WALKER,
    keys.PEOPLE,
)
# Series and events: commands, the followers' statuses (controller or the simulator's goto
# walker), contacts, footsteps (every touchdown is drawn).
SERIES_TOPICS: tuple[Topic, ...] = (
    keys.CMD_VEL,
    keys.CONTROLLER_STATUS,
    keys.GOTO_STATUS,
    keys.CONTACT,
    keys.FOOTSTEP,
)


class VizConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Settings of the `[viz]` table."""

    rrd_path: str = ""  # save the recording here ("" = no file unless no other sink)
    connect: str = ""  # viewer URL, e.g. rerun+http://127.0.0.1:9876/proxy ("" = none)
    serve: bool = False  # host a gRPC server for viewers to connect to
    serve_bind: str = "127.0.0.1"  # its address; anything but loopback needs allow_remote
    serve_port: int = 9876
    allow_remote: bool = False  # permit serve_bind outside loopback
    server_memory_limit: str = "256MiB"  # data the served recording keeps for late viewers
    application_id: str = "footpath"
    state_depth: int = 1  # ring depth of state streams (grids, pose, scan, ...)
    series_depth: int = 32  # ring depth of commands and controller status
    pose_depth: int = 16  # ring of the 100 Hz pose (feeds the measured series): 160 ms of stall
    robot: RobotSpec = msgspec.field(default_factory=RobotSpec)  # its footprint is drawn
    trajectory_step_m: float = 0.05  # travelled distance between trajectory segments
    flush_period_s: float = 1.0  # wall seconds between explicit flushes of the sinks


def default_rrd_path() -> Path:
    return REPO_ROOT / "runs" / time.strftime("viz_%Y%m%dT%H%M%SZ.rrd", time.gmtime())


def check_config(cfg: VizConfig) -> None:
    """Raise `ConfigError` naming the first bad setting of `cfg`."""
    if cfg.serve and cfg.serve_bind not in LOOPBACK and not cfg.allow_remote:
        raise ConfigError(
            f"viz.serve_bind={cfg.serve_bind!r} is not loopback; set viz.allow_remote=true "
            "to serve on other interfaces"
        )
    if cfg.serve and not 0 < cfg.serve_port < 65536:
        raise ConfigError(f"viz.serve_port={cfg.serve_port} is not a TCP port")
    if cfg.connect and not cfg.connect.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        raise ConfigError(
            f"viz.connect={cfg.connect!r} must be a rerun:// or rerun+http(s):// URL "
            "ending in /proxy"
        )
    for name in ("state_depth", "series_depth", "pose_depth"):
        if getattr(cfg, name) < 1:
            raise ConfigError(f"viz.{name} must be at least 1, got {getattr(cfg, name)}")
    if not cfg.flush_period_s > 0:
        raise ConfigError(f"viz.flush_period_s must be positive, got {cfg.flush_period_s}")


def make_sinks(cfg: VizConfig) -> list[Any]:
    """The Rerun sinks `cfg` asks for; a `ConfigError` names a bad setting."""
    check_config(cfg)
    sinks: list[Any] = []
    if cfg.serve:
        sinks.append(
            rr.GrpcServerSink(
                bind_ip=cfg.serve_bind,
                port=cfg.serve_port,
                server_memory_limit=cfg.server_memory_limit,
            )
        )
    if cfg.connect:
        sinks.append(rr.GrpcSink(cfg.connect))
    rrd = cfg.rrd_path
    if rrd or not sinks:
        path = Path(rrd) if rrd else default_rrd_path()
        path.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(path))
    return sinks


class Bridge:
    """Wires a Node's subscriptions to a `RerunMapper`; a context manager owning the stream."""

    def __init__(self, node: Node, cfg: VizConfig, sinks: Sequence[Any] | None = None) -> None:
        check_config(cfg)
        self.node = node
        self.cfg = cfg
        self.rec = rr.RecordingStream(cfg.application_id)
        self.rec.set_sinks(*(sinks if sinks is not None else make_sinks(cfg)))
        self.rec.send_blueprint(blueprint(node.robot))
        self.mapper = RerunMapper(
            self.rec,
            node.robot,
            footprint_radius_m=cfg.robot.footprint_radius_m,
            sole_m=(cfg.robot.envelope.sole_length_m, cfg.robot.envelope.sole_width_m),
            trajectory_step_m=cfg.trajectory_step_m,
        )
        self.subscriptions = []
        for topic in STATE_TOPICS + SERIES_TOPICS:
            if topic in SERIES_TOPICS:
                depth = cfg.series_depth
            elif topic == keys.POSE:
                depth = cfg.pose_depth
            else:
                depth = cfg.state_depth
            # Latched producers (maps, paths) answer a fetch, so a late bridge draws them at once.
            fetch = topic in (keys.GRID, keys.COSTMAP, keys.CIRCLES, keys.PATH, keys.GOAL)
            self.subscriptions.append(
                node.subscribe(
                    topic, self._on_message, mode="latest", depth=depth, fetch_latest=fetch
                )
            )
        node.every(cfg.flush_period_s, self._flush, wall=True)
        self._closed = False

    def _on_message(self, msg: Message, key: str) -> None:
        self.mapper.log(key, msg)

    def _flush(self, now_ns: int) -> None:
        self.rec.flush(timeout_sec=0.0)
        stats = self.mapper.stats
        self.node.values["logged"] = float(sum(stats.logged.values()))
        self.node.values["unchanged_grids_skipped"] = float(stats.unchanged_skipped)
        self.node.values["dropped"] = float(sum(s.dropped for s in self.subscriptions))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            # Bounded: a viewer that went away must not keep the bridge from exiting.
            self.rec.flush(timeout_sec=2.0)
        except Exception as exc:  # rerun raises a plain RuntimeError on timeout
            log.warning("viz: flushing the Rerun sinks did not finish: %s", exc)
        self.rec.disconnect()

    def __enter__(self) -> Bridge:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def setup(node: Node, cfg: VizConfig) -> Bridge:
    """Start the bridge on `node` (the caller closes it, or `main` does)."""
    return Bridge(node, cfg)


def main(argv: Sequence[str] | None = None) -> int:
    """Like `service_main`, but the bridge's sinks are flushed and closed after the loop ends."""
    args = standard_parser("viz", __doc__ or "").parse_args(argv)
    try:
        cfg, rt = load_all("viz", VizConfig, args)
        check_config(cfg)  # before opening a session, so a typo fails at once
        with Node("viz", rt) as node, setup(node, cfg):
            node.spin()
    except ConfigError as exc:
        print(f"viz: error: {exc}", file=sys.stderr)
        return 2
    return 0
