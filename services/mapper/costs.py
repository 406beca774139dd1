"""Safety layers: Nav2-style metric inflation and the thesis's discrete boundary layers.

Both turn a boolean obstacle grid (H, W), row 0 at the bottom, into Nav2 cost values (uint8):
0 free .. 252 graded, 253 inscribed (a robot centre here touches an obstacle), 254 lethal (the
obstacle itself), 255 unknown.

Metric inflation (`inflation_costs`) is Nav2's inflation layer: `d` is the exact Euclidean
distance (OpenCV `DIST_L2` with `DIST_MASK_PRECISE`) from a cell's centre to the nearest
obstacle cell's centre, in metres; `d <= inscribed_radius_m` -> 253, `d <= inflation_radius_m`
-> `int(252·exp(-k·(d - inscribed_radius_m)))`, farther -> 0. Measured centre to centre, a cell
outside the 253 zone can be up to half a cell diagonal closer to an obstacle's *edge*; a caller
that wants an edge-to-centre guarantee adds `cell_edge_allowance(resolution_m)` to the radius.

Discrete layers (`layer_costs`, thesis section 3.2): obstacle cells cost 254, layer 1 is the
8-connected boundary of the obstacles (free cells touching them, diagonals included), layer k
the 8-connected boundary of layers 0..k-1; each layer gets its own cost (254 = strict, an
impassable layer; lower = lenient, graded).

Steppable cells (`steppable_cells`, for a walker driven by footstep plans): an occupied cell
whose column is lower than the step-over height, in a strip shallow enough for a step to
straddle it, is no obstacle for the centre of mass -- the soles step over it -- but it costs
`STEPPABLE_COST` to cross; every other occupied cell stays an obstacle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numba
import numpy as np
import numpy.typing as npt

from proto.messages import INSCRIBED_INFLATED_OBSTACLE, LETHAL_OBSTACLE, NO_INFORMATION
from proto.robot import RobotSpec

BoolGrid = npt.NDArray[np.bool_]
CostArray = npt.NDArray[np.uint8]


# Crossing a steppable cell: the top of Nav2's graded scale, so with the planner's graded
# weight w a step across the strip costs (1 + w)x its length (services.planner.astar):
# a detour shorter than w times the strip's depth wins over stepping over it.
STEPPABLE_COST = 252


class CostParameterError(ValueError):
    """A safety-layer parameter is out of range (the message names it)."""


def straddle_depth_m(robot: RobotSpec) -> float:
    """The deepest strip one step can straddle (m): the stance sole's front edge to the
    landing sole's back edge at the longest step, less the sole margin on both sides."""
    st, env = robot.stepping, robot.envelope
    return st.step_length_max_m - env.sole_length_m - 2.0 * st.sole_margin_m


def steppable_cells(
    occupied: BoolGrid,
    heights_m: npt.ArrayLike,
    resolution_m: float,
    step_over_height_m: float,
    max_depth_m: float,
) -> BoolGrid:
    """Occupied cells a footstep walker may cross: no higher than `step_over_height_m`
    (heights in m, float (H, W): the mapper's column tops, the top of the highest occupied
    voxel, which whatever the column holds lies below) and within half of `max_depth_m` (plus
    half a cell) of a cell that is not such a low cell, so a strip up to that deep, measured
    centre to centre, qualifies and a wide low platform does not (its inside is too far from
    the floor around it). Conservative for the centre of mass only: the footstep planner checks
    every sole exactly."""
    occ = np.asarray(occupied, dtype=bool)
    h = np.asarray(heights_m, dtype=np.float32)
    if h.shape != occ.shape:
        raise CostParameterError(f"heights shape {h.shape} is not the grid's {occ.shape}")
    low = occ & (h > 0.0) & (h <= step_over_height_m + 1e-6)  # float32 centimetres
    if not low.any():
        return low
    # Distance (cells, centre to centre) from each low cell to the nearest cell that is not low.
    d = cv2.distanceTransform(low.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return low & (d <= (max_depth_m / resolution_m + 1.0) / 2.0 + 1e-6)


def obstacle_distance_m(occupied: BoolGrid, resolution_m: float) -> npt.NDArray[np.float32]:
    """Exact Euclidean distance, m, from every cell centre to the nearest occupied cell centre.

    0 on obstacles; where there is no obstacle at all the result is +inf.
    """
    if not occupied.any():
        return np.full(occupied.shape, np.inf, dtype=np.float32)
    free = np.where(occupied, 0, 255).astype(np.uint8)
    d = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.asarray(d * np.float32(resolution_m), dtype=np.float32)


@numba.njit(cache=True, nogil=True)
def _edge_within(occ: np.ndarray, d_centre: np.ndarray, radius: float) -> np.ndarray:
    """Mark cells whose centre is within `radius` (cells) of some occupied square."""
    h, w = occ.shape
    out = np.zeros((h, w), np.bool_)
    r2 = radius * radius
    win = math.ceil(radius + 0.5)
    for iy in range(h):
        for ix in range(w):
            dc = d_centre[iy, ix]
            if occ[iy, ix] or dc - 0.5 <= radius:
                # Sure: the nearest centre's square is at most dc - 0.5 away.
                out[iy, ix] = True
                continue
            if dc - math.sqrt(0.5) > radius:
                continue  # sure: no square is nearer than dc - sqrt(1/2)
            y0 = max(iy - win, 0)
            y1 = min(iy + win, h - 1)
            x0 = max(ix - win, 0)
            x1 = min(ix + win, w - 1)
            hit = False
            for jy in range(y0, y1 + 1):
                ey = max(abs(jy - iy) - 0.5, 0.0)
                if ey * ey > r2:
                    continue
                for jx in range(x0, x1 + 1):
                    if occ[jy, jx]:
                        ex = max(abs(jx - ix) - 0.5, 0.0)
                        if ex * ex + ey * ey <= r2:
                            hit = True
                            break
                if hit:
                    break
            out[iy, ix] = hit
    return out


def near_obstacle_edge(
    occupied: BoolGrid,
    resolution_m: float,
    radius_m: float,
    centre_distance_m: npt.NDArray[np.float32] | None = None,
) -> npt.NDArray[np.bool_]:
    """Cells whose centre lies within `radius_m` of an occupied cell's square (exact).

    `centre_distance_m` is `obstacle_distance_m(occupied, resolution_m)` if already computed.
    """
    occ = _check_grid("occupied", occupied)
    d = obstacle_distance_m(occ, resolution_m) if centre_distance_m is None else centre_distance_m
    d_cells = np.ascontiguousarray(d / np.float32(resolution_m), dtype=np.float32)
    return np.asarray(_edge_within(occ, d_cells, radius_m / resolution_m))


def _check_grid(name: str, grid: npt.ArrayLike) -> BoolGrid:
    a = np.asarray(grid)
    if a.ndim != 2:
        raise CostParameterError(f"{name} must be a 2-D grid, got shape {a.shape}")
    return a.astype(bool, copy=False)


def inflation_costs(
    occupied: BoolGrid,
    resolution_m: float,
    inscribed_radius_m: float,
    inflation_radius_m: float,
    cost_scaling_factor: float,
    unknown: BoolGrid | None = None,
    unknown_cost: int = NO_INFORMATION,
    strict_edge_radius_m: float | None = None,
) -> CostArray:
    """Nav2 inflation of `occupied` (bool (H, W)); returns uint8 costs (H, W).

    `strict_edge_radius_m`: also make every cell whose centre lies within that distance of an
    obstacle cell's *square* (not its centre) at least 253: a strict margin measured to the
    obstacle's edge.

    Unknown cells (`unknown`, disjoint from `occupied`) get at least `unknown_cost`: 255 (Nav2's
    NO_INFORMATION) by default; 0 treats unknown space as free but keeps the inflation around
    known obstacles in it.
    """
    occ = _check_grid("occupied", occupied)
    if not (resolution_m > 0 and math.isfinite(resolution_m)):
        raise CostParameterError(f"resolution_m must be positive, got {resolution_m}")
    if not 0 <= inscribed_radius_m <= inflation_radius_m:
        raise CostParameterError(
            f"need 0 <= inscribed_radius_m ({inscribed_radius_m}) <= inflation_radius_m "
            f"({inflation_radius_m})"
        )
    if not cost_scaling_factor >= 0:
        raise CostParameterError(f"cost_scaling_factor must be >= 0, got {cost_scaling_factor}")
    if not 0 <= unknown_cost <= 255:
        raise CostParameterError(f"unknown_cost must be 0..255, got {unknown_cost}")
    d = obstacle_distance_m(occ, resolution_m)
    costs = np.zeros(occ.shape, dtype=np.uint8)
    band = d <= inflation_radius_m
    graded = (INSCRIBED_INFLATED_OBSTACLE - 1) * np.exp(
        -cost_scaling_factor * (d[band].astype(np.float64) - inscribed_radius_m)
    )
    costs[band] = np.clip(graded, 0, INSCRIBED_INFLATED_OBSTACLE - 1).astype(np.uint8)
    costs[d <= inscribed_radius_m] = INSCRIBED_INFLATED_OBSTACLE
    if strict_edge_radius_m is not None:
        costs[near_obstacle_edge(occ, resolution_m, strict_edge_radius_m, d)] = (
            INSCRIBED_INFLATED_OBSTACLE
        )
    costs[occ] = LETHAL_OBSTACLE
    return _apply_unknown(costs, unknown, unknown_cost)


def _apply_unknown(costs: CostArray, unknown: BoolGrid | None, unknown_cost: int) -> CostArray:
    if unknown is None:
        return costs
    unk = _check_grid("unknown", unknown)
    if unk.shape != costs.shape:
        raise CostParameterError(f"unknown has shape {unk.shape}, expected {costs.shape}")
    costs[unk] = np.maximum(costs[unk], np.uint8(unknown_cost))
    return costs


def layer_costs(
    occupied: BoolGrid,
    layer_costs: Sequence[int],
    unknown: BoolGrid | None = None,
    unknown_cost: int = NO_INFORMATION,
) -> CostArray:
    """The thesis's safety layers: obstacles 254, then boundary layer k costs `layer_costs[k-1]`.

    Each layer is the set of not-yet-assigned cells 8-adjacent to the obstacles or an earlier
    layer. A layer cost of 254 makes that layer strict (impassable).
    """
    occ = _check_grid("occupied", occupied)
    for k, c in enumerate(layer_costs, start=1):
        if not 0 <= int(c) <= LETHAL_OBSTACLE:
            raise CostParameterError(f"layer {k} cost must be 0..254, got {c}")
    costs = np.zeros(occ.shape, dtype=np.uint8)
    costs[occ] = LETHAL_OBSTACLE
    reached = occ.astype(np.uint8)
    kernel = np.ones((3, 3), np.uint8)  # 8-connected boundary
    for c in layer_costs:
        grown = np.asarray(
            cv2.dilate(reached, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0), np.uint8
        )
        ring = (grown > 0) & (reached == 0)
        costs[ring] = np.uint8(c)
        reached = grown
    return _apply_unknown(costs, unknown, unknown_cost)
