"""The stack's clock: simulation time when the simulator publishes it, wall time otherwise.

Services never read `time.time()` for decisions; they ask `StackClock.now_ns()`. Once a `Clock`
message has arrived the clock follows it exactly (no extrapolation), so lockstep runs and
replays see the same times; before that it reads wall time. Timers (`Timer`) fire on this
clock, and are re-phased when the source switches from wall to simulation time.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

NS_PER_S = 1_000_000_000


class StackClock:
    """Thread-safe clock that follows the simulator's `Clock` messages when present."""

    def __init__(self, follow_sim: bool = True) -> None:
        self._follow_sim = follow_sim
        self._sim_ns: int | None = None
        self._lock = threading.Lock()
        self.source_changes = 0  # bumps when wall -> sim, so timers can re-phase

    @property
    def is_sim(self) -> bool:
        return self._sim_ns is not None

    def update(self, stamp_ns: int) -> None:
        """Advance to a simulator clock reading (monotonic: older readings are ignored)."""
        if not self._follow_sim:
            return
        with self._lock:
            if self._sim_ns is None:
                self.source_changes += 1
                self._sim_ns = stamp_ns
            elif stamp_ns > self._sim_ns:
                self._sim_ns = stamp_ns

    def now_ns(self) -> int:
        sim = self._sim_ns
        return sim if sim is not None else time.time_ns()

    def now_s(self) -> float:
        return self.now_ns() / NS_PER_S


@dataclass
class Timer:
    """A periodic callback on the stack clock; `callback(now_ns)` runs in the node's loop."""

    period_ns: int
    callback: Callable[[int], None]
    next_ns: int = 0
    phase: int = field(default=-1)  # clock.source_changes the deadline was computed under

    def due(self, clock: StackClock) -> bool:
        now = clock.now_ns()
        if self.phase != clock.source_changes:
            self.phase = clock.source_changes
            self.next_ns = now + self.period_ns
            return False
        return now >= self.next_ns

    def fire(self, clock: StackClock) -> None:
        now = clock.now_ns()
        # Skip missed periods instead of firing a burst after a stall.
        self.next_ns += self.period_ns * max(1, (now - self.next_ns) // self.period_ns + 1)
        self.callback(now)

    def wall_wait_s(self, clock: StackClock) -> float | None:
        """Wall seconds until due, when on wall time (None when driven by sim clock)."""
        if clock.is_sim:
            return None
        return max(0.0, (self.next_ns - clock.now_ns()) / NS_PER_S)
