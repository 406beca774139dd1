"""Stepping over: the same mission on footstep plans and on velocity commands.

The `threshold` world joins two rooms by a doorway with a cable protector across it (7 cm
high, 12 cm deep) and by a long way round the end of the wall between them; `clutter` strews
the middle of a room with 6 cm pucks and cables, leaving no way a wheel could take. On
footstep plans (`[robot] command_interface = "footsteps"`) the mapper prices what is low and
shallow enough as steppable, the planner lays every sole clear of it and the walker lands on
them; on velocity commands all of it is an obstacle like any other, and the robot walks round
(or, in the clutter, finds no way). Real processes under supervisord, in lockstep, live
mapping; a contact with anything fails a mission.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from proto.robot import DIGIT, CommandInterface
from services.stack.mission import MissionReport, run_mission
from sim.world import load_world, sole_outline

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

DOOR_X_M = 6.0  # threshold: the wall between the rooms, and the protector across its doorway
# World, its start-to-goal straight line (m), and how velocity walking must end there: round
# the long way (a detour at least this much longer), or with no way at all (None).
WORLDS = [("threshold", 8.0, 3.0), ("clutter", 7.0, None)]


def _mission(world: str, interface: CommandInterface, tmp_path: Path) -> MissionReport:
    return run_mission(
        world,
        None,
        lockstep=True,
        run_dir=tmp_path / interface,
        convert_rrd=False,
        timeout_s=400.0,
        command_interface=interface,
    )


@pytest.mark.parametrize(("world", "straight_m", "detour_m"), WORLDS)
def test_footstep_plans_step_over_what_velocity_walking_must_go_round(
    world: str, straight_m: float, detour_m: float | None, tmp_path: Path
) -> None:
    feet = _mission(world, "footsteps", tmp_path)
    assert feet.success, feet.reason
    assert feet.contacts == 0
    assert feet.command_interface == "footsteps"
    # The body keeps the margin (less the tracking allowance) from everything taller than
    # what the soles step over.
    assert feet.min_clearance_m >= DIGIT.safety_margin_m - 0.05, feet.min_clearance_to
    # Across, not round: barely longer than the straight line.
    assert feet.walked_length_m < straight_m + 1.5, feet.walked_length_m
    # No sole at touchdown touched anything, what it stepped over included. (Planned soles
    # keep the sole margin from the map of their time; one planted before a nearby thing was
    # seen may find it nearer than the margin, never under it.)
    assert feet.min_feet_clearance_m > 0.0, (feet.min_feet_clearance_m, feet.min_feet_clearance_to)

    walk = _mission(world, "velocity", tmp_path)
    assert walk.command_interface == "velocity"
    assert walk.contacts == 0, walk.reason  # never by stepping on what it cannot step over
    if detour_m is None:
        assert not walk.success and "no_path" in walk.reason, walk.reason
    else:
        assert walk.success, walk.reason
        assert walk.walked_length_m > straight_m + detour_m, walk.walked_length_m
    print(
        f"{world}: footsteps {feet.walked_length_m:.2f} m in {feet.time_s:.1f} s; "
        f"velocity {'reached' if walk.success else walk.reason}, "
        f"{walk.walked_length_m:.2f} m in {walk.time_s:.1f} s"
    )


def test_the_protector_is_between_the_soles_of_one_step() -> None:
    """The world is what the test above says: the protector spans the doorway, lower than the
    step-over height and shallower than a step can straddle."""
    world = load_world("threshold")
    st, env = DIGIT.stepping, DIGIT.envelope
    boxes = world.boxes
    i = int(np.argmin(np.abs(boxes[:, 0] - DOOR_X_M) + np.abs(boxes[:, 1] - 1.8)))
    depth_m, height_m = 2 * boxes[i, 2], boxes[i, 5]
    assert 0.03 <= height_m < st.step_over_height_m
    assert depth_m + 2 * st.sole_margin_m + env.sole_length_m <= st.step_length_max_m
    # A sole either side of it at the longest step touches nothing.
    for x in (DOOR_X_M - st.step_length_max_m / 2, DOOR_X_M + st.step_length_max_m / 2):
        d = world.distance_to_obstacles(
            sole_outline(x, 1.8, 0.0, env.sole_length_m, env.sole_width_m)
        )
        assert d.min() >= st.sole_margin_m
