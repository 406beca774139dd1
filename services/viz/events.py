"""The text of the events a viewer shows (goals, plans, follower states, contacts).

Shared by the Rerun mapping (`services.viz.mapping`, its `events` TextLog) and the Foxglove
export (`services.export.foxglove`, its `foxglove.Log` channel), so both tools tell the same
story. Pure functions from messages to `(level, text)`; levels are the strings below.
"""

from __future__ import annotations

from typing import Final, Literal

from proto.messages import ContactEvent, ControllerStatus, Path, PositionGoal

Level = Literal["info", "warn", "error"]

# A path's `min_clearance_m` at or above this is a "no obstacle in reach" sentinel (planners
# report 1e6 m when the map holds no obstacle near the path), not a distance.
CLEARANCE_SENTINEL_M: Final = 1.0e5
GOAL_ID_CHARS: Final = 24  # ids longer than this are shortened in texts


def short_id(goal_id: str) -> str:
    """A goal id short enough to read in a log line (the head and the tail kept)."""
    if len(goal_id) <= GOAL_ID_CHARS:
        return goal_id
    keep = (GOAL_ID_CHARS - 1) // 2
    return f"{goal_id[:keep]}…{goal_id[-keep:]}"


def clearance_text(min_clearance_m: float) -> str:
    """`clearance 0.52 m`, or what the sentinel means."""
    if min_clearance_m >= CLEARANCE_SENTINEL_M:
        return "no obstacle within reach of the path"
    return f"clearance {min_clearance_m:.2f} m"


def goal_event(msg: PositionGoal) -> tuple[Level, str]:
    return (
        "info",
        f"goal {short_id(msg.goal_id)!r} at ({msg.x:.2f}, {msg.y:.2f}) via {msg.planner}",
    )


def path_event(msg: Path, n_waypoints: int) -> tuple[Level, str]:
    gid = short_id(msg.goal_id)
    if msg.status != "ok":
        return "warn", f"plan for goal {gid!r} failed: {msg.status} {msg.message}".strip()
    return (
        "info",
        f"path for goal {gid!r} by {msg.planner}: {msg.length_m:.2f} m, "
        f"{n_waypoints} waypoints, {msg.planning_time_ms:.1f} ms, "
        f"{clearance_text(msg.min_clearance_m)}",
    )


def status_event(msg: ControllerStatus) -> tuple[Level, str]:
    """The text of a follower's state change (the caller decides that it changed)."""
    who = msg.controller or "controller"
    level: Level = "warn" if msg.state in ("blocked", "stopped_by_gate") else "info"
    return level, f"{who}: {msg.state}" + (f" ({msg.message})" if msg.message else "")


def contact_event(msg: ContactEvent) -> tuple[Level, str]:
    return "error", f"contact with {msg.other!r}, depth {msg.depth_m:.3f} m"
