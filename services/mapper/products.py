"""From an occupancy grid to what the mapper publishes: cost grid and circle set (pure core).

`SafetySettings` holds the knobs shared by the node and `footpath map`; `build_costs` and
`build_circles` turn a `GridMap` into numpy results, `cost_message` / `circle_message` into the
`CostGrid` / `CircleSet` messages.

Strict margin: the cost grid marks every cell whose centre lies within `margin_m` of an
obstacle cell as at least 253 (inscribed), so an A* path over cells below 253 keeps the margin.
With `margin_to_cell_edge` (default) the distance is measured exactly to the obstacle cell's
square rather than its centre, so the margin holds against the whole occupied square.
Discrete layers: when `layer_costs` is empty, enough strict layers (254) to keep the same
margin (`strict_layers`), then `lenient_layers`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from proto.arrays import Array
from proto.messages import (
    LETHAL_OBSTACLE,
    NO_INFORMATION,
    CircleSet,
    CostGrid,
    Header,
    Pose2D,
)
from proto.robot import DIGIT
from services.mapper.circles import cover_circles, thesis_circles
from services.mapper.costs import STEPPABLE_COST, inflation_costs, layer_costs, steppable_cells
from services.mapper.maps import GridMap

CostMethod = Literal["inflation", "layers"]
CircleMethod = Literal["cover", "thesis"]


@dataclass(frozen=True)
class SafetySettings:
    """Safety-layer and circle settings (metres, Nav2 cost values)."""

    occupied_threshold: int = 50  # occupancy >= this is an obstacle
    # The robot's strict safety margin and body radius (the `[robot]` table's; the mapper node
    # passes its own robot's); the 253 zone is the larger of the two.
    margin_m: float = DIGIT.safety_margin_m
    margin_to_cell_edge: bool = True  # measure the margin to obstacle squares, not centres
    inscribed_radius_m: float = DIGIT.footprint_radius_m
    inflation_radius_m: float = 0.8  # graded costs out to here
    cost_scaling_factor: float = 5.0  # Nav2 k in 252·exp(-k·(d - r_inscribed)), 1/m
    cost_method: CostMethod = "inflation"
    layer_costs: tuple[int, ...] = ()  # explicit thesis layers; () = strict reach + lenient
    lenient_layers: tuple[int, ...] = (128, 64)
    unknown_cost: int = NO_INFORMATION  # cost of unknown cells (0 = plan through them)
    circle_method: CircleMethod = "cover"
    r_th_m: float | None = None  # Algorithm 1 threshold radius (None = one cell)
    r0_m: float | None = None  # Algorithm 1 default radius (None = one cell)
    cover_slack_m: float = -1.0  # < 0: the default 0.2 cell
    max_circles: int = 0  # 0 = no bound beyond one circle per occupied cell
    circles_into_unknown: bool = False  # let cover circles grow into unknown space
    # A walker on footstep plans (`RobotSpec.command_interface`): occupied cells lower than
    # this (m) in strips no deeper than `step_over_depth_m` are crossed at STEPPABLE_COST
    # instead of being obstacles (costs.steppable_cells). 0 = every occupied cell is one.
    step_over_height_m: float = 0.0
    step_over_depth_m: float = 0.0

    def strict_reach_m(self) -> float:
        """Distance (centre to centre, m) inside which cells must be at least 253."""
        return max(self.inscribed_radius_m, self.margin_m)

    def strict_layers(self, resolution_m: float) -> int:
        """Number of strict 8-connected layers that keep the margin.

        A cell of layer L lies at least L - 1/2 cells from an obstacle square (L cells from its
        centre); the first passable layer needs that to reach the margin.
        """
        m = self.strict_reach_m() / resolution_m
        if self.margin_to_cell_edge:
            return max(math.ceil(m + 0.5 - 1e-9) - 1, 0)
        return max(math.ceil(m - 1e-9), 0)


def _obstacles(
    grid: GridMap, s: SafetySettings, heights_m: npt.ArrayLike | None
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_] | None]:
    """The obstacle cells of `grid`, and the steppable ones taken out of them (or None)."""
    occ = grid.occupied(s.occupied_threshold)
    if s.step_over_height_m <= 0.0 or heights_m is None:
        return occ, None
    low = steppable_cells(
        occ, heights_m, grid.resolution_m, s.step_over_height_m, s.step_over_depth_m
    )
    return occ & ~low, low


def build_costs(
    grid: GridMap, s: SafetySettings, heights_m: npt.ArrayLike | None = None
) -> npt.NDArray[np.uint8]:
    """The cost grid (uint8 (H, W), Nav2 values) of `grid` under settings `s`; with the
    column heights (m, (H, W)) and a step-over height in `s`, steppable cells cost
    STEPPABLE_COST (or more, inside another obstacle's inflation) instead of being obstacles."""
    occ, low = _obstacles(grid, s, heights_m)
    costs = _costs(grid, s, occ)
    if low is not None:
        costs[low] = np.maximum(costs[low], STEPPABLE_COST)
    return costs


def _costs(grid: GridMap, s: SafetySettings, occ: npt.NDArray[np.bool_]) -> npt.NDArray[np.uint8]:
    unknown = grid.unknown()
    res = grid.resolution_m
    if s.cost_method == "inflation":
        reach = s.strict_reach_m()
        return inflation_costs(
            occ,
            res,
            reach,
            max(s.inflation_radius_m, reach),
            s.cost_scaling_factor,
            unknown=unknown,
            unknown_cost=s.unknown_cost,
            strict_edge_radius_m=s.margin_m if s.margin_to_cell_edge else None,
        )
    layers = s.layer_costs
    if not layers:
        layers = (LETHAL_OBSTACLE,) * s.strict_layers(res) + tuple(s.lenient_layers)
    return layer_costs(occ, layers, unknown=unknown, unknown_cost=s.unknown_cost)


def build_circles(
    grid: GridMap,
    s: SafetySettings,
    method: CircleMethod | None = None,
    heights_m: npt.ArrayLike | None = None,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Circle centres (N, 2) m and radii (N,) m of `grid`'s obstacles (steppable cells left
    out, as in `build_costs`)."""
    occ, _ = _obstacles(grid, s, heights_m)
    origin = (grid.origin_x, grid.origin_y)
    m = method or s.circle_method
    if m == "thesis":
        return thesis_circles(
            occ, grid.resolution_m, origin, s.r_th_m, s.r0_m, origin_yaw=grid.origin_yaw
        )
    return cover_circles(
        occ,
        grid.resolution_m,
        origin,
        slack_m=s.cover_slack_m if s.cover_slack_m >= 0 else None,
        max_circles=s.max_circles or None,
        origin_yaw=grid.origin_yaw,
        avoid=grid.free(s.occupied_threshold) if s.circles_into_unknown else None,
    )


def _origin(grid: GridMap) -> Pose2D:
    return Pose2D(x=grid.origin_x, y=grid.origin_y, yaw=grid.origin_yaw)


def cost_message(
    grid: GridMap,
    costs: npt.NDArray[np.uint8],
    method: str,
    header: Header | None = None,
    source_stamp_ns: int = 0,
) -> CostGrid:
    return CostGrid(
        header=header or Header(),
        resolution_m=grid.resolution_m,
        origin=_origin(grid),
        data=Array.from_numpy(costs, dtype="|u1"),
        source_stamp_ns=source_stamp_ns,
        method=method,
    )


def circle_message(
    grid: GridMap,
    centers: npt.NDArray[np.float64],
    radii: npt.NDArray[np.float64],
    method: str,
    margin_m: float,
    header: Header | None = None,
    source_stamp_ns: int = 0,
) -> CircleSet:
    return CircleSet(
        header=header or Header(),
        centers=Array.from_numpy(np.asarray(centers, np.float64).reshape(-1, 2), dtype="<f8"),
        radii=Array.from_numpy(np.asarray(radii, np.float64).reshape(-1), dtype="<f8"),
        margin_m=margin_m,
        source_stamp_ns=source_stamp_ns,
        method=method,
        bounds=grid.bounds(),
    )
