"""The lockstep protocol (`services.runtime.lockstep`) without processes: a fake clock, fake
participants and a network that delivers every sample after a random delay, so samples
overtake each other as they may on a loaded machine."""

from __future__ import annotations

import heapq
import random
from dataclasses import dataclass, field

import pytest

from proto.messages import Header, LockstepAck, LockstepStep
from services.runtime.lockstep import JOIN_STEP, Barrier, Gate, release_order

SCAN = "footpath/r/sim/scan"
POSE = "footpath/r/sim/pose"
MAP = "footpath/r/mapper/costmap"
PATH = "footpath/r/planner/path"
CMD = "footpath/r/controller/cmd_vel"
GOAL = "footpath/r/nav/goal"


def step_msg(step: int, participants: tuple[str, ...], released: dict[str, int]) -> LockstepStep:
    return LockstepStep(
        header=Header(stamp_ns=1_000 + step), step=step, participants=participants,
        released=released,
    )  # fmt: skip


def ack(
    name: str, step: int, outputs: dict[str, int] | None = None, leave: bool = False
) -> LockstepAck:
    return LockstepAck(step=step, participant=name, outputs=outputs or {}, leave=leave)


# ------------------------------------------------------------------------------ Barrier


def test_the_barrier_advances_only_when_every_participant_has_answered() -> None:
    b = Barrier({"mapper": 5.0, "controller": 5.0})
    b.begin(JOIN_STEP, 0.0)
    assert b.waiting_for() == ["controller", "mapper"]
    b.ack(ack("controller", JOIN_STEP))
    assert not b.complete()
    b.ack(ack("mapper", JOIN_STEP))
    assert b.complete()
    b.begin(0, 1.0)
    assert b.waiting_for() == ["controller", "mapper"]
    b.ack(ack("mapper", JOIN_STEP))  # an old answer (a resend) does not count
    b.ack(ack("stranger", 0))  # nor one from a node that is not a participant
    b.ack(ack("controller", 1))  # nor one for a step not yet begun
    assert b.waiting_for() == ["controller", "mapper"]
    with pytest.raises(ValueError):
        b.begin(0, 2.0)  # steps only go forward


def test_the_release_table_carries_what_participants_published_and_the_sims_own() -> None:
    b = Barrier({"mapper": 5.0, "controller": 5.0})
    b.begin(0, 0.0)
    b.ack(ack("mapper", 0, {MAP: 3}))
    b.ack(ack("controller", 0, {CMD: 7}))
    b.begin(1, 0.1)
    m = b.message(1_050, 50, {POSE: 41, SCAN: 8})
    assert m.step == 1 and m.header.stamp_ns == 1_050 and m.period_ns == 50
    assert m.released == {MAP: 3, CMD: 7, POSE: 41, SCAN: 8}
    assert m.participants == ("controller", "mapper")
    b.ack(ack("mapper", 1, {}))  # published nothing more: the table keeps the last number
    b.ack(ack("controller", 1, {CMD: 8}))
    b.begin(2, 0.2)
    assert b.released == {MAP: 3, CMD: 8}


def test_a_late_participant_is_named_once_after_its_timeout_and_rejoins() -> None:
    b = Barrier({"mapper": 2.0, "controller": 1.0}, join_timeout_s=10.0)
    b.begin(JOIN_STEP, 0.0)
    assert b.poll(5.0) == []  # the join waits at least join_timeout_s
    assert b.poll(10.5) == ["controller", "mapper"]
    b.ack(ack("controller", JOIN_STEP))
    b.ack(ack("mapper", JOIN_STEP))
    b.begin(0, 20.0)
    b.ack(ack("mapper", 0))
    assert b.poll(20.9) == []
    assert b.poll(21.1) == ["controller"]
    assert b.poll(30.0) == []  # named once
    assert b.failed() == ["controller"]
    st = b.status(7, b.describe_failure("controller", 21.1))
    assert st.failed == ("controller",) and st.waiting_for == ("controller",)
    assert "'controller'" in st.message and "step 0" in st.message and "1.0 s" in st.message
    assert b.ack(ack("controller", 0)) == "rejoined"  # a restarted controller answers
    assert b.complete() and b.failed() == []


def test_a_participant_that_leaves_is_not_waited_for_afterwards() -> None:
    b = Barrier({"mission": 30.0, "controller": 5.0})
    b.begin(JOIN_STEP, 0.0)
    b.ack(ack("mission", JOIN_STEP, {GOAL: 0}, leave=True))
    b.ack(ack("controller", JOIN_STEP))
    b.begin(0, 1.0)
    assert b.participants == ["controller"]
    assert b.message(1_000, 50, {}).released[GOAL] == 0  # its goal is released at step 0
    b.ack(ack("controller", 0))
    assert b.complete()


def test_a_timeout_must_be_positive() -> None:
    with pytest.raises(ValueError, match="planner"):
        Barrier({"planner": 0.0})


# ------------------------------------------------------------------------------ Gate


def test_a_gate_waits_for_every_released_sample_and_releases_no_later_one() -> None:
    g = Gate("planner")
    g.on_step(step_msg(JOIN_STEP, ("planner",), {POSE: -1}), 0.0)
    assert g.ready([POSE, MAP], 0.0)  # the join takes what there is
    g.finish({PATH: -1})
    # The map is new in the table (published before the run): taken if it has come.
    g.on_step(step_msg(0, ("planner",), {POSE: 1, MAP: 0}), 1.0)
    g.note(POSE, 1)
    assert g.missing([POSE, MAP]) == [POSE]  # pose 0 is released too, and has not come
    g.note(POSE, 0)
    assert g.ready([POSE, MAP], 1.0)
    g.finish({PATH: -1})
    g.on_step(step_msg(1, ("planner",), {POSE: 2, MAP: 1}), 2.0)
    g.note(POSE, 2)
    assert g.missing([POSE, MAP]) == [MAP]
    assert not g.ready([POSE, MAP], 2.5)
    g.note(MAP, 2)  # a later map overtook the released one: still missing
    assert g.missing([POSE, MAP]) == [MAP]
    g.note(MAP, 1)
    assert g.ready([POSE, MAP], 2.5)
    assert g.releases(MAP, 1) and not g.releases(MAP, 2)  # the later one waits for its step
    assert g.releases(GOAL, 9)  # nobody in the barrier publishes it: taken now
    a = g.finish({PATH: 0})
    assert (a.step, a.participant, a.outputs) == (1, "planner", {PATH: 0})


def test_a_latched_sample_from_before_the_run_is_waited_for() -> None:
    # The mapper's first map was published before the join (the planner fetches it from the
    # router's store): step 0 releases it, and the planner waits for it, whatever came first.
    g = Gate("planner")
    g.seen(MAP, 0)  # a sample from before the planner was a participant: handled at once
    g.on_step(step_msg(JOIN_STEP, ("planner",), {POSE: -1}), 0.0)
    g.finish({})
    g.on_step(step_msg(0, ("planner",), {POSE: -1, MAP: 1, PATH: 3}), 0.0)
    assert g.missing([POSE, MAP, PATH], latched={MAP}) == [MAP]  # map 1 has not come
    g.seen(MAP, 1)
    assert g.missing([POSE, MAP, PATH], latched={MAP}) == []  # path 3 is not latched


def test_a_gate_takes_a_step_without_a_lost_sample_after_its_input_timeout() -> None:
    g = Gate("controller", input_timeout_s=2.0)
    g.on_step(step_msg(JOIN_STEP, ("controller",), {POSE: -1}), 0.0)
    g.finish({})
    g.on_step(step_msg(0, ("controller",), {POSE: 3}), 10.0)
    assert not g.ready([POSE], 11.9)
    assert g.ready([POSE], 12.1)


def test_a_gate_answers_a_repeated_step_again_and_ignores_older_ones() -> None:
    g = Gate("mapper")
    g.on_step(step_msg(JOIN_STEP, ("mapper",), {}), 0.0)
    first = g.finish({MAP: 0})
    assert g.on_step(step_msg(JOIN_STEP, ("mapper",), {}), 0.3) == first
    g.on_step(step_msg(0, ("mapper",), {}), 0.5)
    g.finish({MAP: 0})
    assert g.on_step(step_msg(JOIN_STEP, ("mapper",), {}), 0.6) is None
    assert g.pending is None


def test_a_restarted_gate_takes_its_first_step_with_what_it_has() -> None:
    g = Gate("controller")  # a fresh process: the step being waited for is its first
    g.on_step(step_msg(812, ("controller",), {POSE: 4000, MAP: 7}), 0.0)
    assert g.participant and g.missing([POSE, MAP]) == []
    assert g.ready([POSE, MAP], 0.0)


def test_a_producer_that_restarted_numbers_anew_and_is_released() -> None:
    g = Gate("planner")
    g.on_step(step_msg(JOIN_STEP, ("planner",), {}), 0.0)
    g.finish({})
    g.on_step(step_msg(0, ("planner",), {MAP: 40}), 0.0)
    g.note(MAP, 40)
    g.finish({})
    g.on_step(step_msg(1, ("planner",), {MAP: 41}), 0.0)
    assert g.missing([MAP]) == [MAP]
    g.note(MAP, 41)
    g.finish({})
    g.on_step(step_msg(2, ("planner",), {MAP: 0}), 0.1)  # the mapper restarted: 0 < 41
    assert g.missing([MAP]) == [] and g.releases(MAP, 0) and g.releases(MAP, 39)


def test_a_gate_that_is_not_named_or_leaves_holds_nothing() -> None:
    g = Gate("mission")
    g.on_step(step_msg(JOIN_STEP, ("controller",), {}), 0.0)
    assert not g.participant
    g.on_step(step_msg(JOIN_STEP, ("controller", "mission"), {}), 0.0)
    assert g.participant
    g.ack_ready = False  # holding its answer back until its goal is out
    assert not g.ready([], 5.0)
    g.ack_ready, g.leave = True, True
    assert g.ready([], 5.0)
    assert g.finish({GOAL: 0}).leave and not g.participant


def test_the_simulators_samples_are_taken_in_first() -> None:
    items = [(MAP, 2), (POSE, 9), (PATH, 1), (SCAN, 3), (POSE, 8)]
    got = sorted(items, key=lambda kv: release_order(*kv))
    assert got == [(POSE, 8), (POSE, 9), (SCAN, 3), (MAP, 2), (PATH, 1)]


# ------------------------------------------------------------------------------ a whole run


@dataclass(order=True)
class _Delivery:
    at_s: float
    n: int
    to: str = field(compare=False)
    key: str = field(compare=False)
    seq: int = field(compare=False)
    value: int = field(compare=False)


@dataclass
class _Participant:
    """A fake participant: publishes on `out`, its value a function of what it took in."""

    name: str
    out: str
    reads: tuple[str, ...]
    gate: Gate = field(init=False)
    held: list[tuple[str, int, int]] = field(default_factory=list)
    state: int = 0
    seq: int = -1
    taken: list[tuple[int, str, int, int]] = field(default_factory=list)  # step, key, seq, value
    work_s: float = 0.001
    alive: bool = True
    steps: list[int] = field(default_factory=list)  # the steps it answered

    def __post_init__(self) -> None:
        self.gate = Gate(self.name)


class _Run:
    """The simulator's loop, three participants and a network with random delays."""

    def __init__(self, seed: int, steps: int, timeouts: dict[str, float] | None = None) -> None:
        self.rng = random.Random(seed)
        self.now = 0.0
        self.n = 0
        self.net: list[_Delivery] = []
        self.sim_seq = {SCAN: -1, POSE: -1}
        self.steps = steps
        self.parts = {
            "mapper": _Participant("mapper", MAP, (SCAN,), work_s=0.02),
            "planner": _Participant("planner", PATH, (POSE, MAP)),
            "controller": _Participant("controller", CMD, (POSE, MAP, PATH)),
        }
        self.barrier = Barrier(timeouts or dict.fromkeys(self.parts, 1.0), join_timeout_s=5.0)
        self.commands: list[tuple[int, int]] = []
        self.cmd_values: dict[int, int] = {}
        self.failures: list[tuple[float, str]] = []
        self.kill: tuple[str, int] | None = None  # (participant, at step)
        self.restart_after_s = 0.0
        self.restarted_at = 0.0

    def send(self, to: str, key: str, seq: int, value: int) -> None:
        self.n += 1
        delay = self.rng.uniform(0.0, 0.05)  # wide enough that later samples overtake
        heapq.heappush(self.net, _Delivery(self.now + delay, self.n, to, key, seq, value))

    def publish(self, key: str, seq: int, value: int) -> None:
        for p in self.parts.values():
            if key in p.reads:
                self.send(p.name, key, seq, value)
        if key == CMD:
            self.send("sim", key, seq, value)

    def deliver_until(self, t: float) -> None:
        while self.net and self.net[0].at_s <= t:
            d = heapq.heappop(self.net)
            self.now = max(self.now, d.at_s)
            if d.to == "sim":
                self.cmd_values[d.seq] = d.value
                continue
            p = self.parts[d.to]
            if not p.alive:
                continue
            p.gate.note(d.key, d.seq)
            p.held.append((d.key, d.seq, d.value))
        self.now = max(self.now, t)

    def take_steps(self, step: LockstepStep) -> None:
        for p in self.parts.values():
            if not p.alive:
                continue
            again = p.gate.on_step(step, self.now)
            if again is not None:
                self.barrier.ack(again)
            if not p.gate.ready(p.reads, self.now):
                continue
            take = sorted(
                (h for h in p.held if p.gate.releases(h[0], h[1])),
                key=lambda h: release_order(h[0], h[1]),
            )
            p.held = [h for h in p.held if not p.gate.releases(h[0], h[1])]
            for key, seq, value in take:
                p.taken.append((step.step, key, seq, value))
                p.state = (p.state * 31 + value + seq) % 1_000_003
            if step.step >= 0:
                p.seq += 1
                self.publish(p.out, p.seq, p.state)
            self.now += p.work_s
            p.steps.append(step.step)
            self.barrier.ack(p.gate.finish({p.out: p.seq}))

    def run(self) -> None:
        b = self.barrier
        for k in range(JOIN_STEP, self.steps):
            if k >= 0:  # the world's samples of this instant go out before the step
                for key in (POSE, SCAN):
                    if key == POSE or k % 2 == 0:
                        self.sim_seq[key] += 1
                        self.publish(key, self.sim_seq[key], 1000 * k + len(key))
            if self.kill is not None and self.kill[1] == k:
                self.parts[self.kill[0]].alive = False
                self.restarted_at = self.now + self.restart_after_s
            b.begin(k, self.now)
            msg = b.message(k, 50, dict(self.sim_seq))  # -1 at the join: nothing yet
            while not b.complete():
                dead = self.kill is not None and not self.parts[self.kill[0]].alive
                if dead and self.restart_after_s and self.now >= self.restarted_at:
                    assert self.kill is not None
                    old = self.parts[self.kill[0]]
                    new = _Participant(old.name, old.out, old.reads, work_s=old.work_s)
                    new.seq = -1  # a new process numbers its samples anew
                    self.parts[old.name] = new
                for name in b.poll(self.now):
                    self.failures.append((self.now, b.describe_failure(name, self.now)))
                self.take_steps(msg)
                if b.complete():
                    break
                if self.now > 60.0:
                    return  # a run that would hang
                self.deliver_until(self.now + 0.001)
            want = b.released.get(CMD)
            if want is not None and want >= 0:
                while want not in self.cmd_values:
                    self.deliver_until(self.now + 0.001)
                self.commands.append((k, self.cmd_values[want]))


def test_a_run_takes_the_same_samples_at_the_same_steps_whatever_the_network_does() -> None:
    runs = []
    for seed in range(6):
        r = _Run(seed, steps=40)
        r.run()
        runs.append(r)
    first = runs[0]
    assert len(first.commands) == 40 and not first.failures
    # The pipeline: the mapper takes scans at once, the planner the mapper's map a step
    # later, the controller the planner's path a step after that.
    assert (1, MAP, 0) in [(s, k, q) for s, k, q, _ in first.parts["planner"].taken]
    assert (2, PATH, 1) in [(s, k, q) for s, k, q, _ in first.parts["controller"].taken]
    for r in runs[1:]:
        for name, p in r.parts.items():
            assert p.taken == first.parts[name].taken, name
        assert r.commands == first.commands


def test_a_dead_participant_fails_the_run_within_its_timeout_and_never_hangs() -> None:
    r = _Run(1, steps=30, timeouts={"mapper": 1.0, "planner": 1.0, "controller": 0.5})
    r.kill = ("controller", 12)
    r.run()
    assert r.failures, "no failure named"
    t, why = r.failures[0]
    assert "'controller'" in why and "step 12" in why and "0.5 s" in why
    assert 0.5 < t - r.barrier.started_s < 0.51  # named as soon as its timeout has passed
    assert r.barrier.step == 12 and len(r.failures) == 1  # the world waits; named once


def test_a_restarted_participant_rejoins_and_the_run_goes_on() -> None:
    r = _Run(2, steps=40, timeouts={"mapper": 1.0, "planner": 1.0, "controller": 0.5})
    r.kill = ("controller", 12)
    r.restart_after_s = 2.0  # longer than its timeout: named, then back
    r.run()
    assert [why for _, why in r.failures if "'controller'" in why]
    assert len(r.commands) >= 40 - 13  # steps after the restart were commanded
    assert r.barrier.failed() == [] and r.barrier.step == 39
    restarted = r.parts["controller"]
    assert restarted.steps[:2] == [12, 13]  # it took the step being waited for, then on
