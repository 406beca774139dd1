"""People walking routes through a world: where each one is at any simulated time.

Pure (floats in, floats out; no MuJoCo): `sim.core` moves a kinematic body per person from it.
A person walks a polyline of waypoints at a constant speed, stands `pause_s` at each waypoint,
and either goes round (`loop`: back from the last waypoint to the first) or turns back at
both ends (`back_and_forth`). Position is a function of time alone, so a run repeats to the
bit; `start_s` shifts a person along their own timeline (people who share a route do not
walk in step).

A person who `sees_robot` (the default) stops where they are while the robot stands in
their way: its body within `YIELD_GAP_M` of theirs, ahead of them (within `YIELD_HALF_ANGLE_RAD`
of their walking direction), and walks on once it is not. Standing still is their own clock
stopping: `sim.core` keeps one clock per person, advanced by every step they walk, and places
them at `at(own clock)`, so the route, its pauses and its timing are kept and a lockstep run
still repeats to the bit (the robot's pose at each step decides). A person who does not see
the robot walks their timeline regardless, into its path if it is there: the robot must yield.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Literal

RouteMode = Literal["loop", "back_and_forth"]
XY = tuple[float, float]

# A seeing person stops while the robot's body is this close to theirs (m, surface to surface)
# and ahead of them: about an arm's length, the room people keep from a stranger in a
# corridor (Hall's personal distance).
YIELD_GAP_M = 0.6
YIELD_HALF_ANGLE_RAD = math.radians(60.0)  # "ahead": within this of their walking direction


@dataclass(frozen=True)
class Person:
    """A person's body (an upright cylinder of `radius_m`, `height_m`) and route."""

    name: str
    route: tuple[XY, ...]  # waypoints, map frame (m); two or more
    speed_mps: float
    mode: RouteMode = "back_and_forth"
    pause_s: float = 0.0  # standing at each waypoint
    start_s: float = 0.0  # offset along the timeline (s)
    radius_m: float = 0.25
    height_m: float = 1.7
    sees_robot: bool = True  # stops for the robot in their way (see the module docstring)
    # The timeline, from the route: each leg (from, to), when it starts (after the pause at
    # its start) and ends, and the period (every leg once).
    legs: tuple[tuple[XY, XY], ...] = field(init=False, repr=False)
    starts: tuple[float, ...] = field(init=False, repr=False)
    ends: tuple[float, ...] = field(init=False, repr=False)
    period_s: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if len(self.route) < 2:
            raise ValueError(f"person {self.name!r}: a route needs two waypoints or more")
        if not self.speed_mps > 0:
            raise ValueError(f"person {self.name!r}: speed must be positive")
        pts = self.route
        seq = (*pts, pts[0]) if self.mode == "loop" else (*pts, *pts[-2::-1])
        legs = tuple((seq[i], seq[i + 1]) for i in range(len(seq) - 1))
        if sum(math.dist(a, b) for a, b in legs) <= 0:
            raise ValueError(f"person {self.name!r}: the route's waypoints all coincide")
        starts: list[float] = []
        ends: list[float] = []
        t = 0.0
        for a, b in legs:
            t += self.pause_s
            starts.append(t)
            t += math.dist(a, b) / self.speed_mps
            ends.append(t)
        object.__setattr__(self, "legs", legs)
        object.__setattr__(self, "starts", tuple(starts))
        object.__setattr__(self, "ends", tuple(ends))
        object.__setattr__(self, "period_s", t)

    def at(self, t_s: float) -> tuple[float, float, float]:
        """Centre x, y (m) and heading (rad) at simulated time `t_s`."""
        legs, starts, ends = self.legs, self.starts, self.ends
        u = (t_s + self.start_s) % self.period_s
        i = min(bisect.bisect_right(starts, u) - 1, len(legs) - 1)
        if i < 0:  # pausing at the first waypoint, before the first leg
            (a, b), f = legs[0], 0.0
        else:
            (a, b) = legs[i]
            f = 1.0 if u >= ends[i] else (u - starts[i]) / (ends[i] - starts[i])
            if u >= ends[i] and i + 1 < len(legs):  # pausing at the next leg's start
                (a, b), f = legs[i + 1], 0.0
        heading = math.atan2(b[1] - a[1], b[0] - a[0])
        return a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f, heading

    def gives_way(
        self, x: float, y: float, heading: float, robot_x: float, robot_y: float, robot_r: float
    ) -> bool:
        """Whether this person, at (x, y) walking along `heading` (rad), stops for a robot of
        radius `robot_r` centred at (robot_x, robot_y) (m, map frame)."""
        if not self.sees_robot:
            return False
        dx, dy = robot_x - x, robot_y - y
        d = math.hypot(dx, dy)
        if d - self.radius_m - robot_r > YIELD_GAP_M:
            return False
        if d == 0.0:
            return True
        return (dx * math.cos(heading) + dy * math.sin(heading)) / d >= math.cos(
            YIELD_HALF_ANGLE_RAD
        )
