"""`footpath replay --verify SERVICE RUN.mcap`: run a service again on its recorded inputs and
check that it publishes, to the bit, what it published in the recording.

A lockstep run (`services.runtime.lockstep`) takes in the same samples at the same steps in
every run, so a deterministic service's outputs are a function of its recorded inputs. The
verifier is the simulator and every other service at once, for one fresh process:

1. From the recording: the simulator's steps in order, SERVICE's acknowledgements (which say,
   per output key, the sequence number of its last sample at each step), every sample on a
   key SERVICE reads (`proto.graph`, and the simulator's clock), and SERVICE's outputs.
2. A private router on a free loopback port, liveliness tokens for the other services of the
   run (the controller holds without the mapper's), and SERVICE started with the arguments
   it was launched with (`launch.json`, written by `services.stack.supervise`).
3. Per recorded step, in order: every recorded input the step releases that has not been
   sent (by the step's table, `header.seq` as recorded; a key the table does not list: what
   was recorded before SERVICE's answer to the step), then the step naming SERVICE as the
   only participant, resent every 0.25 s until SERVICE answers it.
4. SERVICE's outputs of step k are its samples numbered after its answer to step k-1 and up
   to its answer to step k; they are compared, per key and in order, with the recorded
   outputs of the same step, decoded, field by field, floats to the bit. `header.seq` is not
   compared (a participant counts its samples from start-up, and what it published before the
   join, on wall time, differs between runs), nor are fields that measure wall time
   (`WALL_TIME_FIELDS`), nor the join's outputs.

The first difference ends the run: key, stamp, step and field path (`footpath/digit/mapper/
costmap @ 12.350000000 s (step 227): data.data differs at element (41, 97): ...`). Every
input goes out at one priority on one session, so SERVICE receives them, and the step after
them, in the order sent. What the recording lacks (samples published before the recorder
subscribed, lost ones) is reported as notes: those outputs cannot be compared.
"""

from __future__ import annotations

import json
import math
import os
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import msgspec
import numpy as np
import zenoh

from proto import codec, graph, keys
from proto.arrays import Array
from proto.messages import LockstepAck, LockstepStep, Message
from services.recorder.reader import iter_records
from services.runtime.config import REPO_ROOT, RuntimeConfig
from services.runtime.lockstep import JOIN_STEP, NONE_YET
from services.runtime.node import open_session
from services.stack.supervise import ENDPOINT_MARK, LAUNCH_NAME, free_port, stop_process

RESEND_S: Final = 0.25  # a step is sent again until it is answered, as the simulator does
# Fields that measure wall time (how long a plan took), not what the service computed.
WALL_TIME_FIELDS: Final = frozenset({"planning_time_ms"})
MAX_NOTES: Final = 5  # notes printed of each kind


class VerifyError(RuntimeError):
    """The service could not be verified: no launch record, not a lockstep recording, a service
    that did not start or did not answer a step in time."""


# ---------------------------------------------------------------------------- the recording
@dataclass(frozen=True)
class Recorded:
    """One recorded sample: its position in the file, key, sequence number and message."""

    index: int
    key: str
    seq: int
    msg: Message

    @property
    def stamp_ns(self) -> int:
        header = getattr(self.msg, "header", None)
        return int(header.stamp_ns) if header is not None else 0


@dataclass(frozen=True)
class StepPlan:
    """One recorded step as the verifier replays it."""

    step: LockstepStep  # as recorded; sent with the service as the only participant
    inputs: tuple[Recorded, ...]  # sent before the step, in recorded order
    # Per output key the recorded range (after, up to] of sequence numbers published at this
    # step; None for the join, whose outputs are not compared.
    expected: dict[str, tuple[int, int]] | None


@dataclass
class ServiceRecording:
    """What the verifier needs of one service from a recording."""

    service: str
    robot: str
    plans: list[StepPlan]
    outputs: dict[str, dict[int, Recorded]]  # key -> seq -> recorded output
    others: list[str]  # the other participants of the run
    notes: list[str] = field(default_factory=list)


def _seq(msg: Message) -> int:
    header = getattr(msg, "header", None)
    return int(header.seq) if header is not None else 0


def input_topics(service: str) -> tuple[keys.Topic, ...]:
    """What `service` reads (its declaration and the implied clock), its own outputs aside."""
    spec = graph.node(service)
    if spec is None or spec.lockstep_timeout_s <= 0.0:
        participants = ", ".join(graph.lockstep_participants())
        raise VerifyError(f"{service!r} is not a lockstep participant (one of: {participants})")
    reads = (*spec.reads, keys.CLOCK)
    return tuple(t for t in dict.fromkeys(reads) if t not in spec.publishes)


def read_service_recording(
    path: Path, service: str, max_steps: int | None = None
) -> ServiceRecording:
    """Read the steps, `service`'s answers, inputs and outputs from a lockstep recording."""
    spec = graph.node(service)
    topics_in = input_topics(service)
    assert spec is not None
    step_pattern, ack_pattern = keys.STEP.pattern(), f"{keys.ROOT}/*/{service}/{keys.ACK_NAME}"
    include = [step_pattern, ack_pattern] + [t.pattern() for t in (*topics_in, *spec.publishes)]
    in_names = {(t.producer, t.name) for t in topics_in}
    out_names = {(t.producer, t.name) for t in spec.publishes}
    steps: dict[int, tuple[int, LockstepStep]] = {}
    acks: dict[int, tuple[int, LockstepAck]] = {}
    inputs: dict[str, list[Recorded]] = {}
    outputs: dict[str, dict[int, Recorded]] = {}
    robots: set[str] = set()
    for i, (key, _log_ns, _pub_ns, msg) in enumerate(iter_records(path, include=include)):
        p = keys.parse(key)
        if isinstance(msg, LockstepStep):
            robots.add(p.robot)
            steps.setdefault(msg.step, (i, msg))
        elif isinstance(msg, LockstepAck):
            acks.setdefault(msg.step, (i, msg))
        elif (p.producer, p.name) in out_names:
            table = outputs.setdefault(key, {})
            seq = _seq(msg)
            if seq in table:
                raise VerifyError(
                    f"{key}: two samples numbered {seq} in {path}: {service} restarted during "
                    "the run; verification needs one uninterrupted run"
                )
            table[seq] = Recorded(i, key, seq, msg)
        elif (p.producer, p.name) in in_names:
            inputs.setdefault(key, []).append(Recorded(i, key, _seq(msg), msg))
    if not steps:
        raise VerifyError(f"{path}: no lockstep steps recorded (not a lockstep run?)")
    if len(robots) > 1:
        raise VerifyError(f"{path}: steps of several robots ({', '.join(sorted(robots))})")
    if JOIN_STEP not in acks:
        raise VerifyError(f"{path}: {service} never joined the run (no answer to the join)")
    rec = ServiceRecording(service, robots.pop(), [], outputs, others=[])
    rec.others = sorted({n for _, s in steps.values() for n in s.participants} - {service})
    rec.plans = plan_steps(steps, acks, inputs, max_steps, rec.notes)
    return rec


def plan_steps(
    steps: Mapping[int, tuple[int, LockstepStep]],
    acks: Mapping[int, tuple[int, LockstepAck]],
    inputs: Mapping[str, list[Recorded]],
    max_steps: int | None,
    notes: list[str],
) -> list[StepPlan]:
    """Which inputs go before which step, and the recorded output range of each step.

    A key the step's table lists: its samples numbered up to the table's entry. A key it does
    not list (before the join's answer a participant's, always a non-participant's): what was
    recorded before the service's answer to the step; but for a key a later table lists, not
    beyond that table's entry: a sample its producer published after answering the join is
    released by number later, even when the recorder saw it before the service's answer."""
    order = sorted(steps)
    later: dict[int, dict[str, int]] = {}  # step -> per key, the entry of the next table listing it
    upcoming: dict[str, int] = {}
    for number in reversed(order):
        later[number] = dict(upcoming)
        upcoming.update(steps[number][1].released)
    cursor = dict.fromkeys(inputs, 0)  # key -> index of its first sample not yet sent
    previous: dict[str, int] = {}  # the last step's table
    plans: list[StepPlan] = []
    prev_ack: LockstepAck | None = None
    for number in order:
        if number not in acks:
            notes.append(f"the recording ends without an answer to step {number}: stopped there")
            break
        if max_steps is not None and number >= max_steps:
            break
        _, step = steps[number]
        ack_index, ack = acks[number]
        batch: list[Recorded] = []
        for key, samples in inputs.items():
            want = step.released.get(key)
            bound = later[number].get(key) if want is None else want
            i = cursor[key]
            while (
                i < len(samples)
                and (bound is None or samples[i].seq <= bound)
                and (want is not None or samples[i].index < ack_index)
            ):
                batch.append(samples[i])
                i += 1
            cursor[key] = i
            prev = previous.get(key)
            if want is not None and prev is not None and want > prev:
                sent = {s.seq for s in samples[:i]}
                lost = [s for s in range(prev + 1, want + 1) if s not in sent]
                if lost:
                    notes.append(
                        f"{key}: step {number} releases seq {lost[0]}"
                        + (f" and {len(lost) - 1} more" if len(lost) > 1 else "")
                        + ", which the recording lacks"
                    )
        batch.sort(key=lambda r: r.index)
        expected: dict[str, tuple[int, int]] | None = None
        if prev_ack is not None and number != JOIN_STEP:
            expected = {
                key: (prev_ack.outputs.get(key, NONE_YET), hi) for key, hi in ack.outputs.items()
            }
        plans.append(StepPlan(step, tuple(batch), expected))
        previous, prev_ack = dict(step.released), ack
    return plans


# ---------------------------------------------------------------------------- comparison
@dataclass(frozen=True)
class Difference:
    """The first output that differs from the recording."""

    key: str
    stamp_ns: int
    step: int
    field: str  # path of the differing field, e.g. `data.data`, `waypoints.shape`, or `count`
    detail: str = ""

    def __str__(self) -> str:
        what = f"{self.field} differs" if self.field != "count" else "number of outputs differs"
        detail = f": {self.detail}" if self.detail else ""
        return f"{self.key} @ {self.stamp_ns / 1e9:.9f} s (step {self.step}): {what}{detail}"


def _same_float(a: float, b: float) -> bool:
    return struct.pack("<d", a) == struct.pack("<d", b)


def _array_detail(a: Array, b: Array) -> str:
    x = np.frombuffer(a.data, dtype=np.dtype(a.dtype))
    y = np.frombuffer(b.data, dtype=np.dtype(b.dtype))
    xb = x.view(np.uint8).reshape(len(x), -1) if x.size else np.zeros((0, 1), np.uint8)
    yb = y.view(np.uint8).reshape(len(y), -1) if y.size else np.zeros((0, 1), np.uint8)
    bad = np.flatnonzero((xb != yb).any(axis=1))
    if bad.size == 0:
        return ""
    first = int(bad[0])
    where = tuple(int(i) for i in np.unravel_index(first, a.shape)) if a.shape else (first,)
    at = where[0] if len(where) == 1 else where
    return (
        f"at element {at}: recorded {x[first].item()!r}, replayed {y[first].item()!r} "
        f"({bad.size} of {x.size} elements differ)"
    )


def first_difference(recorded: Any, replayed: Any, path: str = "") -> tuple[str, str] | None:
    """The first field where two decoded messages differ: (path, detail), or None.

    `header.seq` and `WALL_TIME_FIELDS` are not compared; floats must be equal to the bit."""
    name = path or "message"
    if type(recorded) is not type(replayed):
        return name, f"recorded a {type(recorded).__name__}, replayed a {type(replayed).__name__}"
    if isinstance(recorded, Array):
        for f in ("dtype", "shape"):
            if getattr(recorded, f) != getattr(replayed, f):
                a, b = getattr(recorded, f), getattr(replayed, f)
                return f"{path}.{f}", f"recorded {a!r}, replayed {b!r}"
        if recorded.data != replayed.data:
            return f"{path}.data", _array_detail(recorded, replayed)
        return None
    if isinstance(recorded, msgspec.Struct):
        for f in recorded.__struct_fields__:
            sub = f"{path}.{f}" if path else f
            if sub == "header.seq" or f in WALL_TIME_FIELDS:
                continue
            d = first_difference(getattr(recorded, f), getattr(replayed, f), sub)
            if d is not None:
                return d
        return None
    if isinstance(recorded, (tuple, list)):
        if len(recorded) != len(replayed):
            return name, f"recorded {len(recorded)} items, replayed {len(replayed)}"
        for i, (a, b) in enumerate(zip(recorded, replayed, strict=True)):
            d = first_difference(a, b, f"{path}[{i}]")
            if d is not None:
                return d
        return None
    if isinstance(recorded, dict):
        if list(recorded) != list(replayed) and set(recorded) != set(replayed):
            return name, f"recorded keys {sorted(recorded)}, replayed {sorted(replayed)}"
        for k in recorded:
            d = first_difference(recorded[k], replayed[k], f"{path}[{k!r}]")
            if d is not None:
                return d
        return None
    if isinstance(recorded, float):
        if _same_float(recorded, replayed) or (math.isnan(recorded) and math.isnan(replayed)):
            return None
        return name, f"recorded {recorded!r}, replayed {replayed!r}"
    if isinstance(recorded, bytes):
        if recorded == replayed:
            return None
        at = next(
            (i for i, (a, b) in enumerate(zip(recorded, replayed, strict=False)) if a != b),
            min(len(recorded), len(replayed)),
        )
        return name, f"at byte {at} (recorded {len(recorded)} bytes, replayed {len(replayed)})"
    if recorded != replayed:
        return name, f"recorded {recorded!r}, replayed {replayed!r}"
    return None


def compare_step(
    plan: StepPlan,
    recorded: Mapping[str, Mapping[int, Recorded]],
    replayed: Mapping[str, list[Message]],
    notes: list[str],
) -> tuple[int, Difference | None]:
    """Compare one step's outputs: (outputs that match, first difference or None).

    `replayed[key]` is the service's outputs of the step on `key`, in order."""
    assert plan.expected is not None
    step, stamp = plan.step.step, plan.step.header.stamp_ns
    compared = 0
    for key in sorted(set(plan.expected) | set(replayed)):
        lo, hi = plan.expected.get(key, (0, 0))
        got = replayed.get(key, [])
        if len(got) != hi - lo:
            first = recorded.get(key, {}).get(lo + 1 + len(got)) if hi - lo > len(got) else None
            return compared, Difference(
                key,
                first.stamp_ns if first is not None else stamp,
                step,
                "count",
                f"recorded {hi - lo}, replayed {len(got)}",
            )
        for offset, msg in enumerate(got):
            rec = recorded.get(key, {}).get(lo + 1 + offset)
            if rec is None:
                if len(notes) < 1000:
                    notes.append(f"{key}: seq {lo + 1 + offset} (step {step}) is not recorded")
                continue
            d = first_difference(rec.msg, msg)
            if d is not None:
                return compared, Difference(key, rec.stamp_ns, step, d[0], d[1])
            compared += 1
    return compared, None


# ---------------------------------------------------------------------------- the launch
@dataclass(frozen=True)
class Launched:
    """How a process of the recorded run was started."""

    name: str
    module: str
    args: tuple[str, ...]  # after `python -m module`; ENDPOINT_MARK for the router endpoint
    service: bool
    cwd: str

    def command(self, endpoint: str) -> list[str]:
        args = [endpoint if a == ENDPOINT_MARK else a for a in self.args]
        return [sys.executable, "-m", self.module, *args]


def find_launch(mcap: Path, launch: Path | None) -> Path:
    """The launch record: `launch`, else `launch.json` beside the recording."""
    path = launch if launch is not None else mcap.parent / LAUNCH_NAME
    if not path.is_file():
        hint = "" if launch is not None else " (the stack writes it in the run directory)"
        raise VerifyError(
            f"no launch record {path}{hint}: pass --launch FILE to say how the service ran"
        )
    return path


def load_launch(path: Path) -> dict[str, Launched]:
    """The processes of a launch record, by name."""
    try:
        data = json.loads(path.read_text())
        cwd = str(data.get("cwd") or REPO_ROOT)
        return {
            p["name"]: Launched(
                p["name"], p["module"], tuple(p["args"]), bool(p.get("service", True)), cwd
            )
            for p in data["processes"]
        }
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise VerifyError(f"{path}: not a launch record ({type(exc).__name__}: {exc})") from None


# ---------------------------------------------------------------------------- the driver
@dataclass(frozen=True)
class VerifyOptions:
    timeout_s: float = 30.0  # wall seconds the service may take to answer one step
    start_timeout_s: float = 120.0  # wall seconds for it to start (kernels may compile)
    max_steps: int | None = None  # verify only steps -1 .. max_steps-1
    keep_log: bool = False  # keep the service's log even when it verifies


@dataclass
class VerifyResult:
    service: str
    steps: int = 0  # steps replayed (the join aside)
    outputs: int = 0  # outputs compared and found equal
    per_key: dict[str, int] = field(default_factory=dict)  # outputs compared per key
    difference: Difference | None = None
    notes: list[str] = field(default_factory=list)
    log_path: Path | None = None
    wall_s: float = 0.0

    @property
    def ok(self) -> bool:
        return self.difference is None


def _log_tail(path: Path, lines: int = 15) -> str:
    try:
        text = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join(text[-lines:])


class _Outputs:
    """What the service publishes, gathered on Zenoh's threads."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.samples: dict[str, dict[int, bytes]] = {}
        self.acks: dict[int, LockstepAck] = {}
        self.alive = False  # its diagnostics came: it is set up and spinning

    def on_output(self, sample: zenoh.Sample) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        try:
            seq = _seq(codec.decode(key, payload))
        except codec.ProtoDecodeError:
            return  # an undecodable output is found missing when its step is compared
        with self.cond:
            self.samples.setdefault(key, {})[seq] = payload
            self.cond.notify_all()

    def on_ack(self, sample: zenoh.Sample) -> None:
        try:
            ack = codec.decode_as(LockstepAck, sample.payload.to_bytes())
        except codec.ProtoDecodeError:
            return
        with self.cond:
            self.acks.setdefault(ack.step, ack)
            self.cond.notify_all()

    def on_diagnostics(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.alive = True
            self.cond.notify_all()

    def take(self, key: str, after: int, upto: int) -> list[bytes] | None:
        """The samples numbered (after, upto] on `key`, removed; None while one is missing."""
        table = self.samples.get(key, {})
        want = range(after + 1, upto + 1)
        if any(s not in table for s in want):
            return None
        return [table.pop(s) for s in want]


class Verifier:
    """Runs one service against its recording (use `verify()` for the whole procedure)."""

    def __init__(
        self,
        rec: ServiceRecording,
        launched: Launched,
        others: Iterable[str],
        opts: VerifyOptions,
        log_path: Path,
        on_step: Callable[[int], None] | None = None,
    ) -> None:
        self.rec = rec
        self.launched = launched
        self.others = sorted(set(others) - {rec.service})
        self.opts = opts
        self.log_path = log_path
        self.on_step = on_step
        self.outputs = _Outputs()
        self._pubs: dict[str, Any] = {}
        self._session: zenoh.Session | None = None
        self._router: subprocess.Popen[bytes] | None = None
        self._proc: subprocess.Popen[bytes] | None = None

    def run(self) -> VerifyResult:
        t0 = time.monotonic()
        result = VerifyResult(self.rec.service, notes=list(self.rec.notes), log_path=self.log_path)
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(REPO_ROOT))
        with self.log_path.open("wb") as log:
            self._router = subprocess.Popen(
                [sys.executable, "-m", "services.runtime.router", "--listen", endpoint],
                cwd=REPO_ROOT,
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            try:
                self._wait_listening(endpoint)
                self._open(endpoint)
                self._proc = subprocess.Popen(
                    self.launched.command(endpoint),
                    cwd=self.launched.cwd,
                    env=env,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                )
                self._wait_started()
                self._replay(result)
            finally:
                if self._proc is not None:
                    stop_process(self._proc)
                if self._session is not None:
                    self._session.close()
                stop_process(self._router)
        result.wall_s = time.monotonic() - t0
        return result

    # ------------------------------------------------------------------ set-up
    def _wait_listening(self, endpoint: str) -> None:
        host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex((host, int(port))) == 0:
                    return
            if self._router is not None and self._router.poll() is not None:
                break
            time.sleep(0.05)
        raise VerifyError(f"the verifier's router on {endpoint} did not come up")

    def _open(self, endpoint: str) -> None:
        robot, service = self.rec.robot, self.rec.service
        session = self._session = open_session(RuntimeConfig(robot=robot, connect=(endpoint,)))
        out = self.outputs
        spec = graph.node(service)
        assert spec is not None
        self._decls: list[Any] = [
            session.declare_subscriber(t.key(robot), out.on_output) for t in spec.publishes
        ]
        self._decls.append(session.declare_subscriber(keys.ack(service).key(robot), out.on_ack))
        diag = keys.diagnostics(service).key(robot)
        self._decls.append(session.declare_subscriber(diag, out.on_diagnostics))
        # The other services of the run are up, as far as the service can tell.
        self._decls += [
            session.liveliness().declare_token(keys.alive_key(robot, name)) for name in self.others
        ]

    def _publisher(self, key: str) -> Any:
        pub = self._pubs.get(key)
        if pub is None:
            assert self._session is not None
            # One priority and no express for all: the service receives in the order sent.
            pub = self._pubs[key] = self._session.declare_publisher(
                key,
                encoding=zenoh.Encoding(codec.encoding_for(keys.type_for_key(key))),
                congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.DATA,
            )
        return pub

    def _check_running(self, what: str) -> None:
        proc = self._proc
        if proc is not None and proc.poll() is not None:
            raise VerifyError(
                f"{self.rec.service} exited with {proc.returncode} {what}; its log "
                f"{self.log_path} ends:\n{_log_tail(self.log_path)}"
            )

    def _wait_started(self) -> None:
        out = self.outputs
        deadline = time.monotonic() + self.opts.start_timeout_s
        with out.cond:
            while not out.alive:
                self._check_running("before it was up")
                if time.monotonic() > deadline:
                    raise VerifyError(
                        f"{self.rec.service} did not come up within {self.opts.start_timeout_s} s"
                        f" (log {self.log_path})"
                    )
                out.cond.wait(0.1)
        # Its subscriptions are declared by now; wait (briefly) until the session knows them,
        # so nothing sent before the join is lost.
        first = self.rec.plans[0] if self.rec.plans else None
        wanted = {keys.STEP.key(self.rec.robot)} | {r.key for r in (first.inputs if first else ())}
        deadline = time.monotonic() + 5.0
        for key in sorted(wanted):
            pub = self._publisher(key)
            while not pub.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.02)

    # ------------------------------------------------------------------ the steps
    def _replay(self, result: VerifyResult) -> None:
        rec, out = self.rec, self.outputs
        step_key = keys.STEP.key(rec.robot)
        prev_ack: LockstepAck | None = None
        for plan in rec.plans:
            for r in plan.inputs:
                self._publisher(r.key).put(codec.encode(r.msg))
            step = msgspec.structs.replace(plan.step, participants=(rec.service,))
            ack = self._exchange(step_key, codec.encode(step), plan.step.step)
            if plan.expected is not None and prev_ack is not None:
                replayed = self._outputs_of(prev_ack, ack, plan.step.step)
                n, diff = compare_step(plan, rec.outputs, replayed, result.notes)
                result.steps += 1
                result.outputs += n
                for key, msgs in replayed.items():
                    result.per_key[key] = result.per_key.get(key, 0) + len(msgs)
                if diff is not None:
                    result.difference = diff
                    return
            else:  # the join: what it published up to now (on wall time) is not compared
                with out.cond:
                    for key, table in out.samples.items():
                        upto = ack.outputs.get(key, NONE_YET)
                        for s in [s for s in table if s <= upto]:
                            del table[s]
            prev_ack = ack
            if self.on_step is not None:
                self.on_step(plan.step.step)

    def _exchange(self, step_key: str, payload: bytes, number: int) -> LockstepAck:
        """Send a step until the service answers it."""
        out = self.outputs
        pub = self._publisher(step_key)
        start = time.monotonic()
        while True:
            pub.put(payload)  # not under the lock, which Zenoh's threads take
            resend = time.monotonic() + RESEND_S
            with out.cond:
                while number not in out.acks and time.monotonic() < resend:
                    out.cond.wait(max(0.0, resend - time.monotonic()))
                ack = out.acks.pop(number, None)
            if ack is not None:
                return ack
            self._check_running(f"at step {number}")
            if time.monotonic() - start > self.opts.timeout_s:
                raise VerifyError(
                    f"{self.rec.service} did not answer step {number} within "
                    f"{self.opts.timeout_s} s (log {self.log_path})"
                )

    def _outputs_of(
        self, prev: LockstepAck, ack: LockstepAck, number: int
    ) -> dict[str, list[Message]]:
        """The service's outputs of one step, decoded, per key in order."""
        out = self.outputs
        deadline = time.monotonic() + self.opts.timeout_s
        got: dict[str, list[Message]] = {}
        with out.cond:
            for key, upto in ack.outputs.items():
                after = prev.outputs.get(key, NONE_YET)
                while (payloads := out.take(key, after, upto)) is None:
                    if time.monotonic() > deadline:
                        raise VerifyError(
                            f"{key}: {self.rec.service} answered step {number} with seq {upto}, "
                            f"but samples after {after} never came"
                        )
                    out.cond.wait(0.05)
                got[key] = [codec.decode(key, p) for p in payloads]
        return got


def verify(
    service: str,
    mcap: Path,
    launch: Path | None = None,
    opts: VerifyOptions | None = None,
    on_step: Callable[[int], None] | None = None,
) -> VerifyResult:
    """Run `service` afresh on its recorded inputs and compare its outputs with the recording."""
    opts = opts or VerifyOptions()
    launch_path = find_launch(mcap, launch)
    processes = load_launch(launch_path)
    launched = processes.get(service)
    if launched is None or not launched.service:
        raise VerifyError(f"{launch_path}: {service!r} is not a service of that run")
    rec = read_service_recording(mcap, service, opts.max_steps)
    others = {p.name for p in processes.values() if p.service} | set(rec.others)
    fd, log_name = tempfile.mkstemp(prefix=f"footpath-verify-{service}-", suffix=".log")
    os.close(fd)
    log_path = Path(log_name)
    result = Verifier(rec, launched, others, opts, log_path, on_step).run()
    if result.ok and not opts.keep_log:
        log_path.unlink(missing_ok=True)
        result.log_path = None
    return result


def summarize_notes(notes: list[str]) -> list[str]:
    """At most `MAX_NOTES` notes, and how many more there were."""
    if len(notes) <= MAX_NOTES:
        return list(notes)
    return [*notes[:MAX_NOTES], f"... and {len(notes) - MAX_NOTES} more notes"]
