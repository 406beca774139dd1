"""What the mapper publishes, built from a grid: cost grid, circle set and their messages."""

from __future__ import annotations

import numpy as np

from proto import codec, keys
from proto.messages import INSCRIBED_INFLATED_OBSTACLE, LETHAL_OBSTACLE, NO_INFORMATION
from services.mapper.circles import circle_metrics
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
