"""Exact A* on a Nav2 cost grid (numba JIT): 8-connected, octile heuristic, no corner cutting.

Cost model (cells are Nav2 costs, `proto.messages`: 0 free .. 252 graded, 253 inscribed,
254 lethal, 255 unknown):

- A cell is *passable* when its cost is at most 252. Inscribed (253) and lethal (254) cells are
  impassable: the robot's centre there would put its body on an obstacle (strict safety).
  Unknown (255) cells are impassable unless `unknown_cost` gives them a graded cost.
- A step from a cell to one of its 8 neighbours costs `step_length × (1 + weight × c / 252)`,
  where `step_length` is 1 (straight) or √2 (diagonal), in cells, and `c` is the cost of the
  cell entered. With `weight = 0` the objective is the path length; the octile distance is an
  admissible, consistent heuristic for any `weight ≥ 0` because every multiplier is ≥ 1.
- A diagonal step needs both cells it squeezes between to be passable (no corner cutting), the
  rule the Moving AI octile benchmarks use.
- Escaping the start: when the robot already stands in the inscribed band (253, or unknown)
  close to a wall, it must be able to walk out. The start cell is then passable, and so are
  the non-lethal impassable cells no farther from the start than the nearest passable cell
  (plus one cell), at the highest graded price. A lethal (254) start is `StartInCollision`.
- A goal cell that is not passable is `GoalInCollision`; an unreachable goal is `NoPath`.
- `variant="thesis"` reproduces the thesis's A* (section 3.2.1): obstacle and inscribed cells
  are not removed from the graph but cost `MAX_OCC_COST` extra, so the search always "finds"
  a path. A path that had to pay that price crosses an obstacle and is reported as `NoPath`.
  As every cell is in that graph, its diagonals may slip past an obstacle's corner, as the
  thesis's did.

Search (all exact): the open list is a radix heap on f rounded to 2^-20 cells, ties last in,
first out (`openlist`). When every passable cell costs the same (Moving AI maps, weight 0,
no inflation) `plan` runs JPS+ over precomputed jump tables, with dead-end trees pruned
(`jps`): the same least cost, expanding only jump points. Otherwise, and with landmarks or
an escaping start, A* expands cells, over precomputed masks of each cell's open moves.
`GridPath.expansions` counts the nodes taken off the open list (jump points for JPS+).
Preparing a grid is O(cells).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import cv2
import numba as nb
import numpy as np
import numpy.typing as npt

from proto.messages import (
    INSCRIBED_INFLATED_OBSTACLE,
    LETHAL_OBSTACLE,
    MAX_GRADED_COST,
    NO_INFORMATION,
)
from services.planner import jps
from services.planner.errors import GoalInCollision, InvalidRequest, NoPath, StartInCollision
from services.planner.jps import MAX_JUMP, jump_tables
from services.planner.openlist import KEY_MAX, N_BUCKETS, SQRT2, bucket_of, f_key

MAX_OCC_COST = 1.0e6  # the thesis's "arbitrarily large" occupancy cost, per step entering a cell

Variant = Literal["strict", "thesis"]


@dataclass(frozen=True)
class AStarOptions:
    """How the cost grid is turned into a search graph (see the module docstring)."""

    weight: float = 3.0  # graded-cost weight: a 252 cell costs (1 + weight)× its length
    unknown_cost: int | None = None  # None: unknown cells impassable; else their cost 0..252
    variant: Variant = "strict"
    max_occ_cost: float = MAX_OCC_COST  # thesis variant only
    escape_start: bool = True  # let the search leave a start in the inscribed band

    def __post_init__(self) -> None:
        if not (math.isfinite(self.weight) and self.weight >= 0.0):
            raise InvalidRequest(f"A* weight must be finite and >= 0, got {self.weight}")
        if self.unknown_cost is not None and not 0 <= self.unknown_cost <= MAX_GRADED_COST:
            raise InvalidRequest(f"unknown_cost must be 0..252 or None, got {self.unknown_cost}")
        if self.variant not in ("strict", "thesis"):
            raise InvalidRequest(f"A* variant must be 'strict' or 'thesis', got {self.variant!r}")
        if not (math.isfinite(self.max_occ_cost) and self.max_occ_cost > 0.0):
            raise InvalidRequest(f"max_occ_cost must be finite and > 0, got {self.max_occ_cost}")


@dataclass(frozen=True)
class GridPath:
    """An optimal grid path; lengths and costs in cells."""

    cells: npt.NDArray[np.int64]  # (N, 2) (ix, iy), start first, goal last
    cost: float  # objective: Σ step length × multiplier of the cell entered
    length: float  # geometric length: straight steps + √2 × diagonal steps
    expansions: int  # nodes taken off the open list


# ------------------------------------------------------------------------------------ kernel
# One flat function per search: numba passes arrays to helper functions with reference
# counting, which costs more than the few instructions of a heap or neighbour step.
@nb.njit(cache=True)
def _successor_masks(
    mult: npt.NDArray[np.float32], wp: int, succ: npt.NDArray[np.uint8], y0: int, y1: int
) -> None:
    """succ[i] for padded rows y0..y1 (inclusive, interior columns): bit k set if move k is open.

    Move k goes to `mult[i + offs[k]] > 0` and, for a diagonal, also needs both side cells
    passable (no corner cutting). A cell's own passability does not matter, so a search may
    leave any cell it starts from.
    """
    for y in range(y0, y1 + 1):
        for x in range(1, wp - 1):
            i = y * wp + x
            e = mult[i + 1] > 0.0
            w = mult[i - 1] > 0.0
            s = mult[i + wp] > 0.0
            n = mult[i - wp] > 0.0
            m = e | (w << 1) | (s << 2) | (n << 3)
            m |= (s & e & (mult[i + wp + 1] > 0.0)) << 4
            m |= (s & w & (mult[i + wp - 1] > 0.0)) << 5
            m |= (n & e & (mult[i - wp + 1] > 0.0)) << 6
            m |= (n & w & (mult[i - wp - 1] > 0.0)) << 7
            succ[i] = m


@nb.njit(cache=True)
def _padded_multipliers(
    costs: npt.NDArray[np.uint8], lut: npt.NDArray[np.float32]
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int64]]:
    """`lut[costs]` with a one-cell impassable border, flattened, and a histogram of costs."""
    h, w = costs.shape
    wp = w + 2
    mult = np.zeros((h + 2) * wp, np.float32)
    counts = np.zeros(256, np.int64)
    for y in range(h):
        for x in range(w):
            c = costs[y, x]
            mult[(y + 1) * wp + x + 1] = lut[c]
            counts[c] += 1
    return mult, counts


@nb.njit(cache=True, error_model="numpy")
def _search(
    mult: npt.NDArray[np.float32],
    succ: npt.NDArray[np.uint8],
    wp: int,
    start: int,
    goal: int,
    g: npt.NDArray[np.float64],
    pdir: npt.NDArray[np.int8],
    state: npt.NDArray[np.int32],
    gen: int,
    pkey: npt.NDArray[np.int64],
    pnode: npt.NDArray[np.int32],
    pnext: npt.NDArray[np.int32],
    hscale: float,
    lm: npt.NDArray[np.float64],
    lm_goal: npt.NDArray[np.float64],
    symmetric: bool,
) -> tuple[int, int]:
    """A* over the padded grid `mult` (0 = impassable, else the step multiplier).

    `succ` holds each cell's open moves (`_successor_masks`). h = hscale × max(octile,
    landmark bounds): `lm[i, j]` is the distance from landmark j to cell i and `lm_goal[j]`
    the goal's, so d(i, goal) ≥ lm_goal[j] - lm[i, j] (and, on a symmetric graph,
    ≥ lm[i, j] - lm_goal[j]). hscale = 0 with goal = -1 is a full Dijkstra.

    `state[i] == gen` marks a node with a valid `g[i]` (open), `gen + 1` an expanded one, any
    other value an untouched one, so the per-query reset is O(1); `pdir[i]` is the move that
    reached i (-1 at the start). The open list is the radix heap of `openlist` over the entry
    pool (pkey, pnode, pnext), with lazy deletion: with a consistent heuristic a node's first
    pop carries its least g, later copies are skipped, or dropped when their bucket is
    redistributed (on graded grids nearly half the entries are such copies). Returns
    (status, expansions) with status 1 = found, 0 = unreachable, -1 = the pool is too small
    (the caller grows it). Indices are cast to unsigned before indexing so numba emits no
    negative-index wraparound code.
    """
    u64 = np.uint64
    offs = np.array([1, -1, wp, -wp, wp + 1, wp - 1, -wp + 1, -wp - 1])
    ddx = np.array([1, -1, 0, 0, 1, -1, 1, -1])
    ddy = np.array([0, 0, 1, -1, 1, 1, -1, -1])
    # the set bits of each 4-bit half of a successor mask: straight moves, then diagonals
    tab = np.zeros((16, 4), np.int64)
    cnt = np.zeros(16, np.int64)
    for m in range(16):
        for k in range(4):
            if m >> k & 1:
                tab[m, cnt[m]] = k
                cnt[m] += 1
    nlm = lm_goal.size
    head = np.full(N_BUCKETS, -1, np.int32)
    bmin = np.full(N_BUCKETS, KEY_MAX, np.int64)
    cap = pkey.size
    gx = goal % wp
    gy = goal // wp
    g[u64(start)] = 0.0
    state[u64(start)] = gen
    pdir[u64(start)] = -1
    last = 0
    pkey[0] = 0
    pnode[0] = start
    pnext[0] = -1
    head[0] = 0
    top = 1
    expansions = 0
    closed = gen + 1
    while True:
        e = head[0]
        if e < 0:  # bucket 0 is empty: refill it from the lowest non-empty bucket
            b = 1
            while b < N_BUCKETS and head[b] < 0:
                b += 1
            if b == N_BUCKETS:
                return 0, expansions
            last = bmin[b]
            e = head[b]
            head[b] = -1
            bmin[b] = KEY_MAX
            while e >= 0:
                ue = u64(e)
                e_next = pnext[ue]
                if state[u64(pnode[ue])] != closed:  # else a stale copy: drop it now
                    key = pkey[ue]
                    bb = bucket_of(key, last)
                    pnext[ue] = head[bb]
                    head[bb] = e
                    bmin[bb] = min(bmin[bb], key)
                e = e_next
            continue  # bucket 0 may still be empty (`last` may be a dropped copy's key)
        ue = u64(e)
        head[0] = pnext[ue]
        cur = np.int64(pnode[ue])
        uc = u64(cur)
        if state[uc] == closed:
            continue  # a stale copy
        state[uc] = closed
        expansions += 1
        if cur == goal:
            return 1, expansions
        if top + 8 > cap:
            return -1, expansions
        gcur = g[uc]
        cy = cur // wp
        rx = cur - cy * wp - gx  # this node relative to the goal, cells
        ry = cy - gy
        m8 = np.int64(succ[uc])
        for half in range(2):
            mh = (m8 >> (4 * half)) & 15
            step = 1.0 if half == 0 else SQRT2
            for j in range(cnt[mh]):
                k = tab[mh, j] + 4 * half
                nxt = cur + offs[k]
                un = u64(nxt)
                st = state[un]
                if st == closed:
                    continue
                gn = gcur + step * mult[un]
                if st != gen or gn < g[un]:
                    g[un] = gn
                    state[un] = gen
                    pdir[un] = k
                    dx = abs(rx + ddx[k])
                    dy = abs(ry + ddy[k])
                    h = (dx + dy) + (SQRT2 - 2.0) * min(dx, dy)
                    for jl in range(nlm):
                        a = lm_goal[jl] - lm[un, jl]
                        if symmetric:
                            a = max(a, lm[un, jl] - lm_goal[jl])
                        h = max(h, a)
                    key = f_key(gn + hscale * h, last)
                    bb = bucket_of(key, last)
                    ut = u64(top)
                    pkey[ut] = key
                    pnode[ut] = nxt
                    pnext[ut] = head[bb]
                    head[bb] = top
                    bmin[bb] = min(bmin[bb], key)
                    top += 1


@nb.njit(cache=True)
def _trace(pdir: npt.NDArray[np.int8], goal: int, wp: int) -> npt.NDArray[np.int64]:
    """The cells (ix, iy) from the start to `goal`, following each cell's arriving move back."""
    offs = np.array([1, -1, wp, -wp, wp + 1, wp - 1, -wp + 1, -wp - 1])
    n = 1
    cur = goal
    while pdir[cur] >= 0:
        cur -= offs[pdir[cur]]
        n += 1
    out = np.empty((n, 2), np.int64)
    cur = goal
    for i in range(n - 1, -1, -1):
        out[i, 0] = cur % wp - 1
        out[i, 1] = cur // wp - 1
        if i > 0:
            cur -= offs[pdir[cur]]
    return out


# ------------------------------------------------------------------------------------ public
def step_multipliers(
    costs: npt.NDArray[np.uint8], options: AStarOptions
) -> npt.NDArray[np.float32]:
    """Per-cell step multiplier (H, W), float32: 1 + weight·c/252 if passable, 0 if not.

    The search uses exactly these float32 values (widened to float64 when summed), so an
    independent check of the optimal cost should use them too.
    """
    c = costs.astype(np.float64)
    mult = 1.0 + options.weight * np.minimum(c, MAX_GRADED_COST) / MAX_GRADED_COST
    blocked = costs > MAX_GRADED_COST
    if options.unknown_cost is not None:
        unknown = costs == NO_INFORMATION
        mult[unknown] = 1.0 + options.weight * options.unknown_cost / MAX_GRADED_COST
        blocked &= ~unknown
    if options.variant == "thesis":
        mult[blocked] = 1.0 + options.weight + options.max_occ_cost
    else:
        mult[blocked] = 0.0
    return mult.astype(np.float32)


class AStarGrid:
    """A cost grid prepared for repeated A* queries (work arrays are reused between queries).

    Preparation is O(cells): the padded step multipliers, each cell's open moves, and, when
    every passable cell costs the same (Moving AI maps, weight 0, no inflation), the JPS+
    jump tables, so that `plan` can expand jump points instead of cells (`jps`).
    """

    def __init__(
        self,
        costs: npt.ArrayLike,
        options: AStarOptions | None = None,
        *,
        jump_points: bool = True,  # False: always expand cells (plain A*), e.g. to compare
    ) -> None:
        arr = np.asarray(costs)
        if arr.ndim != 2 or arr.dtype != np.uint8:
            raise InvalidRequest(
                f"cost grid must be a 2-D uint8 array, got {arr.dtype} of shape {arr.shape}"
            )
        if arr.shape[0] < 1 or arr.shape[1] < 1:
            raise InvalidRequest(f"cost grid is empty: shape {arr.shape}")
        self.options = options or AStarOptions()
        self.costs = arr
        self.height, self.width = arr.shape
        self._wp = self.width + 2
        # step_multipliers is per cost value: apply it to the 256 values, then look cells up
        lut = step_multipliers(np.arange(256, dtype=np.uint8).reshape(1, 256), self.options)[0]
        self._mult, counts = _padded_multipliers(arr, lut)
        n = self._mult.size
        self._g = np.empty(n, np.float64)
        self._pdir = np.empty(n, np.int8)
        self._parent = np.empty(0, np.int32)  # jump-point links, allocated by the first JPS
        self._pool_cap = n + 8  # grown on demand (lazy duplicates can exceed the cell count)
        self._pkey = np.empty(0, np.int64)
        self._pnode = np.empty(0, np.int32)
        self._pnext = np.empty(0, np.int32)
        self._state = np.zeros(n, np.int32)
        self._lm = np.zeros((1, 0), np.float64)  # (cells, landmarks) distances, see add_landmarks
        self._no_lm = np.zeros(0, np.float64)
        present = lut[(counts > 0) & (lut > 0.0)]  # the step multipliers of passable cells
        self._symmetric = bool(present.size == 0 or np.all(present == present[0]))
        # uniform step cost: JPS+ is exact there (`jps`); its tables are int16 distances
        self._jump: npt.NDArray[np.int16] | None = None
        self._m0 = 1.0  # the uniform step multiplier
        self._succ: npt.NDArray[np.uint8] | None = None  # open moves per cell, for A*
        self._up = np.empty(0, np.int8)  # dead-end trees (`jps.dead_ends`), JPS+ grids only
        self._depth = np.empty(0, np.int32)
        self._from_s = self._from_g = np.empty(0, np.int64)
        if jump_points and present.size and self._symmetric and max(arr.shape) <= MAX_JUMP:
            self._m0 = float(present[0])
            free = (self._mult > 0.0).view(np.uint8)
            self._up, self._depth, deepest = jps.dead_ends(free, self._wp)
            core = ((self._up == -2) & (free != 0)).view(np.uint8)
            self._jump = jump_tables(core, self.height + 2, self._wp)
            self._from_s = np.empty(deepest + 1, np.int64)  # dead-end walks, see `jps.route`
            self._from_g = np.empty(deepest + 1, np.int64)
        else:  # A* needs the masks for every query; with JPS+ only escapes and ALT use them
            self._masks()
        self._gen = 0  # even; `gen` marks open nodes of the current query, `gen + 1` closed

    def _masks(self) -> npt.NDArray[np.uint8]:
        if self._succ is None:
            self._succ = np.zeros(self._mult.size, np.uint8)
            _successor_masks(self._mult, self._wp, self._succ, 1, self.height)
        return self._succ

    def _next_gen(self) -> None:
        if self._pkey.size < self._pool_cap:
            self._pkey = np.empty(self._pool_cap, np.int64)
            self._pnode = np.empty(self._pool_cap, np.int32)
            self._pnext = np.empty(self._pool_cap, np.int32)
        self._gen += 2
        if self._gen >= np.iinfo(np.int32).max - 2:
            self._state[:] = 0
            self._gen = 2

    def _run(
        self, s: int, t: int, hscale: float, lm_goal: npt.NDArray[np.float64]
    ) -> tuple[int, int]:
        self._next_gen()
        lm = self._lm if lm_goal.size else np.zeros((1, 0), np.float64)
        status, expansions = _search(
            self._mult, self._masks(), self._wp, s, t, self._g, self._pdir, self._state,
            self._gen, self._pkey, self._pnode, self._pnext, hscale, lm, lm_goal,
            self._symmetric,
        )  # fmt: skip
        return int(status), int(expansions)

    def _run_jps(self, s: int, t: int) -> tuple[int, int]:
        assert self._jump is not None
        self._next_gen()
        if self._parent.size != self._g.size:
            self._parent = np.empty(self._g.size, np.int32)
        status, expansions = jps.search(
            self._jump, self._m0, self._wp, s, t, self._g, self._parent,
            self._pdir, self._state, self._gen, self._pkey, self._pnode, self._pnext,
        )  # fmt: skip
        return int(status), int(expansions)

    def distances_from(self, cell: tuple[int, int]) -> npt.NDArray[np.float64]:
        """Least cost from `cell` to every cell (H, W) (inf = unreachable): a full Dijkstra."""
        s = self._index(cell, "source")
        while True:
            status, _ = self._run(s, -1, 0.0, self._no_lm)
            if status >= 0:
                break
            self._pool_cap *= 4
        reached = (self._state == self._gen) | (self._state == self._gen + 1)
        d = np.where(reached, self._g, np.inf)
        return d.reshape(self.height + 2, self._wp)[1:-1, 1:-1].copy()

    def add_landmarks(self, count: int = 8) -> None:
        """Speed up repeated queries on this grid with ALT landmark bounds (exact, admissible).

        Landmarks are chosen farthest-first among passable cells (one full Dijkstra each).
        Queries then take max(octile, landmark bounds) as their heuristic, which is still
        consistent, so paths stay optimal while far fewer nodes are expanded on mazes and rooms.
        """
        grid_mult = self._mult.reshape(self.height + 2, self._wp)[1:-1, 1:-1]
        if count <= 0 or not np.any(grid_mult > 0.0):
            return
        columns: list[npt.NDArray[np.float64]] = []
        best = np.full(grid_mult.shape, np.inf)
        # probe from the largest 8-connected passable region, so landmarks do not end up in
        # an isolated pocket
        _, labels, stats, _ = cv2.connectedComponentsWithStats(
            (grid_mult > 0.0).astype(np.uint8), connectivity=8
        )
        big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        py, px = np.nonzero(labels == big)
        probe = (int(px[0]), int(py[0]))
        d0 = self.distances_from(probe)
        score = np.where(np.isfinite(d0), d0, -1.0)
        for _ in range(count):
            iy, ix = np.unravel_index(int(np.argmax(score)), score.shape)
            d = self.distances_from((int(ix), int(iy)))
            padded = np.full((self.height + 2, self._wp), np.inf)
            padded[1:-1, 1:-1] = d
            columns.append(padded.ravel())
            best = np.minimum(best, d)
            score = np.where(np.isfinite(best), best, -1.0)
        self._lm = np.ascontiguousarray(np.column_stack(columns))

    def _index(self, cell: tuple[int, int], what: str) -> int:
        ix, iy = int(cell[0]), int(cell[1])
        if not (0 <= ix < self.width and 0 <= iy < self.height):
            raise InvalidRequest(
                f"{what} cell ({ix}, {iy}) is outside the {self.width}x{self.height} grid"
            )
        return (iy + 1) * self._wp + (ix + 1)

    def passable(self, cell: tuple[int, int]) -> bool:
        """Whether the search may enter `cell` (strict variant: cost ≤ 252 or allowed unknown)."""
        i = self._index(cell, "query")
        return bool(self._mult[i] > 0.0) and not self._thesis_blocked(i)

    def _thesis_blocked(self, i: int) -> bool:
        return self.options.variant == "thesis" and self._mult[i] > self.options.max_occ_cost

    def _escape_cells(self, start: tuple[int, int]) -> npt.NDArray[np.int64]:
        """Padded indices of the impassable, non-lethal cells the start may walk out through."""
        ix, iy = start
        open_cells = self._mult[self._wp :].reshape(-1, self._wp)[: self.height, 1:-1] > 0.0
        if self.options.variant == "thesis":
            return np.empty(0, np.int64)
        yy, xx = np.nonzero(open_cells)
        if yy.size == 0:
            return np.empty(0, np.int64)
        reach2 = float(np.min((xx - ix) ** 2 + (yy - iy) ** 2))
        radius = math.sqrt(reach2) + 1.0
        r = math.ceil(radius)
        x0, x1 = max(ix - r, 0), min(ix + r, self.width - 1)
        y0, y1 = max(iy - r, 0), min(iy + r, self.height - 1)
        wy, wx = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
        window = self.costs[y0 : y1 + 1, x0 : x1 + 1]
        sel = (
            ((wx - ix) ** 2 + (wy - iy) ** 2 <= radius * radius)
            & (window != LETHAL_OBSTACLE)
            & ~open_cells[y0 : y1 + 1, x0 : x1 + 1]
        )
        return ((wy[sel] + 1) * self._wp + (wx[sel] + 1)).astype(np.int64)

    def _grow(self, run: Callable[[], tuple[int, int]]) -> tuple[int, int]:
        """Run a search, growing the open-list pool and rerunning while it is too small."""
        while True:
            status, expansions = run()
            if status >= 0:
                return status, expansions
            self._pool_cap *= 4

    def _plan_jps(self, s: int, t: int) -> tuple[npt.NDArray[np.int64] | None, float, int]:
        """(cells or None if unreachable, cost, expansions) by JPS+ on the core grid.

        A start or goal in a dead-end tree first walks up it (`jps.route`): the path is the
        tree path if the two meet, else tree path + JPS+ between the core cells reached.
        """
        ns, ng = jps.route(self._up, self._depth, self._wp, s, t, self._from_s, self._from_g)
        a, b = int(self._from_s[ns - 1]), int(self._from_g[ng - 1])
        if a == b:  # the walks met (or start == goal): the path through the trees
            up_from_goal = self._walk(self._from_g[: ng - 1])[::-1]
            cells = np.vstack([self._walk(self._from_s[:ns]), up_from_goal])
            return cells, self._m0 * path_length_cells(cells), 0
        if self._up[a] != -2 or self._up[b] != -2:
            return None, 0.0, 0  # a tree-shaped component without the other end
        status, expansions = self._grow(lambda: self._run_jps(a, b))
        if status == 0:
            return None, 0.0, expansions
        cells = jps.trace(self._parent, b, self._wp)
        cost = float(self._g[b])
        if ns > 1 or ng > 1:
            head, tail = self._walk(self._from_s[:ns]), self._walk(self._from_g[:ng])[::-1]
            cost += self._m0 * (path_length_cells(head) + path_length_cells(tail))
            cells = np.vstack([head[:-1], cells, tail[1:]])
        return cells, cost, expansions

    def _walk(self, padded: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
        """Padded cell indices as (N, 2) cells (ix, iy)."""
        return np.column_stack([padded % self._wp - 1, padded // self._wp - 1])

    def plan(self, start: tuple[int, int], goal: tuple[int, int]) -> GridPath:
        """The least-cost path from `start` to `goal` (cells (ix, iy)); raises a PlanningError."""
        s = self._index(start, "start")
        t = self._index(goal, "goal")
        sx, sy = int(start[0]), int(start[1])
        gx, gy = int(goal[0]), int(goal[1])
        if self.costs[sy, sx] == LETHAL_OBSTACLE:
            raise StartInCollision(f"start cell ({sx}, {sy}) is a lethal obstacle cell")
        if self._mult[t] <= 0.0 or self._thesis_blocked(t):
            raise GoalInCollision(
                f"goal cell ({gx}, {gy}) has cost {int(self.costs[gy, gx])}: "
                f"inside an obstacle or its inscribed band"
            )
        restore: npt.NDArray[np.int64] = np.empty(0, np.int64)
        if self._mult[s] <= 0.0:
            if not self.options.escape_start:
                raise StartInCollision(
                    f"start cell ({sx}, {sy}) has cost {int(self.costs[sy, sx])} "
                    f"(inscribed or unknown) and escaping is disabled"
                )
            restore = np.unique(np.append(self._escape_cells((sx, sy)), s))
        # escape cells change the graph, which voids the landmark bounds and the jump tables
        use_lm = self._lm.shape[1] > 0 and restore.size == 0
        use_jps = self._jump is not None and restore.size == 0 and not use_lm
        lm_goal = self._lm[t] if use_lm else self._no_lm
        rows = (0, -1)  # padded rows whose successor masks the escape cells change
        if restore.size:
            y0, y1 = int(restore.min()) // self._wp, int(restore.max()) // self._wp
            rows = (max(y0 - 1, 1), min(y1 + 1, self.height))
        cells: npt.NDArray[np.int64] | None
        if use_jps:
            cells, cost, expansions = self._plan_jps(s, t)
        else:
            try:
                self._mult[restore] = np.float32(1.0 + self.options.weight)
                _successor_masks(self._mult, self._wp, self._masks(), *rows)
                status, expansions = self._grow(lambda: self._run(s, t, 1.0, lm_goal))
            finally:
                self._mult[restore] = 0.0
                _successor_masks(self._mult, self._wp, self._masks(), *rows)
            cells = _trace(self._pdir, t, self._wp) if status == 1 else None
            cost = float(self._g[t])
        if cells is None:
            raise NoPath(
                f"no path from cell ({sx}, {sy}) to cell ({gx}, {gy}): "
                f"the goal is not reachable through passable cells ({expansions} expanded)"
            )
        if self.options.variant == "thesis" and cost >= self.options.max_occ_cost:
            raise NoPath(
                f"the thesis A* reached cell ({gx}, {gy}) only through obstacle cells "
                f"(cost {cost:.3g} >= MAX_OCC_COST)"
            )
        return GridPath(
            cells=cells, cost=cost, length=path_length_cells(cells), expansions=int(expansions)
        )


def path_length_cells(cells: npt.NDArray[np.int64]) -> float:
    """Geometric length of a chain of 8-connected cells: straight steps + √2 × diagonals."""
    if len(cells) < 2:
        return 0.0
    d = np.abs(np.diff(cells, axis=0))
    diag = int(np.count_nonzero((d[:, 0] == 1) & (d[:, 1] == 1)))
    return float(len(d) - diag) + SQRT2 * diag


def astar(
    costs: npt.ArrayLike,
    start: tuple[int, int],
    goal: tuple[int, int],
    options: AStarOptions | None = None,
) -> GridPath:
    """One-off query: prepare `costs` and plan from `start` to `goal` (cells (ix, iy))."""
    return AStarGrid(costs, options).plan(start, goal)


def occupancy_to_costs(blocked: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """A bool obstacle mask as a cost grid with no inflation: 254 where blocked, 0 elsewhere."""
    return np.where(np.asarray(blocked, dtype=bool), LETHAL_OBSTACLE, 0).astype(np.uint8)


__all__ = [
    "INSCRIBED_INFLATED_OBSTACLE",
    "MAX_OCC_COST",
    "AStarGrid",
    "AStarOptions",
    "GridPath",
    "astar",
    "occupancy_to_costs",
    "path_length_cells",
    "step_multipliers",
]
