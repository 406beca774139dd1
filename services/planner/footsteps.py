"""Footstep planning: where each sole lands, checked against the height grid, within the step
limits of the robot table (`RobotSpec.stepping`). Pure: numpy in, numpy out, no I/O.

The map is the mapper's height grid (`HeightGrid.heights_m()`: float32 metres (H, W), row 0 at
the bottom, `origin` the map position of cell (0, 0)'s corner, axis-aligned), with an optional
unknown mask. Each column is one of

- free floor: height 0;
- steppable: 0 < h <= `step_over_height_m` -- may be stepped over, never stepped on;
- obstacle: h > `step_over_height_m`.

Heights are upper bounds: the mapper's are voxel tops (a voxel [a, a + v) holds returns
below a + v), so a column reported at the step-over height holds nothing that tall.

Unknown cells and everything outside the grid are never a foothold.

Checks (numba kernels; the sole check exact, the swing and body checks conservative):

- **Sole.** A sole is a rectangle (`sole_length_m` along its yaw, `sole_width_m` across) centred
  at (x, y, yaw). It is admissible when no steppable, obstacle, unknown or outside cell comes
  within `sole_margin_m` of it: every cell whose closed square lies at distance <= the margin
  from the closed rectangle -- i.e. every cell meeting the rectangle grown by the margin as a
  *rounded* rectangle (the Minkowski sum with a disc) -- must be free floor. A Euclidean
  distance transform of the blocked cells (Felzenszwalb and Huttenlocher, "Distance Transforms
  of Sampled Functions", Theory of Computing 8, 2012, as OpenCV computes it) accepts a sole at
  once when the nearest blocked square is farther than the circumradius plus the margin, and
  rejects it when it is nearer than the half width plus the margin; in between, every blocked
  cell of the rectangle's bounding box is measured exactly (separating axes for overlap, else
  the least vertex-to-polygon distance, which is exact for two disjoint convex polygons).
- **Swing.** The swing sole moves from its previous pose (the same side's last sole) to the new
  one, position and yaw interpolated linearly; every cell under the swept sole must be no
  higher than `step_over_apex_m - swing_clearance_m` (and known; heights compare to
  thresholds within `HEIGHT_TOL_M`, float32 round-off): steppable strips can be swung over,
  tall obstacles cannot. The sweep is sampled every `delta` (at most half a cell) of motion of any
  sole point, each sample grown by `delta / 2`, so the checked set contains every swept cell.
  The check assumes a step-over swing: the sole rises to its apex before it passes over those
  cells.
- **Limits.** In the stance sole's frame the new sole's forward offset lies within
  [-`step_length_back_m`, `step_length_max_m`], its lateral offset on its own side within
  [`step_width_min_m`, `step_width_max_m`] (so the feet never cross), and its yaw within
  `turn_per_step_max_rad` of the stance yaw.
- **Body** (optional, `body_radius_m`): the midpoint of the two soles after each step keeps
  that distance from every obstacle cell (h > `step_over_height_m`), a conservative test on
  the obstacle distance transform.

Two planners:

(a) `follow_path`: turns a CoM path and a start stance into steps that walk along it at the
    nominal width, each `follow_stride_m` long (the pace); a step that fails a check is repaired
    locally (shorter, or shifted sideways within the width limits); when no repair passes, (b)
    searches from the stance where following stopped to a stance `repair_ahead_m` further
    along the path (or to the goal), and following resumes from there.
(b) `search_lattice`: weighted A* over a footstep lattice, run as an anytime series of
    decreasing weights down to 1, each run pruned by the best cost found so far -- the method of
    the ROS humanoid footstep planner (Hornung, Dornbush, Likhachev and Bennewitz, "Anytime
    search-based footstep planning with suboptimality bounds", IEEE-RAS Humanoids 2012), whose
    ARA* is Likhachev, Gordon and Thrun, "ARA*: Anytime A* with provable bounds on
    sub-optimality", NIPS 2003. Unlike ARA*, each weight searches afresh (no reuse of the
    previous run's states): simpler, and with an admissible heuristic each run of weight w is
    still w-suboptimal. A state is the pair of soles (the stance sole, snapped to the lattice,
    and the other one), so the swing check of the next step is a property of the state and the
    graph is exact; an action is one of a small set of displacements of the swing sole in the
    stance frame (mirrored for the right foot), its landing snapped to `cell_m` and yaw bins.
    Cost = `step_cost` per step + the distance the soles' midpoint moves. Two heuristics: the
    straight-line bound (the midpoint's distance to the goal region plus `step_cost` times a
    lower bound on the steps left, from the largest midpoint move and the largest turn per step)
    is admissible and consistent, so a run of weight w is w-suboptimal and a run of weight 1
    optimal on the lattice; the default path heuristic (`path_heuristic`) is the larger of that
    and half the soles' distances to the goal along a 2-D Dijkstra field over the cells a swing
    can cross (the CoM path's length, as the ROS planner's path-cost heuristic), dearer near
    obstacles so corners are rounded at a radius soles can follow: far fewer states round walls
    and dead ends, with no bound on suboptimality.

Failures are the planner's typed errors (`services.planner.errors`): `NoFootholds` (`reason`
and `status` "no_footholds") when no footstep sequence exists (the goal on an obstacle,
enclosed, or the lattice exhausted), `StartSoleNotAdmissible` when a start sole itself is on
a blocked cell (planted soles need no margin: `_check_start`), `Timeout` when the expansion
budget runs out first.

Output: `FootstepPlan.steps`, a structured array (`STEP_DTYPE`): side (0 left, 1 right), x, y
(m, map frame, sole centre), yaw (rad) and time_s (the touchdown of step i, 1-based, at
i * `step_period_s` after the plan starts).
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass, field
from typing import ClassVar, Final

import cv2
import numba as nb
import numpy as np
import numpy.typing as npt

from proto.messages import PathStatus
from proto.robot import DIGIT, RobotSpec
from services.planner.errors import InvalidRequest, PlanningError, StartInCollision, Timeout

BACKTRACK_STEPS: Final = 4  # path following: how far back a failed repair may start again
LEFT: Final = 0
RIGHT: Final = 1
SIDE_NAMES: Final = ("left", "right")

STEP_DTYPE: Final = np.dtype(
    [
        ("side", np.uint8),
        ("x", np.float64),
        ("y", np.float64),
        ("yaw", np.float64),
        ("time_s", np.float64),
    ]
)

_FAR: Final = 1e9  # a distance-transform value for "no blocked cell at all", m
# Heights arrive as float32 (whole centimetres from the mapper): a height within this of a
# threshold counts as reaching it, so 0.08 in float32 is as tall as 0.08 m.
HEIGHT_TOL_M: Final = 1e-6
DT_SLACK_M: Final = 1e-5  # above the distance transforms' float32 rounding near the thresholds, m


class NoFootholds(PlanningError):  # noqa: N818 (typed failures, named as docs/design.md names them)
    """No sequence of admissible footsteps reaches the goal (on an obstacle, enclosed, or no
    footholds on the way)."""

    status: ClassVar[PathStatus] = "no_footholds"
    reason: ClassVar[str] = "no_footholds"


class StartSoleNotAdmissible(StartInCollision):
    """A start sole is on a steppable, obstacle or unknown cell."""

    reason: ClassVar[str] = "start_sole_not_admissible"


# ---------------------------------------------------------------------------------- parameters
# Indices into the float64 parameter vector the kernels share (one array, not 20 arguments).
P_OX, P_OY, P_RES, P_HL, P_HW, P_MARGIN = 0, 1, 2, 3, 4, 5
P_LEN_MAX, P_LEN_BACK, P_W_MIN, P_W_MAX, P_TURN = 6, 7, 8, 9, 10
P_DELTA, P_BODY, P_CELL, P_YAW_BIN, P_STEP_COST, P_R_MAX = 11, 12, 13, 14, 15, 16
P_TURN_H = 17  # the largest change of the soles' mean yaw per step (the heuristic's)
N_PARAMS: Final = 18

# The default lattice actions: (forward m, lateral m, yaw bins) of a LEFT sole in the frame of
# a RIGHT stance sole (a right sole mirrors lateral and yaw). Straight steps of every length
# up to the limit (0.44 m clears a 0.15 m strip with both soles' margins), backwards, side
# steps in and out, and turns of 2 and 4 bins (10 and 20 degrees) either way.
DEFAULT_ACTIONS: Final = (
    (0.44, 0.28, 0),
    (0.36, 0.28, 0),
    (0.28, 0.28, 0),
    (0.20, 0.28, 0),
    (0.10, 0.28, 0),
    (0.0, 0.28, 0),
    (-0.20, 0.28, 0),
    (0.0, 0.40, 0),
    (0.0, 0.18, 0),
    (0.20, 0.40, 0),
    (0.20, 0.18, 0),
    (0.30, 0.30, 2),
    (0.30, 0.26, -2),
    (0.20, 0.30, 4),
    (0.20, 0.24, -4),
    (0.0, 0.32, 4),
    (0.0, 0.24, -4),
    (0.10, 0.34, 4),
)


@dataclass(frozen=True)
class FootstepOptions:
    """How the planners check and search (SI units). The robot's limits come from the robot
    table; these are the planner's own choices."""

    swing_clearance_m: float = 0.02  # swept cells stay this far below the swing apex
    body_radius_m: float | None = None  # midpoint keeps this from obstacles; None: no check
    cell_m: float = 0.02  # lattice position step
    yaw_bins: int = 72  # lattice headings (5 degrees)
    step_cost: float = 0.2  # cost of one step, in metres of midpoint travel
    actions: tuple[tuple[float, float, int], ...] = DEFAULT_ACTIONS
    weights: tuple[float, ...] = (1.5, 1.2, 1.0)  # anytime: each run's heuristic weight
    time_budget_s: float = 0.05  # no new anytime run starts after this
    max_expansions: int = 200_000  # the first run's budget (Timeout if it finds no plan)
    # A refining run's budget: what the rest of the time budget allows at the expansion rate
    # of this search's earlier runs, or this many while too few states were expanded to tell.
    refine_expansions: int = 500
    goal_tolerance_m: float = 0.1  # the soles' midpoint within this of the goal position
    goal_tolerance_rad: float = 0.2  # both soles' yaw within this of the goal yaw (if given)
    # Guide the search by the soles' distance to the goal along cells a swing can cross (the
    # CoM-path heuristic: it sees walls and dead ends, but it is not admissible); off, the
    # heuristic is the straight-line bound, admissible and consistent, so a run of weight w is
    # w-suboptimal and a run of weight 1 is proved optimal.
    path_heuristic: bool = True
    field_clearance_m: float = 0.25  # the path heuristic's cells this near an obstacle ...
    field_penalty: float = 3.0  # ... cost this many times more
    follow_shifts_m: tuple[float, ...] = (0.0, 0.03, -0.03, 0.06, -0.06, 0.1, -0.1)
    # Path following's stride (m, sole to sole along the path): the walking pace, stride per
    # step period (0.25 m in 0.4 s: 0.63 m/s); its steps try these fractions of it in turn,
    # and where none passes the lattice search may take any step the limits allow.
    follow_stride_m: float = 0.25
    follow_lengths: tuple[float, ...] = (1.0, 0.8, 0.6, 0.4, 0.25, 0.1)
    repair_ahead_m: float = 1.5  # path following: a failed step searches this far along


@dataclass(frozen=True)
class FootstepPlan:
    """A footstep plan and how it was found."""

    steps: npt.NDArray[np.void]  # STEP_DTYPE, in order
    method: str  # "follow", "lattice" or "follow+lattice"
    cost: float  # step_cost per step + midpoint travel, m
    expansions: int = 0  # lattice states expanded (all runs)
    weight: float = 1.0  # the weight of the run that found the plan (its suboptimality bound)
    planning_time_ms: float = 0.0
    runs: list[tuple[float, float]] = field(default_factory=list)  # (weight, cost) per run
    optimal: bool = False  # proved optimal on the lattice (a run of weight 1 completed)

    def __len__(self) -> int:
        return len(self.steps)


# ---------------------------------------------------------------------------------- kernels
@nb.njit(cache=True, inline="always")
def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


@nb.njit(cache=True)
def _square_rect_dist(
    sx0: float,
    sy0: float,
    res: float,
    x: float,
    y: float,
    co: float,
    si: float,
    hl: float,
    hw: float,
) -> float:
    """Exact distance (m) between the closed square [sx0, sx0+res] x [sy0, sy0+res] and the
    closed rectangle of half sizes (hl, hw) centred at (x, y) with axis (co, si)."""
    sx1, sy1 = sx0 + res, sy0 + res
    # The square's corners in the rectangle's frame, against the rectangle.
    d = np.inf
    for k in range(4):
        px = sx0 if k % 2 == 0 else sx1
        py = sy0 if k < 2 else sy1
        u = co * (px - x) + si * (py - y)
        v = -si * (px - x) + co * (py - y)
        du = max(abs(u) - hl, 0.0)
        dv = max(abs(v) - hw, 0.0)
        d = min(d, math.hypot(du, dv))
    # The rectangle's corners against the square.
    for k in range(4):
        a = hl if k % 2 == 0 else -hl
        b = hw if k < 2 else -hw
        px = x + co * a - si * b
        py = y + si * a + co * b
        dx = max(sx0 - px, 0.0, px - sx1)
        dy = max(sy0 - py, 0.0, py - sy1)
        d = min(d, math.hypot(dx, dy))
    if d == 0.0:
        return 0.0
    # No corner inside the other: they overlap only if no axis of either separates them.
    ex = abs(co) * hl + abs(si) * hw
    ey = abs(si) * hl + abs(co) * hw
    if x + ex < sx0 or x - ex > sx1 or y + ey < sy0 or y - ey > sy1:
        return d
    cx, cy = sx0 + res / 2 - x, sy0 + res / 2 - y
    cu, cv = co * cx + si * cy, -si * cx + co * cy
    r = res / 2 * (abs(co) + abs(si))  # the square's half extent along either rectangle axis
    if abs(cu) > hl + r or abs(cv) > hw + r:
        return d
    return 0.0


@nb.njit(cache=True)
def _rect_clear(
    blk: npt.NDArray[np.uint8],
    dt: npt.NDArray[np.float64],
    prm: npt.NDArray[np.float64],
    x: float,
    y: float,
    yaw: float,
    hl: float,
    hw: float,
    margin: float,
) -> bool:
    """True when no blocked cell of the padded grid `blk` lies within `margin` of the rectangle
    (half sizes hl, hw) at (x, y, yaw); `dt` is the distance transform of `blk` (m)."""
    ox, oy, res = prm[P_OX], prm[P_OY], prm[P_RES]
    nr, nc = blk.shape
    fx, fy = (x - ox) / res + 1.0, (y - oy) / res + 1.0  # padded cell coordinates
    j, i = math.floor(fx), math.floor(fy)
    if i < 1 or j < 1 or i >= nr - 1 or j >= nc - 1:
        return False  # the centre is outside the grid
    off = math.hypot(fx - (j + 0.5), fy - (i + 0.5)) * res
    d = dt[i, j]
    # DT_SLACK_M covers the transform's float32 rounding: the fast answers stay sure ones.
    if d - off - res * 0.7071068 - DT_SLACK_M > math.hypot(hl, hw) + margin:
        return True  # the nearest blocked square is beyond the circumscribed circle's reach
    if d + off + DT_SLACK_M - hw <= margin:
        return False  # a blocked cell's centre is within the inscribed circle's reach
    co, si = math.cos(yaw), math.sin(yaw)
    ex = abs(co) * hl + abs(si) * hw + margin
    ey = abs(si) * hl + abs(co) * hw + margin
    j0 = max(math.floor((x - ex - ox) / res) + 1, 0)
    j1 = min(math.floor((x + ex - ox) / res) + 1, nc - 1)
    i0 = max(math.floor((y - ey - oy) / res) + 1, 0)
    i1 = min(math.floor((y + ey - oy) / res) + 1, nr - 1)
    diag = res * 0.7071068
    for ii in range(i0, i1 + 1):
        for jj in range(j0, j1 + 1):
            if blk[ii, jj] == 0:
                continue
            sx0 = ox + (jj - 1) * res
            sy0 = oy + (ii - 1) * res
            # Cheap bounds from the square's centre before the exact distance.
            cx, cy = sx0 + res / 2 - x, sy0 + res / 2 - y
            du = max(abs(co * cx + si * cy) - hl, 0.0)
            dv = max(abs(-si * cx + co * cy) - hw, 0.0)
            dc = math.hypot(du, dv)
            if dc - diag > margin:
                continue
            if dc <= margin:
                return False
            if _square_rect_dist(sx0, sy0, res, x, y, co, si, hl, hw) <= margin:
                return False
    return True


@nb.njit(cache=True)
def _swing_clear(
    blk: npt.NDArray[np.uint8],
    dt: npt.NDArray[np.float64],
    prm: npt.NDArray[np.float64],
    ax: float,
    ay: float,
    ayaw: float,
    bx: float,
    by: float,
    byaw: float,
) -> bool:
    """True when the sole swept from pose a to pose b meets no swing-blocked cell."""
    hl, hw, delta = prm[P_HL], prm[P_HW], prm[P_DELTA]
    dyaw = _wrap(byaw - ayaw)
    rad = math.hypot(hl, hw)
    travel = math.hypot(bx - ax, by - ay) + abs(dyaw) * rad  # any sole point moves at most this
    # One test for the whole sweep when nothing blocked is near it.
    ox, oy, res = prm[P_OX], prm[P_OY], prm[P_RES]
    mx, my = (ax + bx) / 2, (ay + by) / 2
    fx, fy = (mx - ox) / res + 1.0, (my - oy) / res + 1.0
    j, i = math.floor(fx), math.floor(fy)
    nr, nc = blk.shape
    if 1 <= i < nr - 1 and 1 <= j < nc - 1:
        off = math.hypot(fx - (j + 0.5), fy - (i + 0.5)) * res
        if dt[i, j] - off - res * 0.7071068 - DT_SLACK_M > travel / 2 + rad + delta:
            return True
    n = max(1, math.ceil(travel / delta))
    for k in range(n + 1):
        s = k / n
        if not _rect_clear(
            blk, dt, prm, ax + (bx - ax) * s, ay + (by - ay) * s, ayaw + dyaw * s, hl, hw, delta / 2
        ):
            return False
    return True


@nb.njit(cache=True)
def _body_clear(
    dt: npt.NDArray[np.float64], prm: npt.NDArray[np.float64], x: float, y: float
) -> bool:
    """True when (x, y) is at least the body radius from every obstacle cell (conservative)."""
    r = prm[P_BODY]
    if r <= 0.0:
        return True
    ox, oy, res = prm[P_OX], prm[P_OY], prm[P_RES]
    fx, fy = (x - ox) / res + 1.0, (y - oy) / res + 1.0
    j, i = math.floor(fx), math.floor(fy)
    nr, nc = dt.shape
    if i < 0 or j < 0 or i >= nr or j >= nc:
        return False
    off = math.hypot(fx - (j + 0.5), fy - (i + 0.5)) * res
    return dt[i, j] - off - res * 0.7071068 - DT_SLACK_M >= r


@nb.njit(cache=True)
def _limits_ok(
    prm: npt.NDArray[np.float64],
    stance_side: int,
    sx: float,
    sy: float,
    syaw: float,
    nx: float,
    ny: float,
    nyaw: float,
) -> bool:
    """The step limits of a new sole (the other side) in the stance sole's frame."""
    co, si = math.cos(syaw), math.sin(syaw)
    dx, dy = nx - sx, ny - sy
    fwd = co * dx + si * dy
    lat = -si * dx + co * dy
    if stance_side == 0:
        lat = -lat  # a right sole lands to the stance's right
    if fwd > prm[P_LEN_MAX] + 1e-9 or fwd < -prm[P_LEN_BACK] - 1e-9:
        return False
    if lat < prm[P_W_MIN] - 1e-9 or lat > prm[P_W_MAX] + 1e-9:
        return False
    return abs(_wrap(nyaw - syaw)) <= prm[P_TURN] + 1e-9


@nb.njit(cache=True)
def _step_ok(
    sole_blk: npt.NDArray[np.uint8],
    sole_dt: npt.NDArray[np.float64],
    swing_blk: npt.NDArray[np.uint8],
    swing_dt: npt.NDArray[np.float64],
    tall_dt: npt.NDArray[np.float64],
    prm: npt.NDArray[np.float64],
    stance_side: int,
    sx: float,
    sy: float,
    syaw: float,
    px: float,
    py: float,
    pyaw: float,
    nx: float,
    ny: float,
    nyaw: float,
) -> int:
    """Check a step: 0 when it passes; else which check failed (1 limits, 2 sole, 3 swing,
    4 body). Stance sole s, the swing sole's previous pose p, its landing n."""
    if not _limits_ok(prm, stance_side, sx, sy, syaw, nx, ny, nyaw):
        return 1
    if not _rect_clear(sole_blk, sole_dt, prm, nx, ny, nyaw, prm[P_HL], prm[P_HW], prm[P_MARGIN]):
        return 2
    if not _swing_clear(swing_blk, swing_dt, prm, px, py, pyaw, nx, ny, nyaw):
        return 3
    if not _body_clear(tall_dt, prm, (sx + nx) / 2, (sy + ny) / 2):
        return 4
    return 0


@nb.njit(cache=True, inline="always")
def _field_at(
    field: npt.NDArray[np.float64], prm: npt.NDArray[np.float64], x: float, y: float
) -> float:
    j = math.floor((x - prm[P_OX]) / prm[P_RES]) + 1
    i = math.floor((y - prm[P_OY]) / prm[P_RES]) + 1
    if i < 0 or j < 0 or i >= field.shape[0] or j >= field.shape[1]:
        return np.inf
    return field[i, j]


@nb.njit(cache=True)
def _goal_field(
    blk: npt.NDArray[np.uint8],
    dt: npt.NDArray[np.float64],
    prm: npt.NDArray[np.float64],
    gx: float,
    gy: float,
    rho: float,
    clearance: float,
    penalty: float,
    cutoff: float,
) -> npt.NDArray[np.float64]:
    """Octile grid distance (m) from every padded cell to the cells whose centres lie within
    `rho` of (gx, gy), through cells that are not blocked (8-connected), a move into a cell
    nearer than `clearance` to a blocked one costing `penalty` times more: Dijkstra from the
    goal, stopped at `cutoff` (m): every cell farther reads `cutoff`."""
    nr, nc = blk.shape
    res = prm[P_RES]
    dist = np.full((nr, nc), np.inf)
    heap = [(0.0, np.int64(0))]
    heap.pop()
    for i in range(nr):
        for j in range(nc):
            if blk[i, j] != 0:
                continue
            cx = prm[P_OX] + (j - 0.5) * res
            cy = prm[P_OY] + (i - 0.5) * res
            if math.hypot(cx - gx, cy - gy) <= rho:
                dist[i, j] = 0.0
                heapq.heappush(heap, (0.0, np.int64(i * nc + j)))
    diag = res * math.sqrt(2.0)
    while len(heap) > 0:
        d, c = heapq.heappop(heap)
        if d > cutoff:
            break
        i, j = c // nc, c % nc
        if d > dist[i, j]:
            continue
        for di in range(-1, 2):
            for dj in range(-1, 2):
                if di == 0 and dj == 0:
                    continue
                ii, jj = i + di, j + dj
                if ii < 0 or jj < 0 or ii >= nr or jj >= nc or blk[ii, jj] != 0:
                    continue
                step = diag if di != 0 and dj != 0 else res
                nd = d + (step * penalty if dt[ii, jj] < clearance else step)
                if nd < dist[ii, jj]:
                    dist[ii, jj] = nd
                    heapq.heappush(heap, (nd, np.int64(ii * nc + jj)))
    return np.minimum(dist, cutoff)


@nb.njit(cache=True, inline="always")
def _heuristic(
    prm: npt.NDArray[np.float64],
    goal: npt.NDArray[np.float64],
    field: npt.NDArray[np.float64],
    sx: float,
    sy: float,
    syaw: float,
    ox: float,
    oy: float,
    oyaw: float,
) -> float:
    """Lower bound on the cost to the goal region from the soles (stance s, other o): the
    midpoint's distance to the goal region, or (with a goal field) half the soles' summed
    distances to their goal region along free cells, whichever is larger; plus `step_cost`
    times the steps that distance and the turn left need at least."""
    mx, my, myaw = (sx + ox) / 2, (sy + oy) / 2, _mid_yaw(syaw, oyaw)
    d = max(0.0, math.hypot(goal[0] - mx, goal[1] - my) - goal[4])
    if field.shape[0] > 1:
        d = max(d, (_field_at(field, prm, sx, sy) + _field_at(field, prm, ox, oy)) / 2)
        if d == np.inf:
            return np.inf
    steps = math.ceil(d / prm[P_R_MAX] - 1e-12)
    if goal[3] > 0.0:
        turn = abs(_wrap(goal[2] - myaw)) - goal[5]
        if turn > 0.0:
            steps = max(steps, math.ceil(turn / prm[P_TURN_H] - 1e-12))
    return d + prm[P_STEP_COST] * steps


@nb.njit(cache=True, inline="always")
def _mid_yaw(a: float, b: float) -> float:
    return a + _wrap(b - a) / 2


@nb.njit(cache=True, inline="always")
def _at_goal(
    goal: npt.NDArray[np.float64],
    sx: float,
    sy: float,
    syaw: float,
    ox: float,
    oy: float,
    oyaw: float,
) -> bool:
    if math.hypot((sx + ox) / 2 - goal[0], (sy + oy) / 2 - goal[1]) > goal[4]:
        return False
    if goal[3] > 0.0:
        return abs(_wrap(syaw - goal[2])) <= goal[5] and abs(_wrap(oyaw - goal[2])) <= goal[5]
    return True


@nb.njit(cache=True)
def _successors(
    sole_blk: npt.NDArray[np.uint8],
    sole_dt: npt.NDArray[np.float64],
    swing_blk: npt.NDArray[np.uint8],
    swing_dt: npt.NDArray[np.float64],
    tall_dt: npt.NDArray[np.float64],
    prm: npt.NDArray[np.float64],
    actions: npt.NDArray[np.float64],
    side: int,
    sx: float,
    sy: float,
    syaw: float,
    px: float,
    py: float,
    pyaw: float,
    out: npt.NDArray[np.float64],
) -> int:
    """The admissible landings of the swing sole (side 1 - `side`) from the stance (sx, sy,
    syaw) with the swing sole at (px, py, pyaw): rows (x, y, yaw, cost, action) in `out`,
    snapped to the lattice. Returns how many."""
    ox, oy, cell, ybin = prm[P_OX], prm[P_OY], prm[P_CELL], prm[P_YAW_BIN]
    co, si = math.cos(syaw), math.sin(syaw)
    mirror = 1.0 if side == 1 else -1.0  # the new sole is left of a right stance
    n = 0
    for k in range(actions.shape[0]):
        fwd, lat, dyb = actions[k, 0], actions[k, 1] * mirror, actions[k, 2] * mirror
        # Snapped yaw: a whole number of bins (the stance yaw is one, except at the start).
        yb = round(syaw / ybin) + dyb
        nyaw = _wrap(yb * ybin)
        nx = ox + round((sx + co * fwd - si * lat - ox) / cell) * cell
        ny = oy + round((sy + si * fwd + co * lat - oy) / cell) * cell
        if (
            _step_ok(
                sole_blk,
                sole_dt,
                swing_blk,
                swing_dt,
                tall_dt,
                prm,
                side,
                sx,
                sy,
                syaw,
                px,
                py,
                pyaw,
                nx,
                ny,
                nyaw,
            )
            != 0
        ):
            continue
        out[n, 0], out[n, 1], out[n, 2] = nx, ny, nyaw
        out[n, 3] = prm[P_STEP_COST] + math.hypot(nx - px, ny - py) / 2
        out[n, 4] = k
        n += 1
    return n


@nb.njit(cache=True, inline="always")
def _key(
    prm: npt.NDArray[np.float64],
    side: int,
    sx: float,
    sy: float,
    syaw: float,
    px: float,
    py: float,
    pyaw: float,
) -> np.int64:
    """A state's identity: the stance sole on the lattice and the other sole relative to it."""
    cell, ybin = prm[P_CELL], prm[P_YAW_BIN]
    ix = np.int64(round((sx - prm[P_OX]) / cell)) & 0xFFFF
    iy = np.int64(round((sy - prm[P_OY]) / cell)) & 0xFFFF
    nb_ = np.int64(round(2 * math.pi / ybin))
    iyaw = np.int64(round(syaw / ybin)) % nb_
    dx = np.int64(round((px - sx) / cell)) & 0x7F
    dy = np.int64(round((py - sy) / cell)) & 0x7F
    dyaw = np.int64(round(_wrap(pyaw - syaw) / ybin)) & 0x1F
    return (
        ix
        | (iy << np.int64(16))
        | (iyaw << np.int64(32))
        | (np.int64(side) << np.int64(39))
        | (dx << np.int64(40))
        | (dy << np.int64(47))
        | (dyaw << np.int64(54))
    )


@nb.njit(cache=True)
def _astar(
    sole_blk: npt.NDArray[np.uint8],
    sole_dt: npt.NDArray[np.float64],
    swing_blk: npt.NDArray[np.uint8],
    swing_dt: npt.NDArray[np.float64],
    tall_dt: npt.NDArray[np.float64],
    prm: npt.NDArray[np.float64],
    actions: npt.NDArray[np.float64],
    starts: npt.NDArray[np.float64],
    goal: npt.NDArray[np.float64],
    field: npt.NDArray[np.float64],
    weight: float,
    bound: float,
    max_expansions: int,
) -> tuple[int, int, npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """Weighted A* over footstep states. `starts` rows: (side of the stance, sx, sy, syaw, px,
    py, pyaw); `goal`: (x, y, yaw, has_yaw, tol_m, tol_rad); `field`: the goal field (a 1 x 1
    array for none); states whose g + h reaches
    `bound` are pruned. Returns (goal node or -1 when exhausted or -2 when out of budget,
    expansions, node rows (side, sx, sy, syaw, px, py, pyaw, g), parents)."""
    cap = 1024
    nodes = np.empty((cap, 8))
    parent = np.empty(cap, dtype=np.int64)
    closed = np.zeros(cap, dtype=np.uint8)
    index = nb.typed.Dict.empty(key_type=nb.types.int64, value_type=nb.types.int64)
    heap = [(0.0, 0.0, np.int64(0))]  # (f, -g: deeper first among equal f, node)
    heap.pop()
    n_nodes = 0
    for r in range(starts.shape[0]):
        nodes[n_nodes, :7] = starts[r]
        nodes[n_nodes, 7] = 0.0
        parent[n_nodes] = -1
        row = starts[r]
        h = _heuristic(prm, goal, field, row[1], row[2], row[3], row[4], row[5], row[6])
        heapq.heappush(heap, (weight * h, 0.0, np.int64(n_nodes)))
        n_nodes += 1
    out = np.empty((actions.shape[0], 5))
    expansions = 0
    while len(heap) > 0:
        _, _, nid = heapq.heappop(heap)
        if closed[nid]:
            continue
        closed[nid] = 1
        row = nodes[nid]
        side = int(row[0])
        sx, sy, syaw, px, py, pyaw, g = row[1], row[2], row[3], row[4], row[5], row[6], row[7]
        if _at_goal(goal, sx, sy, syaw, px, py, pyaw):
            return int(nid), expansions, nodes[:n_nodes].copy(), parent[:n_nodes].copy()
        expansions += 1
        if expansions > max_expansions:
            return -2, expansions, nodes[:n_nodes].copy(), parent[:n_nodes].copy()
        m = _successors(
            sole_blk,
            sole_dt,
            swing_blk,
            swing_dt,
            tall_dt,
            prm,
            actions,
            side,
            sx,
            sy,
            syaw,
            px,
            py,
            pyaw,
            out,
        )
        nside = 1 - side
        for q in range(m):
            nx, ny, nyaw, c = out[q, 0], out[q, 1], out[q, 2], out[q, 3]
            gn = g + c
            h = _heuristic(prm, goal, field, nx, ny, nyaw, sx, sy, syaw)
            if gn + h >= bound:
                continue
            key = _key(prm, nside, nx, ny, nyaw, sx, sy, syaw)
            if key in index:
                k = index[key]
                if closed[k] or nodes[k, 7] <= gn:
                    continue
            else:
                if n_nodes == cap:
                    cap *= 2
                    grown = np.empty((cap, 8))
                    grown[:n_nodes] = nodes[:n_nodes]
                    nodes = grown
                    gp = np.empty(cap, dtype=np.int64)
                    gp[:n_nodes] = parent[:n_nodes]
                    parent = gp
                    gc = np.zeros(cap, dtype=np.uint8)
                    gc[:n_nodes] = closed[:n_nodes]
                    closed = gc
                k = np.int64(n_nodes)
                index[key] = k
                n_nodes += 1
            nodes[k, 0] = nside
            nodes[k, 1], nodes[k, 2], nodes[k, 3] = nx, ny, nyaw
            nodes[k, 4], nodes[k, 5], nodes[k, 6] = sx, sy, syaw
            nodes[k, 7] = gn
            parent[k] = nid
            heapq.heappush(heap, (gn + weight * h, -gn, k))
    return -1, expansions, nodes[:n_nodes].copy(), parent[:n_nodes].copy()


# ---------------------------------------------------------------------------------- the map
class FootMap:
    """A height grid prepared for footstep checks: blocked masks (padded by one blocked ring:
    outside the grid is never a foothold) and their distance transforms, plus the parameter
    vector the kernels read."""

    def __init__(
        self,
        heights_m: npt.ArrayLike,
        resolution_m: float,
        origin_xy: tuple[float, float] = (0.0, 0.0),
        unknown: npt.ArrayLike | None = None,
        robot: RobotSpec = DIGIT,
        options: FootstepOptions | None = None,
    ) -> None:
        h = np.asarray(heights_m, dtype=np.float64)
        if h.ndim != 2 or h.size == 0:
            raise InvalidRequest(f"heights must be a non-empty 2-D grid, got shape {h.shape}")
        if not (math.isfinite(resolution_m) and resolution_m > 0):
            raise InvalidRequest(f"resolution_m must be positive, got {resolution_m}")
        unk = np.zeros(h.shape, bool) if unknown is None else np.asarray(unknown, dtype=bool)
        if unk.shape != h.shape:
            raise InvalidRequest(f"unknown mask {unk.shape} does not match heights {h.shape}")
        self.robot, self.options = robot, options or FootstepOptions()
        st, env, opt = robot.stepping, robot.envelope, self.options
        self.heights_m, self.unknown = h, unk
        self.resolution_m = float(resolution_m)
        self.origin_xy = (float(origin_xy[0]), float(origin_xy[1]))
        apex_limit = st.step_over_apex_m - opt.swing_clearance_m
        if apex_limit <= 0:
            raise InvalidRequest(
                f"swing_clearance_m={opt.swing_clearance_m} leaves no swing height under the "
                f"apex {st.step_over_apex_m} m"
            )
        self.sole_blocked = self._padded((h > 0.0) | unk, ring=1)
        self.swing_blocked = self._padded((h > apex_limit + HEIGHT_TOL_M) | unk, ring=1)
        self.tall = self._padded(h > st.step_over_height_m + HEIGHT_TOL_M, ring=0)
        self.sole_dt = self._dt(self.sole_blocked)
        self.swing_dt = self._dt(self.swing_blocked)
        self.tall_dt = self._dt(self.tall)
        cell = opt.cell_m
        ybin = 2 * math.pi / opt.yaw_bins
        # The state key packs headings in 7 bits, the other sole's offset in 7 bits a side
        # (in cells) and its yaw offset in 5 bits (in bins).
        reach_cells = math.hypot(st.step_length_max_m, st.step_width_max_m) / cell
        turn_bins = st.turn_per_step_max_rad / ybin
        if not (8 <= opt.yaw_bins <= 128 and reach_cells < 63 and turn_bins < 15):
            raise InvalidRequest(
                f"lattice of {cell} m cells and {opt.yaw_bins} headings cannot key these step "
                "limits: use fewer, larger cells or fewer headings"
            )
        acts = np.asarray(opt.actions, dtype=np.float64).reshape(-1, 3)
        # The largest midpoint move per step: the new sole is an action away from the stance
        # (plus the snap), and so was the other sole (or the start stance's width, below).
        reach = float(np.max(np.hypot(acts[:, 0], acts[:, 1]))) + cell * math.sqrt(0.5)
        prm = np.zeros(N_PARAMS)
        prm[P_OX], prm[P_OY], prm[P_RES] = self.origin_xy[0], self.origin_xy[1], self.resolution_m
        prm[P_HL], prm[P_HW], prm[P_MARGIN] = (
            env.sole_length_m / 2,
            env.sole_width_m / 2,
            st.sole_margin_m,
        )
        prm[P_LEN_MAX], prm[P_LEN_BACK] = st.step_length_max_m, st.step_length_back_m
        prm[P_W_MIN], prm[P_W_MAX], prm[P_TURN] = (
            st.step_width_min_m,
            st.step_width_max_m,
            st.turn_per_step_max_rad,
        )
        prm[P_DELTA] = self.resolution_m / 2
        prm[P_BODY] = 0.0 if opt.body_radius_m is None else opt.body_radius_m
        prm[P_CELL], prm[P_YAW_BIN], prm[P_STEP_COST] = cell, ybin, opt.step_cost
        prm[P_R_MAX] = reach
        prm[P_TURN_H] = st.turn_per_step_max_rad
        self.prm = prm
        self.actions = acts

    def _padded(self, mask: npt.NDArray[np.bool_], ring: int) -> npt.NDArray[np.uint8]:
        out = np.full((mask.shape[0] + 2, mask.shape[1] + 2), ring, dtype=np.uint8)
        out[1:-1, 1:-1] = mask
        return out

    def _dt(self, blocked: npt.NDArray[np.uint8]) -> npt.NDArray[np.float64]:
        """Distance (m) from each padded cell's centre to the nearest blocked cell's centre."""
        if not blocked.any():
            return np.full(blocked.shape, _FAR)
        free = np.where(blocked > 0, 0, 255).astype(np.uint8)
        d = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        return np.asarray(d, dtype=np.float64) * self.resolution_m

    def _for_start(self, left: Pose, right: Pose) -> npt.NDArray[np.float64]:
        """The parameters with the heuristic's per-step bounds widened to cover the first
        step, whose other sole is the start stance's (not a lattice action away)."""
        prm = self.prm.copy()
        prm[P_R_MAX] = max(prm[P_R_MAX], math.hypot(left[0] - right[0], left[1] - right[1]))
        prm[P_TURN_H] = max(prm[P_TURN_H], abs(_wrap(left[2] - right[2])))
        return prm

    # -------------------------------------------------------------- checks, one at a time
    def sole_admissible(self, x: float, y: float, yaw: float) -> bool:
        """The exact sole check (module docstring) of a sole centred at (x, y) heading yaw."""
        p = self.prm
        return bool(
            _rect_clear(
                self.sole_blocked, self.sole_dt, p, x, y, yaw, p[P_HL], p[P_HW], p[P_MARGIN]
            )
        )

    def sole_clear(self, x: float, y: float, yaw: float) -> bool:
        """The sole check without the margin: no steppable, obstacle or unknown cell touches
        the sole's rectangle."""
        p = self.prm
        return bool(
            _rect_clear(self.sole_blocked, self.sole_dt, p, x, y, yaw, p[P_HL], p[P_HW], 0.0)
        )

    def swing_clear(self, a: tuple[float, float, float], b: tuple[float, float, float]) -> bool:
        """Whether the sole swept from pose a to pose b (x, y, yaw) swings over no tall cell."""
        return bool(_swing_clear(self.swing_blocked, self.swing_dt, self.prm, *a, *b))

    def step_failure(
        self,
        stance_side: int,
        stance: tuple[float, float, float],
        previous: tuple[float, float, float],
        new: tuple[float, float, float],
    ) -> int:
        """0 when the step passes every check; else 1 limits, 2 sole, 3 swing, 4 body."""
        return int(
            _step_ok(
                self.sole_blocked,
                self.sole_dt,
                self.swing_blocked,
                self.swing_dt,
                self.tall_dt,
                self.prm,
                stance_side,
                *stance,
                *previous,
                *new,
            )
        )

    def successors(
        self, side: int, stance: tuple[float, float, float], other: tuple[float, float, float]
    ) -> list[tuple[tuple[float, float, float], float]]:
        """The lattice's admissible next soles (side 1 - `side`) and their step costs: the
        transitions `search_lattice` searches."""
        out = np.empty((self.actions.shape[0], 5))
        n = _successors(
            self.sole_blocked,
            self.sole_dt,
            self.swing_blocked,
            self.swing_dt,
            self.tall_dt,
            self.prm,
            self.actions,
            side,
            *stance,
            *other,
            out,
        )
        return [((float(r[0]), float(r[1]), float(r[2])), float(r[3])) for r in out[:n]]

    def state_key(
        self, side: int, stance: tuple[float, float, float], other: tuple[float, float, float]
    ) -> int:
        """The lattice's identity of a state (stance side and sole, the other sole)."""
        return int(_key(self.prm, side, *stance, *other))

    def heuristic(
        self,
        goal: tuple[float, float, float | None],
        stance: tuple[float, float, float],
        other: tuple[float, float, float],
    ) -> float:
        """The search's bound on the cost left from the pair of soles to the goal (with the
        goal field when `path_heuristic` is set)."""
        g = self._goal_vector(goal)
        field = self.goal_field(goal)
        return float(_heuristic(self.prm, g, field, *stance, *other))

    def goal_field(
        self, goal: tuple[float, float, float | None], start_xy: tuple[float, float] | None = None
    ) -> npt.NDArray[np.float64]:
        """The goal field the heuristic reads: octile distances of each cell to the soles' goal
        region through cells a swing can cross, dearer near obstacles (`field_clearance_m`,
        `field_penalty`), so the search goes round corners at a radius soles can follow
        instead of filling the pocket a shortcut through the corner would leave; a 1 x 1
        array when `path_heuristic` is off. With `start_xy` the field stops a few times the
        straight distance from there (the search stays well inside)."""
        if not self.options.path_heuristic:
            return np.zeros((1, 1))
        st = self.robot.stepping
        # At the goal each sole is within half the widest stance of the midpoint.
        rho = (
            self.options.goal_tolerance_m
            + math.hypot(st.step_length_max_m, st.step_width_max_m) / 2
        )
        opt = self.options
        cutoff = math.inf
        if start_xy is not None:
            cutoff = 3.0 * math.hypot(start_xy[0] - goal[0], start_xy[1] - goal[1]) + 2.0
        return _goal_field(
            self.swing_blocked,
            self.swing_dt,
            self.prm,
            goal[0],
            goal[1],
            rho,
            opt.field_clearance_m,
            opt.field_penalty,
            cutoff,
        )

    def at_goal(
        self,
        goal: tuple[float, float, float | None],
        a: tuple[float, float, float],
        b: tuple[float, float, float],
    ) -> bool:
        """Whether two soles stand at the goal (midpoint and yaw within the tolerances)."""
        return bool(_at_goal(self._goal_vector(goal), *a, *b))

    def _goal_vector(self, goal: tuple[float, float, float | None]) -> npt.NDArray[np.float64]:
        gyaw = goal[2]
        opt = self.options
        return np.array(
            [
                goal[0],
                goal[1],
                0.0 if gyaw is None else gyaw,
                0.0 if gyaw is None else 1.0,
                opt.goal_tolerance_m,
                opt.goal_tolerance_rad,
            ]
        )

    def cell_of(self, x: float, y: float) -> tuple[int, int] | None:
        """(row, column) of the grid cell holding (x, y), or None outside the grid."""
        j = math.floor((x - self.origin_xy[0]) / self.resolution_m)
        i = math.floor((y - self.origin_xy[1]) / self.resolution_m)
        rows, cols = self.heights_m.shape
        return (i, j) if 0 <= i < rows and 0 <= j < cols else None


# ---------------------------------------------------------------------------------- helpers
Pose = tuple[float, float, float]


def _steps_array(
    seq: list[tuple[int, float, float, float]], period_s: float
) -> npt.NDArray[np.void]:
    out = np.zeros(len(seq), dtype=STEP_DTYPE)
    for i, (side, x, y, yaw) in enumerate(seq):
        out[i] = (side, x, y, yaw, (i + 1) * period_s)
    return out


def _plan_cost(
    fm: FootMap, start: tuple[Pose, Pose], seq: list[tuple[int, float, float, float]]
) -> float:
    feet = {LEFT: start[0], RIGHT: start[1]}
    cost = 0.0
    for side, x, y, _ in seq:
        p = feet[side]
        cost += fm.options.step_cost + math.hypot(x - p[0], y - p[1]) / 2
        feet[side] = (x, y, 0.0)
    return cost


def _check_start(fm: FootMap, left: Pose, right: Pose) -> None:
    """The soles planted now must touch nothing; the margin is for landings. They were
    checked with it against the map of their time, and what the map has learnt since (a cable
    seen only now) may lie nearer than the margin: the robot must still step away from it."""
    for name, pose in (("left", left), ("right", right)):
        if not fm.sole_clear(*pose):
            raise StartSoleNotAdmissible(
                f"start {name} sole at ({pose[0]:.3f}, {pose[1]:.3f}, {pose[2]:.3f}) is not "
                "admissible: on a steppable, obstacle or unknown cell"
            )


def _check_goal(fm: FootMap, left: Pose, goal: tuple[float, float, float | None]) -> None:
    """Fast proofs that no plan exists: the goal on an obstacle or unknown, or no cell near the
    goal reachable by a sole that can never cross a swing-blocked cell."""
    cell = fm.cell_of(goal[0], goal[1])
    if cell is None:
        raise NoFootholds(f"goal ({goal[0]:.2f}, {goal[1]:.2f}) is outside the map: no footholds")
    if fm.unknown[cell] or fm.heights_m[cell] > fm.robot.stepping.step_over_height_m + HEIGHT_TOL_M:
        raise NoFootholds(
            f"goal ({goal[0]:.2f}, {goal[1]:.2f}) is on an obstacle or unknown cell: no footholds"
        )
    # A sole's centre moves continuously through cells that are not swing-blocked (the sole
    # holds its centre, the sweep its path), so it stays in its start's 8-connected component.
    free = (fm.swing_blocked == 0).astype(np.uint8)
    _, labels = cv2.connectedComponents(free, connectivity=8)
    lj = math.floor((left[0] - fm.origin_xy[0]) / fm.resolution_m) + 1
    li = math.floor((left[1] - fm.origin_xy[1]) / fm.resolution_m) + 1
    lab = labels[li, lj]
    reach = fm.options.goal_tolerance_m + fm.robot.stepping.step_width_max_m / 2 + fm.resolution_m
    res = fm.resolution_m
    gi = (goal[1] - fm.origin_xy[1]) / res + 1
    gj = (goal[0] - fm.origin_xy[0]) / res + 1
    r = math.ceil(reach / res) + 1
    i0, i1 = max(int(gi) - r, 0), min(int(gi) + r + 1, labels.shape[0])
    j0, j1 = max(int(gj) - r, 0), min(int(gj) + r + 1, labels.shape[1])
    ii, jj = np.mgrid[i0:i1, j0:j1]
    near = np.hypot(ii + 0.5 - gi, jj + 0.5 - gj) * res <= reach + res
    if lab == 0 or not np.any(labels[i0:i1, j0:j1][near] == lab):
        raise NoFootholds(
            f"goal ({goal[0]:.2f}, {goal[1]:.2f}) is enclosed: no sole can swing across the "
            "obstacles around it (no footholds)"
        )


# ---------------------------------------------------------------------------------- (b) lattice
def search_lattice(
    fm: FootMap,
    left: Pose,
    right: Pose,
    goal: tuple[float, float, float | None],
    first: int | None = None,
    weights: tuple[float, ...] | None = None,
) -> FootstepPlan:
    """Anytime footstep search (module docstring, (b)) from the stance (left, right sole poses)
    to both soles standing at `goal` (x, y, yaw or None for any heading). `first`: the side
    that must step first (None: either); `weights`: the anytime series (the options' if
    None)."""
    t0 = time.perf_counter()
    _check_start(fm, left, right)
    _check_goal(fm, left, goal)
    opt = fm.options
    starts = []
    for stance_side in (LEFT, RIGHT):
        if first is not None and stance_side == first:
            continue
        s, o = (left, right) if stance_side == LEFT else (right, left)
        starts.append([stance_side, *s, *o])
    start_arr = np.asarray(starts, dtype=np.float64)
    prm = fm._for_start(left, right)
    gvec = fm._goal_vector(goal)
    field = fm.goal_field(goal, ((left[0] + right[0]) / 2, (left[1] + right[1]) / 2))
    best: tuple[float, list[tuple[int, float, float, float]], float] | None = None
    runs: list[tuple[float, float]] = []
    total = 0
    optimal = False
    t_search = time.perf_counter()
    for w in opt.weights if weights is None else weights:
        elapsed = time.perf_counter() - t0
        if best is not None and elapsed > opt.time_budget_s:
            break
        bound = math.inf if best is None else best[0] - 1e-9
        cap = opt.max_expansions
        if best is not None:
            spent = time.perf_counter() - t_search
            rate = total / spent if total >= 200 and spent > 0 else 0.0
            remaining_s = opt.time_budget_s - elapsed
            # Half the rate: a lower weight's run grows a larger open list, each state dearer.
            cap = max(100, int(remaining_s * rate / 2)) if rate > 0 else opt.refine_expansions
        gid, exp, nodes, parent = _astar(
            fm.sole_blocked,
            fm.sole_dt,
            fm.swing_blocked,
            fm.swing_dt,
            fm.tall_dt,
            prm,
            fm.actions,
            start_arr,
            gvec,
            field,
            float(w),
            bound,
            cap,
        )
        total += int(exp)
        if gid == -2:
            break  # a lower weight would expand more; a refining run leaves the best plan
        if gid < 0:
            if best is None:
                raise NoFootholds(
                    f"no footstep sequence reaches the goal ({goal[0]:.2f}, {goal[1]:.2f}): the "
                    f"lattice was exhausted after {total} states (no footholds)"
                )
            optimal = not opt.path_heuristic  # nothing cheaper: optimal (if h is admissible)
            break
        seq: list[tuple[int, float, float, float]] = []
        k = int(gid)
        while parent[k] >= 0:
            r = nodes[k]
            seq.append((int(r[0]), float(r[1]), float(r[2]), float(r[3])))
            k = int(parent[k])
        seq.reverse()
        cost = float(nodes[gid, 7])
        runs.append((float(w), cost))
        best = (cost, seq, float(w))
        if w <= 1.0:
            optimal = not opt.path_heuristic
            break
    if best is None:
        raise Timeout(
            f"footstep search ran out of its expansion budget ({total} states) before reaching "
            "the goal"
        )
    cost, seq, w = best
    return FootstepPlan(
        steps=_steps_array(seq, fm.robot.stepping.step_period_s),
        method="lattice",
        cost=cost,
        expansions=total,
        weight=w,
        planning_time_ms=(time.perf_counter() - t0) * 1e3,
        runs=runs,
        optimal=optimal,
    )


# ---------------------------------------------------------------------------------- (a) follow
def _along(
    path: npt.NDArray[np.float64], cum: npt.NDArray[np.float64], s: float
) -> tuple[float, float]:
    s = min(max(s, 0.0), float(cum[-1]))
    i = int(np.searchsorted(cum, s, side="right")) - 1
    i = min(max(i, 0), len(path) - 2)
    seg = cum[i + 1] - cum[i]
    t = 0.0 if seg <= 0 else (s - cum[i]) / seg
    p = path[i] + (path[i + 1] - path[i]) * t
    return float(p[0]), float(p[1])


def _heading(
    path: npt.NDArray[np.float64], cum: npt.NDArray[np.float64], s: float, look_m: float
) -> float:
    """The path's direction at arc length s, looking `look_m` ahead (behind at the end)."""
    a = _along(path, cum, s)
    b = _along(path, cum, s + look_m)
    if math.hypot(b[0] - a[0], b[1] - a[1]) < 1e-6:
        a = _along(path, cum, s - look_m)
        b = _along(path, cum, s)
    return math.atan2(b[1] - a[1], b[0] - a[0])


def follow_path(
    fm: FootMap,
    path: npt.ArrayLike,
    left: Pose,
    right: Pose,
    goal_yaw: float | None = None,
    max_steps: int = 1000,
    first: int | None = None,
) -> FootstepPlan:
    """Footsteps along a CoM path (module docstring, (a)): (N, 2) waypoints (m), from the
    stance (left, right sole poses) to both soles side by side at the path's end (heading
    `goal_yaw`, or the path's final direction). `first`: the side (LEFT, RIGHT) that steps
    first -- a walking robot's swing foot; None picks the one leading into the path's first
    turn."""
    t0 = time.perf_counter()
    pts = np.asarray(path, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.all(np.isfinite(pts)):
        raise InvalidRequest(f"path must be finite (N >= 2, 2) waypoints, got shape {pts.shape}")
    _check_start(fm, left, right)
    st, opt = fm.robot.stepping, fm.options
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    total = float(cum[-1])
    end = (float(pts[-1, 0]), float(pts[-1, 1]))
    end_yaw = goal_yaw if goal_yaw is not None else _heading(pts, cum, total, 0.3)
    goal: tuple[float, float, float | None] = (end[0], end[1], end_yaw)
    feet: dict[int, Pose] = {LEFT: left, RIGHT: right}
    # Progress of each sole along the path: its projection, taken as the midpoint's to start.
    s_feet = {LEFT: 0.0, RIGHT: 0.0}
    # The first swing foot leads towards the path's first turn (right on a straight path).
    h0 = _heading(pts, cum, 0.0, 0.5)
    syaw = _mid_yaw(left[2], right[2])
    swing = LEFT if _wrap(h0 - syaw) > 0.05 else RIGHT
    if first is not None:
        if first not in (LEFT, RIGHT):
            raise InvalidRequest(f"first must be LEFT ({LEFT}) or RIGHT ({RIGHT}), got {first}")
        swing = first
    seq: list[tuple[int, float, float, float]] = []
    # Before each followed step: the steps so far, the soles, their progress, the swing side
    # (a repair that finds no way from where following got stuck starts from one of these).
    hist: list[tuple[int, dict[int, Pose], dict[int, float], int]] = []
    half_w = st.step_width_m / 2
    look = 0.3  # m: the heading ahead a sole aligns with
    at_end = 0  # steps taken with both soles at the path's end (squaring up)
    searched = expansions = 0  # lattice repairs and their states
    while len(seq) < max_steps:
        stance = 1 - swing
        sp = feet[stance]
        if fm.at_goal(goal, feet[LEFT], feet[RIGHT]) and _squared(feet, end, end_yaw, half_w):
            break
        s_stance = s_feet[stance]
        if min(s_feet.values()) >= total - 1e-9:
            at_end += 1
        placed = at_end > 2 + math.ceil(math.pi / st.turn_per_step_max_rad)
        if placed:  # squaring up does not converge: search the rest instead
            placed = False
            opt_frac: tuple[float, ...] = ()
        else:
            opt_frac = opt.follow_lengths
        sign = 1.0 if swing == LEFT else -1.0
        hist.append((len(seq), dict(feet), dict(s_feet), swing))
        for frac in opt_frac:
            s_new = min(s_stance + frac * min(opt.follow_stride_m, st.step_length_max_m), total)
            cx, cy = _along(pts, cum, s_new)
            hd = end_yaw if s_new >= total - 1e-9 else _heading(pts, cum, s_new, look)
            nyaw = sp[2] + max(
                -st.turn_per_step_max_rad, min(st.turn_per_step_max_rad, _wrap(hd - sp[2]))
            )
            nyaw = _wrap(nyaw)
            for shift in opt.follow_shifts_m:
                lat = sign * (half_w + shift)
                nx = cx - math.sin(hd) * lat
                ny = cy + math.cos(hd) * lat
                # Clip into the reach of the stance sole's frame (a turn shortens the step).
                nx, ny = _clip_to_limits(fm, stance, sp, nx, ny)
                new = (nx, ny, nyaw)
                if fm.step_failure(stance, sp, feet[swing], new) == 0:
                    seq.append((swing, nx, ny, nyaw))
                    feet[swing] = new
                    s_feet[swing] = s_new
                    placed = True
                    break
            if placed:
                break
        if not placed:
            # Search past the trouble to a stance on the path `repair_ahead_m` on (or to the
            # goal), then follow again from there.
            try:
                rest, s_to = _repair(fm, pts, cum, feet, swing, s_stance, goal, look)
            except (NoFootholds, Timeout):
                # Following may have walked into a stance with no way on (a sole boxed in by
                # clutter): search again from up to BACKTRACK_STEPS followed steps before.
                hist.pop()  # this stance's own entry
                for _ in range(min(BACKTRACK_STEPS, len(hist))):
                    n, feet_then, s_then, swing_then = hist.pop()
                    try:
                        rest, s_to = _repair(
                            fm, pts, cum, feet_then, swing_then, s_then[1 - swing_then], goal,
                            look,
                        )  # fmt: skip
                    except (NoFootholds, Timeout):
                        continue
                    del seq[n:]
                    feet, s_feet, swing = dict(feet_then), dict(s_then), swing_then
                    break
                else:
                    raise
            searched += 1
            expansions += rest.expansions
            for r in rest.steps:
                side = int(r["side"])
                seq.append((side, float(r["x"]), float(r["y"]), float(r["yaw"])))
                feet[side] = (float(r["x"]), float(r["y"]), float(r["yaw"]))
            if s_to >= total:
                break
            s_feet = {LEFT: s_to, RIGHT: s_to}
            swing = swing if len(rest) == 0 else 1 - int(rest.steps["side"][-1])
            continue
        swing = stance
    else:
        raise NoFootholds(
            f"path following did not bring both soles to the goal in {max_steps} steps"
        )
    return FootstepPlan(
        steps=_steps_array(seq, st.step_period_s),
        method="follow+lattice" if searched else "follow",
        cost=_plan_cost(fm, (left, right), seq),
        expansions=expansions,
        planning_time_ms=(time.perf_counter() - t0) * 1e3,
    )


def _repair(
    fm: FootMap,
    pts: npt.NDArray[np.float64],
    cum: npt.NDArray[np.float64],
    feet: dict[int, Pose],
    swing: int,
    s_from: float,
    goal: tuple[float, float, float | None],
    look: float,
) -> tuple[FootstepPlan, float]:
    """A lattice search from the stance to the path `repair_ahead_m` on (farther while that
    spot has no footholds), else to the goal: the plan and the arc length it reaches."""
    total = float(cum[-1])
    ahead = fm.options.repair_ahead_m
    first_only = fm.options.weights[:1]  # a repair is local: its first plan, not refined
    for k in range(4):
        s_to = s_from + ahead * (1 + k / 2)
        if s_to >= total:
            break
        x, y = _along(pts, cum, s_to)
        try:
            local = (x, y, _heading(pts, cum, s_to, look))
            return search_lattice(fm, feet[LEFT], feet[RIGHT], local, swing, first_only), s_to
        except (NoFootholds, Timeout):
            continue
    return search_lattice(fm, feet[LEFT], feet[RIGHT], goal, swing, first_only), total


def _squared(feet: dict[int, Pose], end: tuple[float, float], yaw: float, half_w: float) -> bool:
    """Both soles side by side at the end: each within 2 cm of its nominal place."""
    for side, sign in ((LEFT, 1.0), (RIGHT, -1.0)):
        x = end[0] - math.sin(yaw) * sign * half_w
        y = end[1] + math.cos(yaw) * sign * half_w
        if math.hypot(feet[side][0] - x, feet[side][1] - y) > 0.02:
            return False
    return True


def _clip_to_limits(fm: FootMap, stance: int, sp: Pose, x: float, y: float) -> tuple[float, float]:
    """(x, y) moved into the stance sole's reach: forward and lateral offsets clipped."""
    st = fm.robot.stepping
    co, si = math.cos(sp[2]), math.sin(sp[2])
    dx, dy = x - sp[0], y - sp[1]
    fwd = max(-st.step_length_back_m, min(st.step_length_max_m, co * dx + si * dy))
    lat = -si * dx + co * dy
    sign = 1.0 if stance == RIGHT else -1.0  # the new sole's side of the stance
    lat = sign * max(st.step_width_min_m, min(st.step_width_max_m, sign * lat))
    return sp[0] + co * fwd - si * lat, sp[1] + si * fwd + co * lat


def stance_at(x: float, y: float, yaw: float, robot: RobotSpec = DIGIT) -> tuple[Pose, Pose]:
    """Both soles side by side at the nominal width about (x, y) heading yaw: (left, right)."""
    h = robot.stepping.step_width_m / 2
    s, c = math.sin(yaw), math.cos(yaw)
    return (x - s * h, y + c * h, yaw), (x + s * h, y - c * h, yaw)


def warm_up() -> None:
    """Load (or compile) the kernels on a small floor with a steppable strip, by both planners,
    so that a first plan is not held up by numba (`services.warmup` calls it)."""
    h = np.zeros((60, 100), np.float32)
    h[:, 48:52] = 0.05  # a cable across the way: stepped over
    fm = FootMap(h, 0.05)
    left, right = stance_at(0.6, 1.5, 0.0)
    search_lattice(fm, left, right, (4.2, 1.5, None))
    follow_path(fm, np.array([[0.6, 1.5], [4.2, 1.5]]), left, right)
