"""What the mapper publishes, built from a grid: cost grid, circle set and their messages."""

from __future__ import annotations

import msgspec
import numpy as np

from proto import codec, keys
from proto.messages import INSCRIBED_INFLATED_OBSTACLE, LETHAL_OBSTACLE, NO_INFORMATION
from proto.robot import DIGIT
from services.mapper.circles import circle_metrics
from services.mapper.costs import STEPPABLE_COST, straddle_depth_m
from services.mapper.maps import GridMap
from services.mapper.node import MapperConfig
from services.mapper.products import (
    SafetySettings,
    build_circles,
    build_costs,
    circle_message,
    cost_message,
)


def grid_with_unknown() -> GridMap:
    occ = np.zeros((40, 60), np.int8)
    occ[10:12, 5:40] = 100
    occ[30:, 50:] = -1
    return GridMap(occupancy=occ, resolution_m=0.05, origin_x=-1.0, origin_y=2.0)


def test_static_and_live_settings_treat_unknown_differently():
    cfg = MapperConfig()
    g = grid_with_unknown()
    static = build_costs(g, cfg.safety(live=False))
    live = build_costs(g, cfg.safety(live=True))
    assert (static[30:, 50:] == NO_INFORMATION).all()
    assert (live[30:, 50:] == 0).all()
    assert (static[10:12, 5:40] == LETHAL_OBSTACLE).all()
    # 0.35 m margin at 5 cm: 7 cells beside the wall are >= 253, the 9th is not.
    assert (live[12:19, 20] >= INSCRIBED_INFLATED_OBSTACLE).all()
    assert live[20, 20] < INSCRIBED_INFLATED_OBSTACLE


def test_layer_method_uses_strict_layers_then_lenient_ones():
    g = grid_with_unknown()
    c = build_costs(g, SafetySettings(cost_method="layers", unknown_cost=0))
    column = c[12:25, 20]
    assert list(column[:7]) == [254] * 7 and list(column[7:9]) == [128, 64]
    assert (column[9:] == 0).all()


def test_circles_and_messages_round_trip():
    g = grid_with_unknown()
    s = SafetySettings()
    for method in ("thesis", "cover"):
        centers, radii = build_circles(g, s, method)
        m = circle_metrics(g.occupied(), g.free(), 0.05, (-1.0, 2.0), centers, radii)
        assert m.coverage == 1.0
        msg = circle_message(g, centers, radii, method, 0.35)
        back = codec.decode(keys.CIRCLES.key(), codec.encode(msg))
        np.testing.assert_array_equal(back.centers.to_numpy((None, 2)), centers)  # type: ignore[attr-defined]
        assert back.bounds == (-1.0, 2.0, -1.0 + 3.0, 2.0 + 2.0)  # type: ignore[attr-defined]
    costs = build_costs(g, s)
    cmsg = cost_message(g, costs, "inflation", source_stamp_ns=5)
    back = codec.decode(keys.COSTMAP.key(), codec.encode(cmsg))
    np.testing.assert_array_equal(back.data.to_numpy((40, 60)), costs)  # type: ignore[attr-defined]
    assert back.source_stamp_ns == 5  # type: ignore[attr-defined]


def _room_with_strips() -> tuple[GridMap, np.ndarray]:
    """A 4 x 3 m floor with a wall along its bottom, a cable (its column top at the step-over
    height: what it holds is lower; 10 cm deep), a low platform (as high, 1 m deep) and a
    tall step (15 cm, 10 cm deep) across it; heights are the mapper's voxel tops."""
    occ = np.zeros((60, 80), np.int8)
    h = np.zeros((60, 80), np.float32)
    occ[0:2, :], h[0:2, :] = 100, 1.66  # wall
    occ[:, 20:22], h[:, 20:22] = 100, 0.10  # cable
    occ[:, 40:60], h[:, 40:60] = 100, 0.10  # platform
    occ[:, 70:72], h[:, 70:72] = 100, 0.15  # tall step
    return GridMap(occupancy=occ, resolution_m=0.05), h


def test_a_footstep_walker_may_cross_a_cable_at_a_price_and_nothing_else():
    """With the robot on footstep plans the cable is crossed at STEPPABLE_COST (no inflation
    around it); the platform (deeper than a step can straddle), the tall step and the wall stay
    obstacles with their margin; velocity walking keeps the cable an obstacle too."""
    g, h = _room_with_strips()
    robot = msgspec.structs.replace(DIGIT, command_interface="footsteps")
    feet = MapperConfig(robot=robot).safety(live=True)
    assert feet.step_over_height_m == DIGIT.stepping.step_over_height_m
    assert feet.step_over_depth_m == straddle_depth_m(DIGIT)
    c = build_costs(g, feet, h)
    assert (c[10:, 20:22] == STEPPABLE_COST).all()
    assert (c[10:, 17:20] < STEPPABLE_COST).all() and (c[10:, 22:25] < STEPPABLE_COST).all()
    # The platform's rim is within a straddle of the floor, but its inside is not: it stays an
    # obstacle, and its margin covers the rim.
    assert (c[:, 40:60] >= INSCRIBED_INFLATED_OBSTACLE).all()
    assert (c[:, 45:55] == LETHAL_OBSTACLE).all()
    assert (c[:, 70:72] == LETHAL_OBSTACLE).all()
    assert (c[0:2, 30] == LETHAL_OBSTACLE).all()
    assert (c[2:9, 30] >= INSCRIBED_INFLATED_OBSTACLE).all()  # the wall keeps its margin
    centers, radii = build_circles(g, feet, heights_m=h)
    near_cable = np.abs(centers[:, 0] - 1.05) < 0.05 + radii
    assert not near_cable[centers[:, 1] > 0.6].any()  # no circle on the cable
    walking = MapperConfig(robot=DIGIT)
    c2 = build_costs(g, walking.safety(live=True), h)
    assert (c2[:, 20:22] == LETHAL_OBSTACLE).all()
