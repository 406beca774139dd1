"""Typed planning failures, shared by the A* and sampling cores.

Each failure carries the `Path.status` value it is reported under, so the node and the CLI turn
any of them into a `Path` message (or a JSON object) with a status and a clear message.
"""

from __future__ import annotations

from typing import ClassVar

from proto.messages import PathStatus


class PlanningError(RuntimeError):
    """A plan could not be produced; `status` is the `Path.status` it maps to."""

    status: ClassVar[PathStatus] = "no_path"


class StartInCollision(PlanningError):  # noqa: N818 (typed failures, named as docs/design.md names them)
    """The start lies inside an obstacle (a lethal cell, or within the margin of a circle)."""

    status: ClassVar[PathStatus] = "start_in_collision"


class GoalInCollision(PlanningError):  # noqa: N818 (typed failures, named as docs/design.md names them)
    """The goal lies inside an obstacle or too close to one for the robot to stand there."""

    status: ClassVar[PathStatus] = "goal_in_collision"


class NoPath(PlanningError):  # noqa: N818 (typed failures, named as docs/design.md names them)
    """No collision-free path joins start and goal (proved on the grid / raster)."""

    status: ClassVar[PathStatus] = "no_path"


class Timeout(PlanningError):  # noqa: N818 (typed failures, named as docs/design.md names them)
    """The planner's time or iteration budget ran out before an exact solution was found."""

    status: ClassVar[PathStatus] = "timeout"


class InvalidRequest(PlanningError, ValueError):  # noqa: N818 (typed failures, named as docs/design.md names them)
    """The request itself is malformed: unknown planner, point outside the map, bad option."""

    status: ClassVar[PathStatus] = "invalid_request"
