"""Lockstep as a protocol: the simulator's barrier and each participant's gate, without I/O.

In lockstep the simulator advances period k+1 only when every declared participant
(`proto.graph`: a node with a `lockstep_timeout_s`) has acknowledged period k. One step:

1. The simulator publishes its samples for instant T_k (clock, pose, sensors), then a
   `LockstepStep` k stamped T_k whose `released` table gives, per key, the sequence number of
   the last sample to take in at this step: the simulator's own up to T_k, and everything the
   participants had published when they acknowledged step k-1.
2. A participant (`Gate`) holds every sample it receives. When step k has come and every
   released sample it subscribes to has arrived, it takes in exactly those (the simulator's
   first, then by key and sequence number), sets its clock to T_k, runs its timers, and
   answers with a `LockstepAck`: the sequence number of its last sample on every key it
   publishes. A sample a participant publishes at step k is taken in by the others at step
   k+1, whatever the order in which the network delivers it, so every run takes in the same
   samples at the same steps: a run repeats to the bit on any load. A pipelined participant
   (declared so in `proto.graph`) answers first, with what it had published before the step,
   and then takes the samples in: its work overlaps the simulator's next period, and what it
   makes of step k's samples is released at step k+2, in every run alike.
3. The simulator's `Barrier` advances when every participant has acknowledged step k; its
   command for [T_k, T_k+1) is the controller's last command released by that acknowledgement.

Start-up is step -1, the join: its table holds only the simulator's keys (nothing published
yet); each participant answers once it is up and subscribed, and the simulator publishes
nothing of period 0 before every one has (so no participant misses a sample of the run).
What participants published before they joined is released at step 0 (of a latched key, the
latest is waited for). A participant that does not answer a step within
its declared timeout is named in `LockstepStatus.failed` (a mission fails with it); the world
waits for it. A participant that restarts takes the step being waited for as its first one:
it takes in what it has (it cannot have what was published before it started) and answers,
and the barrier goes on: it has rejoined. A participant may leave the barrier (the mission
runner does once its goal is out): its acknowledgement says so and later steps do not wait
for it. Samples on keys no participant publishes (a user's goal) are taken in at the next step.
"""

from __future__ import annotations

import logging
from collections.abc import Container, Iterable, Mapping
from dataclasses import dataclass, field

from proto import keys
from proto.messages import Header, LockstepAck, LockstepStatus, LockstepStep

log = logging.getLogger("footpath.lockstep")

JOIN_STEP = -1  # the start-up step: participants answer once they are up and subscribed
NONE_YET = -1  # a key's sequence number before its first sample


@dataclass
class _Member:
    name: str
    timeout_s: float
    acked: int = JOIN_STEP - 1  # last step acknowledged
    failed: bool = False  # past its timeout on the step being waited for
    leaving: bool = False


@dataclass
class Barrier:
    """The simulator's side: who must acknowledge the current step, and who is late.

    `timeouts_s` maps each participant to its timeout (wall seconds per step); the join step
    waits at least `join_timeout_s`, since participants may still be starting.
    """

    timeouts_s: Mapping[str, float]
    join_timeout_s: float = 60.0
    step: int = JOIN_STEP - 1
    started_s: float = 0.0
    released: dict[str, int] = field(default_factory=dict)  # participants' outputs so far
    _members: dict[str, _Member] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, t in self.timeouts_s.items():
            if not t > 0.0:
                raise ValueError(f"lockstep participant {name!r}: timeout must be > 0, got {t}")
            self._members[name] = _Member(name, t)

    @property
    def participants(self) -> list[str]:
        return sorted(self._members)

    def begin(self, step: int, now_s: float) -> None:
        """Start waiting for `step`'s acknowledgements (the members that left are gone)."""
        if step <= self.step:
            raise ValueError(f"lockstep step {step} after step {self.step}")
        for name in [m.name for m in self._members.values() if m.leaving]:
            del self._members[name]
        self.step, self.started_s = step, now_s
        for m in self._members.values():
            m.failed = False

    def message(self, stamp_ns: int, period_ns: int, own: Mapping[str, int]) -> LockstepStep:
        """The step message for the current step: `own` is the simulator's table (key -> last
        sequence number) of its samples up to this instant."""
        released = dict(self.released)
        released.update(own)
        return LockstepStep(
            header=Header(stamp_ns=stamp_ns),
            step=self.step,
            period_ns=period_ns,
            participants=tuple(self.participants),
            released=released,
        )

    def ack(self, msg: LockstepAck) -> str:
        """Take an acknowledgement in; returns "rejoined" when a failed participant is back,
        "" otherwise. Acknowledgements of other steps and from strangers are ignored."""
        m = self._members.get(msg.participant)
        if m is None or msg.step != self.step or m.acked == self.step:
            return ""
        m.acked = msg.step
        self.released.update(msg.outputs)
        m.leaving = msg.leave
        if m.failed:
            m.failed = False
            return "rejoined"
        return ""

    def waiting_for(self) -> list[str]:
        return sorted(m.name for m in self._members.values() if m.acked != self.step)

    def complete(self) -> bool:
        return not self.waiting_for()

    def timeout_of(self, name: str) -> float:
        t = self._members[name].timeout_s
        return max(t, self.join_timeout_s) if self.step == JOIN_STEP else t

    def poll(self, now_s: float) -> list[str]:
        """Participants that have just passed their timeout on the current step."""
        late = []
        for m in self._members.values():
            overdue = now_s - self.started_s > self.timeout_of(m.name)
            if m.acked != self.step and not m.failed and overdue:
                m.failed = True
                late.append(m.name)
        return sorted(late)

    def failed(self) -> list[str]:
        return sorted(m.name for m in self._members.values() if m.failed)

    def status(self, stamp_ns: int, message: str = "") -> LockstepStatus:
        return LockstepStatus(
            header=Header(stamp_ns=stamp_ns),
            step=self.step,
            participants=tuple(self.participants),
            waiting_for=tuple(self.waiting_for()),
            failed=tuple(self.failed()),
            message=message,
        )

    def describe_failure(self, name: str, now_s: float) -> str:
        what = "join the run" if self.step == JOIN_STEP else f"acknowledge step {self.step}"
        return (
            f"lockstep participant {name!r} did not {what} within its "
            f"{self.timeout_of(name):.1f} s timeout (waited {now_s - self.started_s:.1f} s)"
        )


def release_order(key: str, seq: int) -> tuple[int, str, int]:
    """The order in which a participant takes released samples in: the simulator's (the world
    at this instant) first, then by key and sequence number."""
    try:
        producer = keys.parse(key).producer
    except keys.KeyExprError:
        producer = ""
    return (0 if producer == "sim" else 1, key, seq)


@dataclass
class Gate:
    """A participant's side: which held samples a step releases, and when it may be taken.

    `input_timeout_s`: wall seconds a step waits for a released sample that has not arrived
    (lost, or from a producer that restarted) before it is taken without it, with a warning.
    """

    name: str
    input_timeout_s: float = 2.0
    participant: bool = False  # the latest step named this node
    pending: LockstepStep | None = None
    pending_s: float = 0.0
    done: int | None = None  # last step taken
    last_ack: LockstepAck | None = None
    ack_ready: bool = True  # False: hold the answer back (`Node.lockstep_hold`)
    leave: bool = False  # the next answer leaves the barrier
    _arrived: dict[str, set[int]] = field(default_factory=dict)  # key -> seqs not yet taken
    _seen: dict[str, int] = field(default_factory=dict)  # key -> highest seq ever received
    _previous: dict[str, int] = field(default_factory=dict)  # the last step's release table

    def on_step(self, msg: LockstepStep, now_s: float) -> LockstepAck | None:
        """A step message came: returns the answer to resend when it is one already taken."""
        if self.name not in msg.participants:
            self.participant, self.pending = False, None
            return None
        self.participant = True
        if self.done is not None and msg.step <= self.done:
            return self.last_ack if msg.step == self.done else None
        if self.pending is None or msg.step > self.pending.step:
            self.pending, self.pending_s = msg, now_s
        return None

    def seen(self, key: str, seq: int) -> None:
        """Any sample arrived, held or not (a participant or not yet)."""
        if seq > self._seen.get(key, NONE_YET):
            self._seen[key] = seq

    def note(self, key: str, seq: int) -> None:
        """A sample arrived (it is held until a step releases it)."""
        self._arrived.setdefault(key, set()).add(seq)

    def missing(self, subscribed: Iterable[str], latched: Container[str] = ()) -> list[str]:
        """Released keys this node subscribes to with a released sample not yet arrived.

        Every sample numbered after the last step's table and up to this one's must have come
        (samples of one key may arrive out of order). A key new in the table holds what a
        participant published before the run began (before the join), or before this node
        started: only the latest of a `latched` key is waited for (the bus keeps it for late
        joiners), anything else is taken if it has come."""
        p = self.pending
        if p is None:
            return []
        out = []
        for key in subscribed:
            want, prev = p.released.get(key), self._previous.get(key)
            if want is not None and prev is None and key in latched and self.done is not None:
                if self._seen.get(key, NONE_YET) < want:
                    out.append(key)
                continue
            if want is None or prev is None or want <= prev:
                continue  # not released, new in the table, nothing new, or numbered anew
            have = self._arrived.get(key, set())
            if any(seq not in have for seq in range(prev + 1, want + 1)):
                out.append(key)
        return sorted(out)

    def ready(self, subscribed: Iterable[str], now_s: float, latched: Container[str] = ()) -> bool:
        """Whether the pending step can be taken now."""
        if self.pending is None or not self.ack_ready:
            return False
        missing = self.missing(subscribed, latched)
        if not missing:
            return True
        if now_s - self.pending_s < self.input_timeout_s:
            return False
        log.warning(
            "lockstep step %d: taken without %s after %.1f s (lost, or its producer restarted)",
            self.pending.step,
            ", ".join(missing),
            self.input_timeout_s,
        )
        return True

    def releases(self, key: str, seq: int) -> bool:
        """Whether the pending step releases a held sample of `key` numbered `seq`."""
        p = self.pending
        if p is None:
            return False
        want = p.released.get(key)
        if want is None:
            return True  # nobody in the barrier publishes it: taken at the next step
        return seq <= want or want < self._previous.get(key, NONE_YET)

    def finish(self, outputs: Mapping[str, int]) -> LockstepAck:
        """The pending step is taken: its answer."""
        p = self.pending
        assert p is not None, "finish() without a pending step"
        for key, have in self._arrived.items():
            want = p.released.get(key)
            if want is not None:
                have.difference_update([s for s in have if s <= want])
        self._previous = dict(p.released)
        self.done, self.pending = p.step, None
        ack = LockstepAck(
            header=Header(stamp_ns=p.header.stamp_ns),
            step=p.step,
            participant=self.name,
            outputs=dict(outputs),
            leave=self.leave,
        )
        self.last_ack = ack
        if self.leave:
            self.participant = False
        return ack
