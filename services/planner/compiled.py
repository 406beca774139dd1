"""Compiled sampling planners among circles: no Python crossing per state or edge.

Why compiled planners rather than OMPL with a callback: every state or edge OMPL checks
through a Python callback crosses the interpreter (microseconds each, thousands per solve),
which costs more than the check itself (the index query is a few hundred nanoseconds). A
compiled extension around OMPL would remove the crossing but add a C++ build to the stack's
install; numba is already how the grid searches (`astar.py`, `jps.py`) run. So the whole
planning loop — sampling, nearest-neighbour queries, steering, exact edge checks, rewiring —
runs in numba kernels over flat arrays, and Python only slices the run (a kernel call does a
bounded number of iterations, or one batch) to watch the time budget. OMPL stays the
reference: the tests check these planners' paths against OMPL's on the same worlds
(`engine="ompl"` in `SamplingOptions` runs OMPL itself).

The planners, as published:

- RRT (LaValle 1998): grow one tree towards uniform samples (the goal with probability
  `GOAL_BIAS`), one step of at most `range` at a time; done when the goal state is added.
- RRT-Connect (LaValle & Kuffner 2000): two trees, from start and goal, take turns: one
  EXTENDs towards a uniform sample, then the other CONNECTs (extends repeatedly) towards the
  new state; done when they meet.
- RRT* (Karaman & Frazzoli 2011): RRT whose new state picks the cheapest collision-free
  parent among its neighbours within r(n) = min(γ (log n / n)^{1/2}, range), γ = 1.1 ·
  2 (1 + 1/d)^{1/d} (μ(X) / ζ_d)^{1/d} (d = 2), and then rewires those neighbours through
  itself when that is cheaper (costs pushed down the rewired subtree). Anytime.
- Informed RRT* (Gammell, Srinivasa & Barfoot 2014): RRT* that, once a solution of cost c
  exists, samples uniformly from the ellipse {x : |x - s| + |x - g| ≤ c} (the informed set,
  where any better path must lie) instead of the whole space.
- BIT* (Gammell, Srinivasa & Barfoot 2015), in its batch form: each batch adds samples
  (from the informed set once a solution exists, after pruning samples outside it) to an
  implicit random geometric graph of radius r(q) = 1.1 · 2 (1 + 1/d)^{1/d} (μ(X_f̂) /
  ζ_d)^{1/d} (log q / q)^{1/d}, and searches it from the start with an edge queue ordered by
  g(v) + ĉ(v, x) + ĥ(x), checking an edge for collision only when it leaves the queue (lazy,
  as BIT* does). Unlike BIT*, each batch searches its graph afresh instead of repairing the
  previous batch's tree: simpler, and at these graph sizes cheap. Anytime.
- PRM* (Karaman & Frazzoli 2011) the lazy way: the same batch search over uniform samples
  with PRM*'s radius, the roadmap growing batch by batch (edges checked when searched, as in
  Lazy PRM, Bohlin & Kavraki 2000).

Every edge a tree or a path uses has passed `_segment_free` (exact segment-to-circle distance
behind the circle index), so every path is strictly safe by construction; the front
(`sampling.py`) certifies it once more over all circles. The random numbers come from a
splitmix64 generator kept in the planner's state, so an iteration budget gives the same path
for the same seed on any machine, however the run is sliced.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Final

import numba as nb
import numpy as np
import numpy.typing as npt

from services.planner.geometry import CircleIndex, _segment_free

GOAL_BIAS: Final = 0.05  # share of RRT / RRT* samples drawn at the goal (OMPL's default)
REWIRE_FACTOR: Final = 1.1  # γ's factor over the asymptotic bound (OMPL's default)
BATCH_SAMPLES: Final = 400  # BIT* / PRM* samples per batch
SLICE_ITERATIONS: Final = 512  # RRT-family iterations per kernel call between time checks
MAX_NEAR: Final = 512  # RRT* neighbours considered per new state (the radius keeps it far lower)
MAX_GOALS: Final = 64  # RRT* states kept at the goal (one per parent that reached it)
NN_PER_CELL: Final = 2.0  # tree nodes per nearest-neighbour grid cell, spread evenly

# status codes returned by the kernels
RUNNING: Final = 0
SOLVED: Final = 1  # a first (or, for anytime planners, a better) solution appeared
FULL: Final = 2  # node arrays full: grow them and call again
REGRID: Final = 3  # the tree doubled: rebuild its nearest-neighbour grid finer, call again

# st (int64 counters)
_N, _ITER, _TOGGLE, _BRIDGE_A, _BRIDGE_B, _NGOALS, _CHECKS, _REGRID_AT = range(8)
# prm (float64 parameters)
_XMIN, _YMIN, _XMAX, _YMAX, _SX, _SY, _GX, _GY, _RANGE, _GAMMA = range(10)
_NNX0, _NNY0, _NNCELL, _NNNX, _NNNY, _BEST = 10, 11, 12, 13, 14, 15
# node columns
_X, _Y, _COST = 0, 1, 2
_PARENT, _NEXT, _CHILD, _SIB, _TREE = 0, 1, 2, 3, 4


# ------------------------------------------------------------------------ random numbers
@nb.njit(cache=True, inline="always")
def _uniform(rng: npt.NDArray[np.uint64]) -> float:
    """A uniform double in [0, 1) from splitmix64 (Steele, Lea & Flood 2014)."""
    z = rng[0] + np.uint64(0x9E3779B97F4A7C15)
    rng[0] = z
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return float(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@nb.njit(cache=True)
def _sample(
    rng: npt.NDArray[np.uint64], prm: npt.NDArray[np.float64], best: float, informed: bool
) -> tuple[float, float]:
    """A uniform state of the bounds, or of the informed ellipse when `informed` and a
    solution of cost `best` exists (rejected outside the bounds; uniform if that keeps
    failing, which only happens when the ellipse barely meets the bounds)."""
    xmin, ymin, xmax, ymax = prm[_XMIN], prm[_YMIN], prm[_XMAX], prm[_YMAX]
    if informed and best < np.inf:
        sx, sy, gx, gy = prm[_SX], prm[_SY], prm[_GX], prm[_GY]
        c_min = math.hypot(gx - sx, gy - sy)
        a = 0.5 * best
        b = 0.5 * math.sqrt(max(best * best - c_min * c_min, 0.0))
        cth = (gx - sx) / c_min if c_min > 0 else 1.0
        sth = (gy - sy) / c_min if c_min > 0 else 0.0
        mx, my = 0.5 * (sx + gx), 0.5 * (sy + gy)
        for _ in range(64):
            r = math.sqrt(_uniform(rng))
            phi = 2.0 * math.pi * _uniform(rng)
            ex, ey = a * r * math.cos(phi), b * r * math.sin(phi)
            x = mx + cth * ex - sth * ey
            y = my + sth * ex + cth * ey
            if xmin <= x <= xmax and ymin <= y <= ymax:
                return x, y
    return xmin + (xmax - xmin) * _uniform(rng), ymin + (ymax - ymin) * _uniform(rng)


# ------------------------------------------------------------------------ nearest neighbours
@nb.njit(cache=True, inline="always")
def _cell_of(x: float, y: float, prm: npt.NDArray[np.float64]) -> tuple[int, int]:
    nx, ny = int(prm[_NNNX]), int(prm[_NNNY])
    ix = min(max(int((x - prm[_NNX0]) / prm[_NNCELL]), 0), nx - 1)
    iy = min(max(int((y - prm[_NNY0]) / prm[_NNCELL]), 0), ny - 1)
    return ix, iy


@nb.njit(cache=True, inline="always")
def _insert(
    k: int,
    tree: int,
    nf: npt.NDArray[np.float64],
    ni: npt.NDArray[np.int32],
    head: npt.NDArray[np.int32],
    prm: npt.NDArray[np.float64],
) -> None:
    ix, iy = _cell_of(nf[k, _X], nf[k, _Y], prm)
    c = iy * int(prm[_NNNX]) + ix
    ni[k, _NEXT] = head[tree, c]
    head[tree, c] = k


@nb.njit(cache=True)
def _nearest(
    x: float,
    y: float,
    tree: int,
    nf: npt.NDArray[np.float64],
    ni: npt.NDArray[np.int32],
    head: npt.NDArray[np.int32],
    prm: npt.NDArray[np.float64],
) -> int:
    """The tree's node nearest to (x, y): rings of grid cells outwards until no closer node
    can lie in the next ring (a node in ring k is at least (k - 1) cells away)."""
    nx, ny = int(prm[_NNNX]), int(prm[_NNNY])
    cell = prm[_NNCELL]
    cx, cy = _cell_of(x, y, prm)
    best = -1
    bd2 = np.inf
    for ring in range(max(nx, ny) + 1):
        if best >= 0 and ((ring - 1) * cell) ** 2 >= bd2:
            break
        for iy in range(cy - ring, cy + ring + 1):
            if iy < 0 or iy >= ny:
                continue
            edge_row = iy == cy - ring or iy == cy + ring
            step = 1 if edge_row else max(2 * ring, 1)
            for ix in range(cx - ring, cx + ring + 1, step):
                if ix < 0 or ix >= nx:
                    continue
                k = head[tree, iy * nx + ix]
                while k >= 0:
                    dx = nf[k, _X] - x
                    dy = nf[k, _Y] - y
                    d2 = dx * dx + dy * dy
                    if d2 < bd2:
                        bd2 = d2
                        best = k
                    k = ni[k, _NEXT]
    return best


@nb.njit(cache=True)
def _within(
    x: float,
    y: float,
    r: float,
    tree: int,
    nf: npt.NDArray[np.float64],
    ni: npt.NDArray[np.int32],
    head: npt.NDArray[np.int32],
    prm: npt.NDArray[np.float64],
    out: npt.NDArray[np.int32],
) -> int:
    """Nodes within r of (x, y) into `out` (at most len(out)); returns how many."""
    nx = int(prm[_NNNX])
    ix0, iy0 = _cell_of(x - r, y - r, prm)
    ix1, iy1 = _cell_of(x + r, y + r, prm)
    r2 = r * r
    m = 0
    for iy in range(iy0, iy1 + 1):
        for ix in range(ix0, ix1 + 1):
            k = head[tree, iy * nx + ix]
            while k >= 0:
                dx = nf[k, _X] - x
                dy = nf[k, _Y] - y
                if dx * dx + dy * dy <= r2 and m < out.shape[0]:
                    out[m] = k
                    m += 1
                k = ni[k, _NEXT]
    return m


@nb.njit(cache=True)
def regrid(
    nf: npt.NDArray[np.float64],
    ni: npt.NDArray[np.int32],
    n_trees: int,
    st: npt.NDArray[np.int64],
    prm: npt.NDArray[np.float64],
    cell: float,
) -> npt.NDArray[np.int32]:
    """A new nearest-neighbour grid of `cell` m over every node (returned as the new head).

    The grid's cells shrink as the trees grow, so that a cell holds a few nodes whatever the
    tree's size: a small tree in a fine grid would make a nearest query scan many empty rings.
    """
    nx = max(1, math.ceil((prm[_XMAX] - prm[_XMIN]) / cell))
    ny = max(1, math.ceil((prm[_YMAX] - prm[_YMIN]) / cell))
    prm[_NNCELL] = cell
    prm[_NNNX] = nx
    prm[_NNNY] = ny
    head = np.full((n_trees, nx * ny), -1, np.int32)
    for k in range(st[_N]):
        _insert(k, ni[k, _TREE], nf, ni, head, prm)
    return head


# ------------------------------------------------------------------------ tree edits
@nb.njit(cache=True)
def _add_node(
    x: float,
    y: float,
    parent: int,
    cost: float,
    tree: int,
    nf: npt.NDArray[np.float64],
    ni: npt.NDArray[np.int32],
    head: npt.NDArray[np.int32],
    st: npt.NDArray[np.int64],
    prm: npt.NDArray[np.float64],
) -> int:
    k = st[_N]
    st[_N] += 1
    nf[k, _X] = x
    nf[k, _Y] = y
    nf[k, _COST] = cost
    ni[k, _PARENT] = parent
    ni[k, _CHILD] = -1
    ni[k, _SIB] = -1
    ni[k, _TREE] = tree
    if parent >= 0:
        ni[k, _SIB] = ni[parent, _CHILD]
        ni[parent, _CHILD] = k
    _insert(k, tree, nf, ni, head, prm)
    return k


@nb.njit(cache=True)
def _reparent(
    v: int,
    u: int,
    new_cost: float,
    nf: npt.NDArray[np.float64],
    ni: npt.NDArray[np.int32],
    stack: npt.NDArray[np.int32],
) -> None:
    """Make u the parent of v at cost-to-come `new_cost` and push the saving down v's subtree."""
    old = ni[v, _PARENT]
    # unlink v from its old parent's children
    c = ni[old, _CHILD]
    if c == v:
        ni[old, _CHILD] = ni[v, _SIB]
    else:
        while c >= 0 and ni[c, _SIB] != v:
            c = ni[c, _SIB]
        if c >= 0:
            ni[c, _SIB] = ni[v, _SIB]
    ni[v, _PARENT] = u
    ni[v, _SIB] = ni[u, _CHILD]
    ni[u, _CHILD] = v
    delta = nf[v, _COST] - new_cost
    nf[v, _COST] = new_cost
    top = 0
    c = ni[v, _CHILD]
    while c >= 0:  # children of v
        if top < stack.shape[0]:
            stack[top] = c
            top += 1
        c = ni[c, _SIB]
    while top > 0:
        top -= 1
        w = stack[top]
        nf[w, _COST] -= delta
        c = ni[w, _CHILD]
        while c >= 0:
            if top < stack.shape[0]:
                stack[top] = c
                top += 1
            c = ni[c, _SIB]


# ------------------------------------------------------------------------ RRT, RRT*, Informed RRT*
@nb.njit(cache=True)
def rrt_slice(
    kind: int,
    n_iter: int,
    nf: npt.NDArray[np.float64],
    ni: npt.NDArray[np.int32],
    head: npt.NDArray[np.int32],
    st: npt.NDArray[np.int64],
    rng: npt.NDArray[np.uint64],
    prm: npt.NDArray[np.float64],
    goals: npt.NDArray[np.int32],
    near: npt.NDArray[np.int32],
    stack: npt.NDArray[np.int32],
    data: npt.NDArray[np.float64],
    first: npt.NDArray[np.int64],
    items: npt.NDArray[np.int32],
    meta: npt.NDArray[np.float64],
) -> int:
    """Up to `n_iter` iterations of RRT (kind 0), RRT* (1) or Informed RRT* (2).

    Node 0 is the start. RRT returns SOLVED when it adds the goal; RRT* / Informed RRT* return
    SOLVED at once at their first solution, and at the end of a slice that improved it (the
    best cost is in prm[_BEST]).
    """
    gx, gy, step = prm[_GX], prm[_GY], prm[_RANGE]
    near_cost = np.empty(near.shape[0])
    near_ok = np.zeros(near.shape[0], np.int8)  # 0 unknown, 1 free, 2 blocked
    status = RUNNING
    cap = nf.shape[0]
    for _ in range(n_iter):
        if st[_N] + 1 >= cap:
            return FULL
        if st[_N] >= st[_REGRID_AT]:
            return REGRID
        st[_ITER] += 1
        if _uniform(rng) < GOAL_BIAS:
            qx, qy = gx, gy
        else:
            qx, qy = _sample(rng, prm, prm[_BEST], kind == 2)
        a = _nearest(qx, qy, 0, nf, ni, head, prm)
        ax, ay = nf[a, _X], nf[a, _Y]
        d = math.hypot(qx - ax, qy - ay)
        if d == 0.0:
            continue
        if d > step:  # steer: one step of at most `range` towards the sample
            qx = ax + (qx - ax) * step / d
            qy = ay + (qy - ay) * step / d
            d = step
        st[_CHECKS] += 1
        if not _segment_free(ax, ay, qx, qy, data, first, items, meta):
            continue
        at_goal = qx == gx and qy == gy
        if kind == 0:
            k = _add_node(qx, qy, a, nf[a, _COST] + d, 0, nf, ni, head, st, prm)
            if at_goal:
                goals[0] = k
                st[_NGOALS] = 1
                prm[_BEST] = nf[k, _COST]
                return SOLVED
            continue
        if at_goal and st[_NGOALS] >= goals.shape[0]:
            continue
        # RRT*: the cheapest collision-free parent among the neighbours within r(n)
        n = st[_N] + 1
        r = min(prm[_GAMMA] * math.sqrt(math.log(n) / n), step)
        m = _within(qx, qy, r, 0, nf, ni, head, prm, near)
        best_parent = a
        best_cost = nf[a, _COST] + d
        for j in range(m):
            v = near[j]
            near_cost[j] = nf[v, _COST] + math.hypot(nf[v, _X] - qx, nf[v, _Y] - qy)
            near_ok[j] = 1 if v == a else 0
        order = np.argsort(near_cost[:m])
        for oj in range(m):  # cheapest first: the first free one is the best parent
            j = order[oj]
            if near_cost[j] >= best_cost:
                break
            v = near[j]
            st[_CHECKS] += 1
            if _segment_free(nf[v, _X], nf[v, _Y], qx, qy, data, first, items, meta):
                near_ok[j] = 1
                best_parent = v
                best_cost = near_cost[j]
                break
            near_ok[j] = 2
        k = _add_node(qx, qy, best_parent, best_cost, 0, nf, ni, head, st, prm)
        # rewire the neighbours through the new state where that is cheaper
        for j in range(m):
            v = near[j]
            if v == best_parent:
                continue
            c = best_cost + math.hypot(nf[v, _X] - qx, nf[v, _Y] - qy)
            if c >= nf[v, _COST] - 1e-12 or near_ok[j] == 2:
                continue
            if near_ok[j] == 0:
                st[_CHECKS] += 1
                if not _segment_free(qx, qy, nf[v, _X], nf[v, _Y], data, first, items, meta):
                    continue
            _reparent(v, k, c, nf, ni, stack)
        if at_goal:
            goals[st[_NGOALS]] = k
            st[_NGOALS] += 1
        if st[_NGOALS] > 0:
            best = np.inf
            for gi in range(st[_NGOALS]):
                best = min(best, nf[goals[gi], _COST])
            if best < prm[_BEST]:
                first_time = prm[_BEST] == np.inf
                prm[_BEST] = best
                status = SOLVED
                if first_time:  # at once, so that the caller times the first solution
                    return SOLVED
    return status


# ------------------------------------------------------------------------ RRT-Connect
@nb.njit(cache=True)
def connect_slice(
    n_iter: int,
    nf: npt.NDArray[np.float64],
    ni: npt.NDArray[np.int32],
    head: npt.NDArray[np.int32],
    st: npt.NDArray[np.int64],
    rng: npt.NDArray[np.uint64],
    prm: npt.NDArray[np.float64],
    data: npt.NDArray[np.float64],
    first: npt.NDArray[np.int64],
    items: npt.NDArray[np.int32],
    meta: npt.NDArray[np.float64],
) -> int:
    """Up to `n_iter` iterations of RRT-Connect; node 0 roots the start tree (tree 0), node 1
    the goal tree (tree 1). On SOLVED, st[_BRIDGE_A] / st[_BRIDGE_B] are the two trees' nodes
    where they met (the same point)."""
    step = prm[_RANGE]
    cap = nf.shape[0]
    for _ in range(n_iter):
        if st[_N] + 1 >= cap:
            return FULL
        if st[_N] >= st[_REGRID_AT]:
            return REGRID
        st[_ITER] += 1
        grow = st[_TOGGLE]
        other = 1 - grow
        st[_TOGGLE] = other
        qx, qy = _sample(rng, prm, np.inf, False)
        # EXTEND the growing tree one step towards the sample
        a = _nearest(qx, qy, grow, nf, ni, head, prm)
        ax, ay = nf[a, _X], nf[a, _Y]
        d = math.hypot(qx - ax, qy - ay)
        if d == 0.0:
            continue
        if d > step:
            qx = ax + (qx - ax) * step / d
            qy = ay + (qy - ay) * step / d
            d = step
        st[_CHECKS] += 1
        if not _segment_free(ax, ay, qx, qy, data, first, items, meta):
            continue
        k = _add_node(qx, qy, a, nf[a, _COST] + d, grow, nf, ni, head, st, prm)
        # CONNECT: the other tree extends towards the new state until it reaches it or is
        # trapped
        while True:
            if st[_N] + 1 >= cap:
                return FULL
            b = _nearest(qx, qy, other, nf, ni, head, prm)
            bx, by = nf[b, _X], nf[b, _Y]
            e = math.hypot(qx - bx, qy - by)
            reached = e <= step
            tx, ty = qx, qy
            if not reached:
                tx = bx + (qx - bx) * step / e
                ty = by + (qy - by) * step / e
                e = step
            st[_CHECKS] += 1
            if not _segment_free(bx, by, tx, ty, data, first, items, meta):
                break
            j = _add_node(tx, ty, b, nf[b, _COST] + e, other, nf, ni, head, st, prm)
            if reached:
                st[_BRIDGE_A] = k if grow == 0 else j
                st[_BRIDGE_B] = j if grow == 0 else k
                return SOLVED
    return RUNNING


# ------------------------------------------------------------------------ BIT* / lazy PRM* batches
@nb.njit(cache=True)
def _heap_push(
    hk: npt.NDArray[np.float64], hv: npt.NDArray[np.int64], n: int, key: float, val: int
) -> int:
    i = n
    while i > 0:
        p = (i - 1) >> 1
        if hk[p] <= key:
            break
        hk[i] = hk[p]
        hv[i] = hv[p]
        i = p
    hk[i] = key
    hv[i] = val
    return n + 1


@nb.njit(cache=True)
def _heap_pop(hk: npt.NDArray[np.float64], hv: npt.NDArray[np.int64], n: int) -> int:
    """Removes the root (read hk[0], hv[0] before); returns the new size."""
    n -= 1
    key = hk[n]
    val = hv[n]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= n:
            break
        if c + 1 < n and hk[c + 1] < hk[c]:
            c += 1
        if hk[c] >= key:
            break
        hk[i] = hk[c]
        hv[i] = hv[c]
        i = c
    if n > 0:
        hk[i] = key
        hv[i] = val
    return n


@nb.njit(cache=True)
def batch_search(
    informed: bool,
    n_new: int,
    eta: float,
    pts: npt.NDArray[np.float64],
    n_pts: int,
    rng: npt.NDArray[np.uint64],
    prm: npt.NDArray[np.float64],
    st: npt.NDArray[np.int64],
    data: npt.NDArray[np.float64],
    first: npt.NDArray[np.int64],
    items: npt.NDArray[np.int32],
    meta: npt.NDArray[np.float64],
) -> tuple[int, npt.NDArray[np.float64], int, npt.NDArray[np.int64]]:
    """One batch: prune, add `n_new` free samples, search the implicit RGG lazily.

    `pts[:n_pts]` are the kept samples, start at 0 and goal at 1 (len(pts) must leave room
    for `n_new` more). Returns (status, pts, n_pts, path): path = sample indices from start
    to goal when this batch found a cheaper solution than prm[_BEST] (which is then
    updated), else empty.
    """
    sx, sy, gx, gy = prm[_SX], prm[_SY], prm[_GX], prm[_GY]
    best = prm[_BEST]
    # prune: samples that cannot lie on a better path (f̂ = ĝ + ĥ ≥ best) go
    if best < np.inf:
        m = 2
        for i in range(2, n_pts):
            x, y = pts[i, 0], pts[i, 1]
            if math.hypot(x - sx, y - sy) + math.hypot(gx - x, gy - y) < best:
                pts[m, 0] = x
                pts[m, 1] = y
                m += 1
        n_pts = m
    # new samples (free states only), from the informed set once a solution exists
    added = 0
    tries = 0
    while added < n_new and tries < 50 * n_new:
        tries += 1
        x, y = _sample(rng, prm, best, informed)
        if _segment_free(x, y, x, y, data, first, items, meta):
            pts[n_pts, 0] = x
            pts[n_pts, 1] = y
            n_pts += 1
            added += 1
    # the RGG radius over the measure of the set the samples cover
    xmin, ymin, xmax, ymax = prm[_XMIN], prm[_YMIN], prm[_XMAX], prm[_YMAX]
    mu = (xmax - xmin) * (ymax - ymin)
    if informed and best < np.inf:
        c_min = math.hypot(gx - sx, gy - sy)
        mu = min(mu, math.pi * 0.25 * best * math.sqrt(max(best * best - c_min * c_min, 0.0)))
    q = n_pts
    r = eta * 2.0 * math.sqrt(1.5) * math.sqrt(mu / math.pi) * math.sqrt(math.log(q) / q)
    # a grid over the samples with cells of r: neighbours lie in the 3 × 3 block
    cell = max(r, 1e-6)
    nx = max(1, math.ceil((xmax - xmin) / cell))
    ny = max(1, math.ceil((ymax - ymin) / cell))
    ghead = np.full(nx * ny, -1, np.int64)
    gnext = np.empty(q, np.int64)
    for i in range(q):
        ix = min(max(int((pts[i, 0] - xmin) / cell), 0), nx - 1)
        iy = min(max(int((pts[i, 1] - ymin) / cell), 0), ny - 1)
        c = iy * nx + ix
        gnext[i] = ghead[c]
        ghead[c] = i
    # lazy edge-queue search from the start: key g(u) + ĉ(u, x) + ĥ(x), edges checked when
    # taken off the queue; a state joins the tree at most once (with a consistent
    # heuristic the first free edge into it is its cheapest)
    g = np.full(q, np.inf)
    parent = np.full(q, -1, np.int64)
    closed = np.zeros(q, np.bool_)
    cap = 1024
    hk = np.empty(cap)
    hv = np.empty(cap, np.int64)  # edge u -> x packed as u * q + x
    hn = 0
    g[0] = 0.0
    closed[0] = True
    status = RUNNING
    u = 0
    r2 = r * r
    while True:
        # push the out-edges of u (the state just added to the tree)
        ux, uy = pts[u, 0], pts[u, 1]
        ix = min(max(int((ux - xmin) / cell), 0), nx - 1)
        iy = min(max(int((uy - ymin) / cell), 0), ny - 1)
        for cy in range(max(iy - 1, 0), min(iy + 2, ny)):
            for cx in range(max(ix - 1, 0), min(ix + 2, nx)):
                x = ghead[cy * nx + cx]
                while x >= 0:
                    if not closed[x]:
                        dx = pts[x, 0] - ux
                        dy = pts[x, 1] - uy
                        d2 = dx * dx + dy * dy
                        if d2 <= r2:
                            key = g[u] + math.sqrt(d2) + math.hypot(gx - pts[x, 0], gy - pts[x, 1])
                            if key < best:
                                if hn == cap:
                                    cap *= 2
                                    hk2 = np.empty(cap)
                                    hv2 = np.empty(cap, np.int64)
                                    hk2[:hn] = hk[:hn]
                                    hv2[:hn] = hv[:hn]
                                    hk, hv = hk2, hv2
                                hn = _heap_push(hk, hv, hn, key, u * q + x)
                    x = gnext[x]
        # take edges off the queue until one joins a new state to the tree
        u = -1
        while hn > 0:
            key = hk[0]
            e = hv[0]
            hn = _heap_pop(hk, hv, hn)
            if key >= best:
                hn = 0
                break
            a, x = e // q, e % q
            if closed[x]:
                continue
            st[_ITER] += 1
            st[_CHECKS] += 1
            ax, ay, bx, by = pts[a, 0], pts[a, 1], pts[x, 0], pts[x, 1]
            if not _segment_free(ax, ay, bx, by, data, first, items, meta):
                continue
            closed[x] = True
            g[x] = g[a] + math.hypot(pts[x, 0] - pts[a, 0], pts[x, 1] - pts[a, 1])
            parent[x] = a
            u = x
            break
        if u < 0:
            break
        if u == 1:  # the goal: every edge left in the queue is at least this expensive
            best = g[1]
            prm[_BEST] = best
            status = SOLVED
            break
    if status != SOLVED:
        return status, pts, n_pts, np.zeros(0, np.int64)
    n_path = 1
    v = 1
    while v != 0:
        v = parent[v]
        n_path += 1
    path = np.empty(n_path, np.int64)
    v = 1
    for i in range(n_path - 1, -1, -1):
        path[i] = v
        v = parent[v] if v != 0 else 0
    return status, pts, n_pts, path


# ------------------------------------------------------------------------ the driver
@dataclass
class CompiledRun:
    """What one compiled planning run produced."""

    waypoints: npt.NDArray[np.float64] | None  # raw path (N, 2), None without a solution
    solve_ms: float
    first_solution_ms: float | None
    iterations: int
    edge_checks: int
    cost_trace: list[tuple[float, float]] = field(default_factory=list)  # (ms, cost m)


def _path_from(nf: npt.NDArray[np.float64], ni: npt.NDArray[np.int32], k: int) -> list[int]:
    out = [k]
    while ni[out[-1], _PARENT] >= 0:
        out.append(int(ni[out[-1], _PARENT]))
    return out[::-1]


def _rng(seed: int) -> npt.NDArray[np.uint64]:
    return np.array([(seed * 0x9E3779B97F4A7C15 + 0x2545F4914F6CDD1D) % 2**64], np.uint64)


def solve(
    planner: str,
    index: CircleIndex,
    start: tuple[float, float],
    goal: tuple[float, float],
    seed: int,
    range_m: float,
    time_limit_s: float,
    max_iterations: int,
    stop_at_first: bool,
) -> CompiledRun:
    """Run one compiled planner until its budget ends (or its first solution); start and
    goal are already known to be strictly safe."""
    _ensure_compiled(planner)
    xmin, ymin, xmax, ymax = index.bounds
    extent = max(xmax - xmin, ymax - ymin)
    mu = (xmax - xmin) * (ymax - ymin)
    min_cell = max(extent / 1024.0, 1e-3)

    def nn_cell(n_nodes: int) -> float:  # about NN_PER_CELL nodes per cell if spread evenly
        return max(math.sqrt(mu * NN_PER_CELL / max(n_nodes, 1)), min_cell)

    nnx = nny = 1
    gamma = REWIRE_FACTOR * 2.0 * math.sqrt(1.5) * math.sqrt(mu / math.pi)
    nn = (xmin, ymin, 2.0 * extent, nnx, nny)  # one cell until the first regrid
    prm = np.array([xmin, ymin, xmax, ymax, *start, *goal, range_m, gamma, *nn, math.inf])
    st = np.zeros(8, np.int64)
    rng = _rng(seed)
    geo = (index.data, index.first, index.items, index.meta)
    trace: list[tuple[float, float]] = []
    first_ms: float | None = None
    t0 = time.perf_counter()
    deadline = t0 + time_limit_s

    def out_of_budget() -> bool:
        if max_iterations and st[_ITER] >= max_iterations:
            return True
        return time.perf_counter() >= deadline

    def slice_len() -> int:
        if max_iterations:
            return int(min(SLICE_ITERATIONS, max_iterations - st[_ITER]))
        return SLICE_ITERATIONS

    wp: npt.NDArray[np.float64] | None = None
    if planner in ("bitstar", "prmstar"):
        informed = planner == "bitstar"
        pts = np.zeros((2 + BATCH_SAMPLES, 2))
        pts[0], pts[1] = start, goal
        n_pts = 2
        while not out_of_budget():
            if len(pts) < n_pts + BATCH_SAMPLES:
                pts = np.concatenate([pts, np.zeros((max(len(pts), BATCH_SAMPLES), 2))])
            status, pts, n_pts, path = batch_search(
                informed, BATCH_SAMPLES, REWIRE_FACTOR, pts, n_pts, rng, prm, st, *geo
            )
            if status == SOLVED:
                ms = (time.perf_counter() - t0) * 1e3
                wp = pts[path].copy()
                trace.append((ms, float(prm[_BEST])))
                if first_ms is None:
                    first_ms = ms
                    if stop_at_first:
                        break
        return CompiledRun(
            wp, (time.perf_counter() - t0) * 1e3, first_ms, int(st[_ITER]), int(st[_CHECKS]), trace
        )

    cap = 4096
    nf = np.zeros((cap, 3))
    ni = np.full((cap, 5), -1, np.int32)
    n_trees = 2 if planner == "rrtconnect" else 1
    head = np.full((n_trees, nnx * nny), -1, np.int32)
    _add_node(start[0], start[1], -1, 0.0, 0, nf, ni, head, st, prm)
    if planner == "rrtconnect":
        _add_node(goal[0], goal[1], -1, 0.0, 1, nf, ni, head, st, prm)
    kind = {"rrt": 0, "rrtstar": 1, "informed_rrtstar": 2}.get(planner, -1)
    goals = np.full(MAX_GOALS, -1, np.int32)
    near = np.empty(MAX_NEAR, np.int32)
    stack = np.empty(1 << 16, np.int32)
    st[_REGRID_AT] = 8
    while not out_of_budget():
        n = slice_len()
        if planner == "rrtconnect":
            status = connect_slice(n, nf, ni, head, st, rng, prm, *geo)
        else:
            status = rrt_slice(kind, n, nf, ni, head, st, rng, prm, goals, near, stack, *geo)
        if status == FULL:
            cap *= 2
            nf = np.concatenate([nf, np.zeros_like(nf)])
            ni = np.concatenate([ni, np.full_like(ni, -1)])
            continue
        if status == REGRID:
            st[_REGRID_AT] *= 2
            head = regrid(nf, ni, n_trees, st, prm, nn_cell(int(st[_REGRID_AT])))
            continue
        if status == SOLVED:
            ms = (time.perf_counter() - t0) * 1e3
            if first_ms is None:
                first_ms = ms
            if planner == "rrtconnect":
                a = _path_from(nf, ni, int(st[_BRIDGE_A]))
                b = _path_from(nf, ni, int(st[_BRIDGE_B]))
                nodes = a + b[::-1][1:]
                wp = nf[nodes, :2].copy()
                trace.append((ms, float(np.sum(np.hypot(*np.diff(wp, axis=0).T)))))
                break
            trace.append((ms, float(prm[_BEST])))
            if planner == "rrt" or stop_at_first:
                break
    if kind >= 0 and st[_NGOALS] > 0:
        best = min(range(int(st[_NGOALS])), key=lambda i: nf[goals[i], _COST])
        wp = nf[_path_from(nf, ni, int(goals[best])), :2].copy()
        ms = (time.perf_counter() - t0) * 1e3
        if not trace or trace[-1][1] > prm[_BEST]:
            trace.append((ms, float(prm[_BEST])))
    return CompiledRun(
        wp, (time.perf_counter() - t0) * 1e3, first_ms, int(st[_ITER]), int(st[_CHECKS]), trace
    )


_WARM: set[str] = set()  # planners whose kernels this process has compiled or loaded


def _ensure_compiled(planner: str) -> None:
    """Run `planner` once on a tiny world first, so that numba's compiling (or loading from
    its on-disk cache) never counts against a query's time budget."""
    if planner in _WARM:
        return
    _WARM.add(planner)
    index = CircleIndex(np.array([[2.0, 2.0]]), np.array([0.5]), 0.1, (0.0, 0.0, 4.0, 4.0))
    solve(planner, index, (0.5, 0.5), (3.5, 3.5), 0, 1.0, 60.0, 2000, True)


def warm_up() -> None:
    """Compile (or load) every planner's kernels now, e.g. at install time."""
    for planner in ("rrt", "rrtconnect", "rrtstar", "informed_rrtstar", "bitstar", "prmstar"):
        _ensure_compiled(planner)
