"""`Node`: what every footpath service stands on.

A node owns one Zenoh session and a single-threaded loop. Zenoh callback threads only copy the
raw payload into a per-subscription buffer and wake the loop; decoding, handlers, timers and
query handling all run on the loop's thread, so services need no locks and a slow handler never
stalls the session (an undrained Zenoh FIFO channel would freeze it, see ecosystem notes).

- `subscribe(topic, handler, mode="latest")`: ring buffer of `depth` samples for state streams
  (older samples are dropped and counted); `mode="queue"` keeps up to `depth` samples in order
  for commands and streams that must not be thinned.
- `publisher(topic)`: a latched topic (declared in `proto.keys`) also answers queries on its
  key with the last message, so a late joiner can `fetch` the latest map or path at once
  (`subscribe(..., fetch_latest=True)`).
- Decode failures are counted per key, logged once per key with the reason, and never raised.
- One liveliness token per running service; `Diagnostics` at 1 Hz (rates, counters, errors).
- The clock follows the simulator's `Clock` messages when published, wall time otherwise;
  `every(period_s, fn)` runs timers on it.
- A lockstep participant (declared in `proto.graph`) takes the simulator's steps by the rules
  of `services.runtime.lockstep`: while the simulator names it, every sample is held and
  handed to its handler only when a step releases it; the step then sets the clock, runs the
  timers and is acknowledged on the node's `ack` topic (a pipelined participant answers before
  it takes the samples in). Services need not know of it.
- SIGINT/SIGTERM stop the loop; leaving the `with` block undeclares everything and closes the
  session, so the process exits 0 within a fraction of a second.
"""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from types import FrameType
from typing import Any, Generic, Literal, TypeVar

import msgspec
import zenoh

from proto import codec, graph, keys
from proto.keys import Service, Topic
from proto.messages import Clock, Diagnostics, Header, LockstepStep, Message
from services.runtime.clock import NS_PER_S, StackClock, Timer
from services.runtime.config import ConfigError, RuntimeConfig
from services.runtime.lockstep import Gate, release_order

M = TypeVar("M", bound=Message)
R = TypeVar("R", bound=Message)

log = logging.getLogger("footpath")

Handler = Callable[[M, str], None]  # (message, key)
RawHandler = Callable[[str, bytes, str, int], None]  # (key, payload, encoding, receive wall ns)
Mode = Literal["latest", "queue"]


_PRIORITY: dict[str, zenoh.Priority] = {
    "data_high": zenoh.Priority.DATA_HIGH,
    "data": zenoh.Priority.DATA,
    "data_low": zenoh.Priority.DATA_LOW,
}


class RequestError(RuntimeError):
    """A request to a queryable failed: no reply in time, or the service answered with an error."""


def open_session(rt: RuntimeConfig) -> zenoh.Session:
    """Open a Zenoh session from `rt.zenoh_config` with mode and endpoints from `rt`."""
    try:
        conf = zenoh.Config.from_file(rt.zenoh_config)
    except Exception as exc:  # zenoh raises ZError for unreadable or malformed files
        raise ConfigError(f"zenoh config {rt.zenoh_config}: {exc}") from None
    conf.insert_json5("mode", json.dumps(rt.mode))
    conf.insert_json5("connect/endpoints", json.dumps(list(rt.connect)))
    conf.insert_json5("listen/endpoints", json.dumps(list(rt.listen)))
    try:
        return zenoh.open(conf)
    except Exception as exc:
        where = f"{rt.mode}, connect={list(rt.connect)}, listen={list(rt.listen)}"
        raise ConfigError(f"cannot open a zenoh session ({where}): {exc}") from None


@dataclass
class _Counters:
    received: dict[str, int] = field(default_factory=dict)
    published: dict[str, int] = field(default_factory=dict)
    decode_errors: dict[str, int] = field(default_factory=dict)
    handler_errors: int = 0

    @staticmethod
    def bump(table: dict[str, int], key: str, n: int = 1) -> None:
        table[key] = table.get(key, 0) + n


class Subscription(Generic[M]):
    """A typed subscription whose samples are decoded and handled on the node's loop."""

    def __init__(
        self,
        node: Node,
        key_expr: str,
        tp: type[M] | None,
        handler: Handler[M] | None,
        mode: Mode,
        depth: int,
    ) -> None:
        self.key_expr = key_expr
        self.type = tp
        self.handler = handler
        self.mode = mode
        self.depth = depth
        self.latest: M | None = None
        self.latest_key: str | None = None
        self._node = node
        # Unbounded: a lockstep participant must not lose a held sample, so the ring's depth
        # is kept by trimming (`_on_sample`) only while the node is not holding.
        self._buf: deque[tuple[str, bytes]] = deque()
        self._held: list[tuple[str, int, Any]] = []  # lockstep: (key, seq, message) not yet due
        self.clocked = True  # False: handled on arrival even in lockstep (the steps themselves)
        self.latched = False  # its topic is latched (the bus keeps the last sample)
        self._overflow = 0  # written by the Zenoh thread in queue mode
        self._arrived = 0  # written by the Zenoh thread
        self._processed = 0
        self._zsub: Any = None

    def _on_sample(self, sample: zenoh.Sample) -> None:  # Zenoh thread: copy and wake, nothing else
        self._arrived += 1
        if self.mode == "queue" and len(self._buf) >= self.depth:
            self._overflow += 1
        else:
            self._buf.append((str(sample.key_expr), sample.payload.to_bytes()))
            if self.mode == "latest" and not self._node._holding:
                while len(self._buf) > self.depth:
                    try:
                        self._buf.popleft()
                    except IndexError:  # the loop thread drained it meanwhile
                        break
        self._node._wake.set()

    def _push(self, key: str, payload: bytes) -> None:
        self._arrived += 1
        self._buf.append((key, payload))
        self._node._wake.set()

    def _drain(self) -> int:
        n = 0
        node = self._node
        while True:
            try:
                key, payload = self._buf.popleft()
            except IndexError:
                break
            n += 1
            _Counters.bump(node._counters.received, key)
            try:
                msg = (
                    codec.decode_as(self.type, payload, key)
                    if self.type is not None
                    else codec.decode(key, payload)
                )
            except codec.ProtoDecodeError as exc:
                node._decode_failed(key, exc.reason)
                continue
            gate = node._gate
            if gate is not None and self.clocked:
                header = getattr(msg, "header", None)
                gate.seen(key, int(header.seq) if header is not None else 0)
            if gate is not None and gate.participant and self.clocked:
                header = getattr(msg, "header", None)
                seq = int(header.seq) if header is not None else 0
                gate.note(key, seq)
                self._held.append((key, seq, msg))
                continue
            self._handle(msg, key)
        self._processed += n
        return n

    def _handle(self, msg: Any, key: str) -> None:
        self.latest, self.latest_key = msg, key
        if self.handler is not None:
            self._node._call(self.handler, msg, key)

    def _take_held(self, gate: Gate | None) -> list[tuple[str, int, Any]]:
        """The held samples a step releases (all of them when `gate` is None), in arrival
        order; a ring keeps only its newest `depth` per key, as it would have on arrival."""
        if not self._held:
            return []
        take: list[tuple[str, int, Any]] = []
        keep: list[tuple[str, int, Any]] = []
        if gate is None:
            take, self._held = self._held, []
        else:
            for item in self._held:
                (take if gate.releases(item[0], item[1]) else keep).append(item)
            self._held = keep
        if self.mode == "latest" and len(take) > self.depth:
            take = take[-self.depth :]
        return take

    @property
    def dropped(self) -> int:
        """Samples lost: overwritten in the ring, or refused by a full queue."""
        if self.mode == "queue":
            return self._overflow
        return max(0, self._arrived - self._processed - len(self._buf))

    def undeclare(self) -> None:
        if self._zsub is not None:
            self._zsub.undeclare()
            self._zsub = None


class RawSubscription:
    """Untyped samples (key, payload, encoding) in arrival order, e.g. for the recorder."""

    def __init__(self, node: Node, key_expr: str, handler: RawHandler, depth: int) -> None:
        self.key_expr = key_expr
        self.handler = handler
        self.depth = depth
        self._node = node
        self._buf: deque[tuple[str, bytes, str, int]] = deque()
        self.overflow = 0
        self._zsub: Any = None

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if len(self._buf) >= self.depth:
            self.overflow += 1
        else:
            self._buf.append(
                (
                    str(sample.key_expr),
                    sample.payload.to_bytes(),
                    str(sample.encoding),
                    time.time_ns(),
                )
            )
        self._node._wake.set()

    def _drain(self) -> int:
        n = 0
        while self._buf:
            key, payload, enc, t = self._buf.popleft()
            n += 1
            self._node._call_raw(self.handler, key, payload, enc, t)
        return n

    def undeclare(self) -> None:
        if self._zsub is not None:
            self._zsub.undeclare()
            self._zsub = None


def _stamp_of(msg: Any) -> int:
    header = getattr(msg, "header", None)
    return int(header.stamp_ns) if header is not None else 0


def _newest_per_key(replies: list[tuple[str, bytes]], tp: type | None) -> list[tuple[str, bytes]]:
    """Of several answers per key (the publisher's own and the router's store), the newest.

    Replies that do not decode are kept as well, so the subscription counts them as bad.
    """
    if tp is None:
        return replies
    best: dict[str, tuple[int, bytes]] = {}
    bad: list[tuple[str, bytes]] = []
    for key, payload in replies:
        try:
            stamp = _stamp_of(codec.decode_as(tp, payload, key))
        except codec.ProtoDecodeError:
            bad.append((key, payload))
            continue
        if key not in best or stamp > best[key][0]:
            best[key] = (stamp, payload)
    return bad + [(k, p) for k, (_, p) in best.items()]


class Publisher(Generic[M]):
    """Publishes one topic; stamps `header.seq` (and `stamp_ns` when 0) on every message."""

    def __init__(
        self, node: Node, topic: Topic, *, latched: bool, express: bool, drop: bool
    ) -> None:
        self.topic = topic
        self.key = topic.key(node.robot)
        self._node = node
        self._seq = 0
        self._lock = threading.Lock()
        self._encoding = zenoh.Encoding(codec.encoding_for(topic.type))
        self._pub = node.session.declare_publisher(
            self.key,
            encoding=self._encoding,
            congestion_control=zenoh.CongestionControl.DROP
            if drop
            else zenoh.CongestionControl.BLOCK,
            priority=_PRIORITY[topic.priority],
            express=express,
        )
        self.last_payload: bytes | None = None
        self.last: M | None = None
        self._qbl: Any = (
            node.session.declare_queryable(self.key, self._on_query) if latched else None
        )

    def _on_query(self, query: zenoh.Query) -> None:
        payload = self.last_payload
        if payload is not None:
            query.reply(self.key, payload, encoding=self._encoding)

    def put(self, msg: M) -> M:
        """Stamp and publish `msg`; returns the message as sent."""
        with self._lock:
            header: Header | None = getattr(msg, "header", None)
            if header is not None:
                stamp = header.stamp_ns or self._node.clock.now_ns()
                msg = msgspec.structs.replace(
                    msg, header=msgspec.structs.replace(header, seq=self._seq, stamp_ns=stamp)
                )
            self._seq += 1
            payload = codec.encode(msg)
            self._pub.put(payload)
            self.last_payload, self.last = payload, msg
        _Counters.bump(self._node._counters.published, self.key)
        return msg

    @property
    def has_subscribers(self) -> bool:
        """True once some subscriber matches this publisher's key."""
        status: Any = self._pub.matching_status  # the stub says bool; it is a MatchingStatus
        return bool(status.matching)

    def undeclare(self) -> None:
        if self._qbl is not None:
            self._qbl.undeclare()
            self._qbl = None
        self._pub.undeclare()


@dataclass
class _Served:
    service: Service
    handler: Callable[[Any], Message]
    pending: deque[zenoh.Query] = field(default_factory=deque)
    qbl: Any = None


class Node:
    """One service's connection to the bus; use as a context manager."""

    def __init__(
        self, service: str, runtime: RuntimeConfig | None = None, *, own_clock: bool = False
    ) -> None:
        self.service = keys.check_chunk(service, "service")
        self.runtime = runtime or RuntimeConfig()
        self.robot = keys.check_chunk(self.runtime.robot, "robot")
        self.clock = StackClock(follow_sim=own_clock or self.runtime.clock == "auto")
        self.values: dict[str, float] = {}  # service-specific figures for diagnostics
        self.level: Literal["ok", "warn", "error"] = "ok"
        self.status_message = ""
        self._own_clock = own_clock
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._counters = _Counters()
        self._logged_keys: set[str] = set()
        self._subs: list[Subscription[Any]] = []
        self._raw: list[RawSubscription] = []
        self._pubs: list[Publisher[Any]] = []
        self._served: list[_Served] = []
        self._timers: list[Timer] = []
        self._wall_timers: list[Timer] = []
        self._wall_clock = StackClock(follow_sim=False)
        self._started_wall = time.monotonic()
        self._session: zenoh.Session | None = None
        self._token: Any = None
        self._old_handlers: dict[int, Any] = {}
        self._diag_pub: Publisher[Diagnostics] | None = None
        self._last_diag = (time.monotonic(), dict[str, int](), dict[str, int]())
        timeout = graph.lockstep_timeout_s(self.service)
        self._gate: Gate | None = Gate(self.service) if timeout > 0.0 else None
        self._pipelined = graph.lockstep_pipelined(self.service)
        self._ack_pub: Publisher[Any] | None = None

    # ---------------------------------------------------------------- lifecycle
    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError("the node is not open: use it as a context manager")
        return self._session

    def __enter__(self) -> Node:
        logging.basicConfig(
            level=self.runtime.log_level.upper(),
            format=f"%(asctime)s {self.service} %(levelname)s %(message)s",
        )
        self._session = open_session(self.runtime)
        self._token = self.session.liveliness().declare_token(
            keys.alive_key(self.robot, self.service)
        )
        if self.clock._follow_sim and not self._own_clock:
            self.subscribe(keys.CLOCK, self._on_clock, mode="latest")
            if self._gate is not None:
                steps = self.subscribe(keys.STEP, self._on_step, mode="queue")
                steps.clocked = False
                self._ack_pub = self.publisher(keys.ack(self.service))
        # Diagnostics are a periodic snapshot (the next one supersedes a lost one), so they
        # drop rather than block when a link backs up: a blocking put would hold the service's
        # loop behind a congested link.
        self._diag_pub = self.publisher(keys.diagnostics(self.service), drop=True)
        self._wall_timers.append(
            Timer(int(self.runtime.diagnostics_period_s * NS_PER_S), self._publish_diagnostics)
        )
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old_handlers[sig] = signal.signal(sig, self._on_signal)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for sig, old in self._old_handlers.items():
            signal.signal(sig, old)
        self._old_handlers.clear()
        if self._session is None:
            return
        for s in self._subs:
            s.undeclare()
        for r in self._raw:
            r.undeclare()
        for srv in self._served:
            if srv.qbl is not None:
                srv.qbl.undeclare()
            srv.pending.clear()
        for p in self._pubs:
            p.undeclare()
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        self._session.close()
        self._session = None

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.stop()

    def stop(self) -> None:
        """Ask the loop to return (safe from any thread or a signal handler)."""
        self._stop.set()
        self._wake.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    # ---------------------------------------------------------------- wiring
    def publisher(
        self,
        topic: Topic,
        *,
        latched: bool | None = None,
        express: bool = False,
        drop: bool = False,
    ) -> Publisher[Any]:
        """A publisher of `topic`; `latched` defaults to the topic's declaration. A declared
        service may only publish what `proto.graph` lists for it (`GraphError`)."""
        graph.check_publish(self.service, topic)
        pub: Publisher[Any] = Publisher(
            self,
            topic,
            latched=topic.latched if latched is None else latched,
            express=express,
            drop=drop,
        )
        self._pubs.append(pub)
        return pub

    def subscribe(
        self,
        topic: Topic,
        handler: Handler[Any] | None = None,
        *,
        mode: Mode = "latest",
        depth: int | None = None,
        fetch_latest: bool = False,
        robot: str | None = None,
    ) -> Subscription[Any]:
        """Subscribe to `topic` of `robot` (default: this node's robot); a declared service
        may only read what `proto.graph` lists for it (`GraphError`)."""
        graph.check_read(self.service, topic)
        key = topic.key(robot or self.robot)
        sub: Subscription[Any] = Subscription(
            self, key, topic.type, handler, mode, depth or (1 if mode == "latest" else 10_000)
        )
        sub.latched = topic.latched
        sub._zsub = self.session.declare_subscriber(key, sub._on_sample)
        self._subs.append(sub)
        if fetch_latest:
            threading.Thread(
                target=self._fetch_into, args=(sub,), daemon=True, name=f"fetch {key}"
            ).start()
        return sub

    def subscribe_raw(
        self, key_expr: str, handler: RawHandler, *, depth: int = 1_000_000
    ) -> RawSubscription:
        """Every sample on `key_expr`, undecoded, in order (up to `depth` buffered)."""
        raw = RawSubscription(self, key_expr, handler, depth)
        raw._zsub = self.session.declare_subscriber(key_expr, raw._on_sample)
        self._raw.append(raw)
        return raw

    def _fetch_into(self, sub: Subscription[Any]) -> None:
        try:
            replies = self._replies(sub.key_expr, 2.0)
        except Exception as exc:  # the session may close while the query is in flight
            log.debug("fetch of %s ended: %s", sub.key_expr, exc)
            return
        for key, payload in _newest_per_key(replies, sub.type):
            sub._push(key, payload)

    def _replies(self, key_expr: str, timeout_s: float) -> list[tuple[str, bytes]]:
        return [
            (str(r.ok.key_expr), r.ok.payload.to_bytes())
            for r in self.session.get(key_expr, timeout=timeout_s)
            if r.ok is not None
        ]

    def fetch(self, topic: Topic, timeout_s: float = 2.0, robot: str | None = None) -> Any | None:
        """Blocking query for a latched topic's latest message (None if nobody answered)."""
        graph.check_read(self.service, topic)
        key = topic.key(robot or self.robot)
        best: Any | None = None
        for k, payload in self._replies(key, timeout_s):
            try:
                msg = codec.decode_as(topic.type, payload, k)
            except codec.ProtoDecodeError as exc:
                self._decode_failed(k, exc.reason)
                continue
            if best is None or _stamp_of(msg) > _stamp_of(best):
                best = msg
        return best

    def serve(self, service: Service, handler: Callable[[Any], Message]) -> None:
        """Answer queries on `service` with `handler(request) -> reply`, run on the loop."""
        graph.check_serve(self.service, service)
        srv = _Served(service, handler)

        def on_query(query: zenoh.Query) -> None:
            srv.pending.append(query)
            self._wake.set()

        srv.qbl = self.session.declare_queryable(service.key(self.robot), on_query)
        self._served.append(srv)

    def request(
        self, service: Service, req: Message, timeout_s: float = 5.0, robot: str | None = None
    ) -> Any:
        """Send `req` to a queryable and return its decoded reply; raise `RequestError`."""
        key = service.key(robot or self.robot)
        for reply in self.session.get(key, payload=codec.encode(req), timeout=timeout_s):
            if reply.ok is not None:
                try:
                    return codec.decode_as(service.reply, reply.ok.payload.to_bytes(), key)
                except codec.ProtoDecodeError as exc:
                    raise RequestError(str(exc)) from None
            reason = reply.err.payload.to_string() if reply.err is not None else "empty reply"
            raise RequestError(f"{key}: {reason}")
        raise RequestError(f"{key}: no reply within {timeout_s} s (is the service running?)")

    def every(
        self, period_s: float, callback: Callable[[int], None], *, wall: bool = False
    ) -> Timer:
        """Call `callback(now_ns)` every `period_s` on the stack clock (or wall clock)."""
        if not period_s > 0:
            raise ValueError(f"timer period must be positive, got {period_s}")
        timer = Timer(int(period_s * NS_PER_S), callback)
        (self._wall_timers if wall else self._timers).append(timer)
        return timer

    # ---------------------------------------------------------------- loop
    def spin(self, until: Callable[[], bool] | None = None, timeout_s: float | None = None) -> bool:
        """Run the loop until stopped, `until()` is true, or `timeout_s` (wall) passes.

        Returns True if `until` became true (or the node was stopped without `until`).
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self._stop.is_set():
            self.spin_once(self._wait_s(deadline))
            if until is not None and until():
                return True
            if deadline is not None and time.monotonic() >= deadline:
                return False
        return until is None

    def spin_once(self, timeout_s: float = 0.1) -> None:
        """Wait up to `timeout_s` for work, then handle samples, queries and timers."""
        if timeout_s > 0:
            self._wake.wait(timeout_s)
        self._wake.clear()
        for raw in self._raw:
            raw._drain()
        for sub in self._subs:
            sub._drain()
        self._take_step()
        for srv in self._served:
            while srv.pending:
                self._answer(srv, srv.pending.popleft())
        for timers, clock in ((self._timers, self.clock), (self._wall_timers, self._wall_clock)):
            for t in timers:
                if t.due(clock):
                    self._call_timer(t, clock)

    def _wait_s(self, deadline: float | None) -> float:
        wait = 0.1
        for t in self._timers:
            w = t.wall_wait_s(self.clock)
            if w is not None:
                wait = min(wait, w)
        for t in self._wall_timers:
            w = t.wall_wait_s(self._wall_clock)
            if w is not None:
                wait = min(wait, w)
        if deadline is not None:
            wait = min(wait, max(0.0, deadline - time.monotonic()))
        return wait

    # ---------------------------------------------------------------- lockstep
    @property
    def _holding(self) -> bool:
        return self._gate is not None and self._gate.participant

    def lockstep_hold(self, hold: bool) -> None:
        """Keep back (or let go) this participant's answer to the next step: the simulator
        waits meanwhile (the mission runner holds its join until its goal is out)."""
        if self._gate is not None:
            self._gate.ack_ready = not hold
            self._wake.set()

    def lockstep_leave(self) -> None:
        """Leave the lockstep barrier with the next answer: later steps do not wait for us."""
        if self._gate is not None:
            self._gate.leave = True
            self._wake.set()

    @property
    def in_lockstep(self) -> bool:
        """Whether this node takes the simulator's lockstep steps now: a step has released
        every sample of its instant, so nothing more is worth waiting for."""
        return self._holding

    @property
    def lockstep_pending(self) -> int | None:
        """The lockstep step this participant has received and not yet taken, if any."""
        g = self._gate
        return g.pending.step if g is not None and g.pending is not None else None

    @property
    def lockstep_step(self) -> int | None:
        """The last lockstep step this node took (None: none yet, or not a participant)."""
        return self._gate.done if self._gate is not None else None

    def _on_step(self, msg: LockstepStep, key: str) -> None:
        gate = self._gate
        if gate is None:
            return
        again = gate.on_step(msg, time.monotonic())
        if again is not None and self._ack_pub is not None:
            self._ack_pub.put(again)  # the simulator has not had our answer: send it again

    def outputs(self) -> dict[str, int]:
        """Per key this node publishes (its diagnostics and answers aside), its last seq."""
        return {p.key: p._seq - 1 for p in self._pubs if p.topic.name not in graph.FAMILIES}

    def _take_step(self) -> None:
        gate = self._gate
        if gate is None:
            return
        if not gate.participant:
            # No longer named (left, or the run is over): what was held is handed on now.
            self._dispatch([(s, item) for s in self._subs for item in s._take_held(None)])
            return
        subscribed = [s.key_expr for s in self._subs if s.clocked]
        latched = {s.key_expr for s in self._subs if s.clocked and s.latched}
        if not gate.ready(subscribed, time.monotonic(), latched):
            return
        step = gate.pending
        assert step is not None
        self.clock.update(step.header.stamp_ns)
        released = [(s, item) for s in self._subs for item in s._take_held(gate)]
        if self._pipelined:  # answer first, work beside the simulator (`proto.graph`)
            self._acknowledge(gate)
        self._dispatch(released)
        for t in self._timers:
            if t.due(self.clock):
                self._call_timer(t, self.clock)
        if not self._pipelined:
            self._acknowledge(gate)

    def _acknowledge(self, gate: Gate) -> None:
        ack = gate.finish(self.outputs())
        if self._ack_pub is not None:
            self._ack_pub.put(ack)

    def _dispatch(self, items: list[tuple[Subscription[Any], tuple[str, int, Any]]]) -> None:
        items.sort(key=lambda si: release_order(si[1][0], si[1][1]))
        for sub, (key, _seq, msg) in items:
            sub._handle(msg, key)

    # ---------------------------------------------------------------- internals
    def _on_clock(self, msg: Clock, key: str) -> None:
        self.clock.update(msg.header.stamp_ns)

    def _decode_failed(self, key: str, reason: str) -> None:
        _Counters.bump(self._counters.decode_errors, key)
        if key not in self._logged_keys:
            self._logged_keys.add(key)
            log.warning(
                "dropping undecodable sample on %s: %s (further ones on this key are only counted)",
                key,
                reason,
            )

    def _call(self, handler: Handler[Any], msg: Message, key: str) -> None:
        try:
            handler(msg, key)
        except Exception:
            self._counters.handler_errors += 1
            log.exception("handler for %s failed", key)

    def _call_raw(self, handler: RawHandler, key: str, payload: bytes, enc: str, t: int) -> None:
        try:
            handler(key, payload, enc, t)
        except Exception:
            self._counters.handler_errors += 1
            log.exception("raw handler for %s failed", key)

    def _call_timer(self, timer: Timer, clock: StackClock) -> None:
        try:
            timer.fire(clock)
        except Exception:
            self._counters.handler_errors += 1
            log.exception("timer callback failed")

    def _answer(self, srv: _Served, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            req = codec.decode_as(srv.service.request, payload, key)
        except codec.ProtoDecodeError as exc:
            self._decode_failed(key, exc.reason)
            query.reply_err(exc.reason)
            return
        try:
            reply = srv.handler(req)
        except Exception as exc:
            self._counters.handler_errors += 1
            log.exception("service %s failed", key)
            query.reply_err(f"{type(exc).__name__}: {exc}")
            return
        query.reply(
            key, codec.encode(reply), encoding=zenoh.Encoding(codec.encoding_for(type(reply)))
        )

    def diagnostics(self) -> Diagnostics:
        """The current diagnostics message (rates over the last diagnostics period)."""
        c = self._counters
        t_prev, rec_prev, pub_prev = self._last_diag
        now = time.monotonic()
        dt = max(now - t_prev, 1e-9)
        rates = {k: (v - rec_prev.get(k, 0)) / dt for k, v in c.received.items()}
        rates.update({k: (v - pub_prev.get(k, 0)) / dt for k, v in c.published.items()})
        self._last_diag = (now, dict(c.received), dict(c.published))
        values = dict(self.values)
        values["handler_errors"] = float(c.handler_errors)
        level = self.level
        if level == "ok" and (c.decode_errors or c.handler_errors):
            level = "warn"
        return Diagnostics(
            service=self.service,
            level=level,
            message=self.status_message,
            uptime_s=now - self._started_wall,
            rates_hz=rates,
            received=dict(c.received),
            published=dict(c.published),
            decode_errors=dict(c.decode_errors),
            dropped={s.key_expr: s.dropped for s in self._subs if s.dropped}
            | {r.key_expr: r.overflow for r in self._raw if r.overflow},
            values=values,
        )

    def _publish_diagnostics(self, now_ns: int) -> None:
        if self._diag_pub is not None:
            self._diag_pub.put(self.diagnostics())

    @property
    def counters(self) -> _Counters:
        return self._counters
