"""Jump Point Search with precomputed jumps (JPS+) for grids of uniform step cost.

Harabor & Grastien's JPS (AAAI 2011) in its no-corner-cutting form (ICAPS 2014, the rule of
the Moving AI octile benchmarks and of `astar`): on a grid where every passable cell costs
the same, many optimal paths are symmetric, and A* need only expand *jump points*, the cells
where an optimal path may have to turn. The search is exact: it returns the same least cost
as A* over every cell, while expanding a small fraction of the cells.

Moves are the 8 of `astar` (E, W, S, N, SE, SW, NE, NW in padded-index order
1, -1, wp, -wp, wp+1, wp-1, -wp+1, -wp-1; "S" is +1 row). With no corner cutting:

- a node reached by a straight move d keeps d, plus, for each perpendicular u whose cell
  beside the previous node is blocked while the cell beside this node is free, the *forced*
  moves u and d+u (only this node leads there optimally);
- a node reached diagonally keeps that diagonal and its two straight components (the side
  cells of a diagonal move are free, so nothing is forced);
- a straight jump stops at the first cell with a forced move, a diagonal jump at the first
  cell from which a straight jump along one of its components stops somewhere.

JPS+ precomputes, per cell and move, how far the jump goes and the forced moves
(`jump_tables`, O(cells)), so a query jumps in O(1). Two refinements, both exact:

- *Intermediate pruning* (Harabor & Grastien 2014): the jump points a diagonal stops at are
  not queued; the diagonal is followed to its end, and the jump points of the straight rays
  from each of its stops become successors of the node expanded, reached diagonally first,
  then straight. The goal ends a straight ray it lies on, or the ray from the cell where a
  diagonal crosses the goal's row or column.
- *Dead ends* (`dead_ends`): cells with a single neighbour are pruned, repeatedly, before
  the tables are built; a start or goal in such a tree walks up it first (`route`).
"""

from __future__ import annotations

from typing import Any

import numba as nb
import numpy as np
import numpy.typing as npt

from services.planner.openlist import KEY_MAX, N_BUCKETS, SQRT2, bucket_of, f_key, prefetch

Index = int | np.integer[Any]  # numba passes int64 or uint64 scalars
MAX_JUMP = 16000  # tables hold 2 × distance in int16: larger grids use plain A*


@nb.njit(cache=True, inline="always")
def _further(d: int) -> int:
    """The table value one step back along a move: one more step to the jump point or wall."""
    return d + 1 if d > 0 else d - 1


@nb.njit(cache=True)
def jump_tables(free: npt.NDArray[np.uint8], height: int, wp: int) -> npt.NDArray[np.int16]:
    """Per padded cell and move (n, 8): jump distance × 2 + forced bit.

    Distance (`value >> 1`): > 0 steps to the next jump point along the move, ≤ 0 minus the
    free steps before a wall. Forced bit (`value & 1`) of entry 2k + j: arriving here by the
    straight move k (E, W, S, N), the cell on side j (0: +row or +column, 1: the other) is
    free while the one beside the previous cell is blocked, so the search must turn there.

    `free` is the padded passability grid (height × wp, border blocked). Rows are swept
    bottom-up for the moves that look at the row below (S, SE, SW) and the row itself (E, W),
    then top-down for those that look at the row above (N, NE, NW), so every distance is
    computed from the one a step further along its move: a straight move stops at a cell
    with a forced neighbour, a diagonal at a cell whose straight components stop somewhere.
    Entries of blocked cells are never read and left unset. Indices are cast to unsigned:
    numba then skips its negative-index wraparound code.
    """
    u = np.uint64
    jd = np.empty((height * wp, 8), np.int16)
    for y in range(height - 2, 0, -1):
        for x in range(wp - 2, 0, -1):  # E (+1), right to left
            i = y * wp + x
            if free[u(i)] != 0:
                j = i + 1
                if free[u(j)] == 0:
                    d = 0
                elif free[u(j - wp)] > free[u(i - wp)] or free[u(j + wp)] > free[u(i + wp)]:
                    d = 1
                else:
                    d = _further(jd[u(j), 0] >> 1)
                jd[u(i), 0] = 2 * d + (free[u(i + wp)] > free[u(i - 1 + wp)])
        for x in range(1, wp - 1):  # W (-1), left to right; S, SE, SW from the row below
            i = y * wp + x
            if free[u(i)] == 0:
                continue
            j = i - 1
            if free[u(j)] == 0:
                d = 0
            elif free[u(j - wp)] > free[u(i - wp)] or free[u(j + wp)] > free[u(i + wp)]:
                d = 1
            else:
                d = _further(jd[u(j), 1] >> 1)
            jd[u(i), 1] = 2 * d + (free[u(i - wp)] > free[u(i - 1 - wp)])
            j = i + wp
            if free[u(j)] == 0:
                d = 0
            elif free[u(j - 1)] > free[u(i - 1)] or free[u(j + 1)] > free[u(i + 1)]:
                d = 1
            else:
                d = _further(jd[u(j), 2] >> 1)
            jd[u(i), 2] = 2 * d + (free[u(i + wp)] > free[u(i + 1 + wp)])
            j = i + wp + 1
            if free[u(j)] == 0 or free[u(i + 1)] == 0 or free[u(i + wp)] == 0:
                d = 0
            elif jd[u(j), 0] >> 1 > 0 or jd[u(j), 2] >> 1 > 0:
                d = 1
            else:
                d = _further(jd[u(j), 4] >> 1)
            jd[u(i), 4] = 2 * d + (free[u(i + 1)] > free[u(i + 1 - wp)])
            j = i + wp - 1
            if free[u(j)] == 0 or free[u(i - 1)] == 0 or free[u(i + wp)] == 0:
                d = 0
            elif jd[u(j), 1] >> 1 > 0 or jd[u(j), 2] >> 1 > 0:
                d = 1
            else:
                d = _further(jd[u(j), 5] >> 1)
            jd[u(i), 5] = 2 * d + (free[u(i - 1)] > free[u(i - 1 - wp)])
    for y in range(1, height - 1):
        for x in range(1, wp - 1):  # N (-wp), NE (-wp+1), NW (-wp-1): from the row above
            i = y * wp + x
            if free[u(i)] == 0:
                continue
            j = i - wp
            if free[u(j)] == 0:
                d = 0
            elif free[u(j - 1)] > free[u(i - 1)] or free[u(j + 1)] > free[u(i + 1)]:
                d = 1
            else:
                d = _further(jd[u(j), 3] >> 1)
            jd[u(i), 3] = 2 * d + (free[u(i - wp)] > free[u(i + 1 - wp)])
            j = i - wp + 1
            if free[u(j)] == 0 or free[u(i + 1)] == 0 or free[u(i - wp)] == 0:
                d = 0
            elif jd[u(j), 0] >> 1 > 0 or jd[u(j), 3] >> 1 > 0:
                d = 1
            else:
                d = _further(jd[u(j), 6] >> 1)
            jd[u(i), 6] = 2 * d + (free[u(i + 1)] > free[u(i + 1 + wp)])
            j = i - wp - 1
            if free[u(j)] == 0 or free[u(i - 1)] == 0 or free[u(i - wp)] == 0:
                d = 0
            elif jd[u(j), 1] >> 1 > 0 or jd[u(j), 3] >> 1 > 0:
                d = 1
            else:
                d = _further(jd[u(j), 7] >> 1)
            jd[u(i), 7] = 2 * d + (free[u(i - 1)] > free[u(i - 1 + wp)])
    return jd


@nb.njit(cache=True)
def dead_ends(
    free: npt.NDArray[np.uint8], wp: int
) -> tuple[npt.NDArray[np.int8], npt.NDArray[np.int32], int]:
    """Dead-end trees of the passable graph, pruned off before the jump tables are built.

    A cell with at most one passable neighbour is never inside an optimal path between two
    other cells, so such cells are removed, repeatedly, leaving the *core*; what is removed
    is a forest of trees, each hanging off one core cell (or a whole tree-shaped component).
    No removed cell is a side cell of a diagonal between two remaining ones (it would have
    two remaining neighbours), so the core graph is the original graph restricted to it.

    Returns `up` (n): -2 for core (and blocked) cells, else the move from the cell towards
    the core, -1 at the root of a tree-shaped component; `depth` (n): moves to the core or
    root (0 there); and the largest depth.
    """
    u = np.uint64
    n = free.size
    offs = np.array([1, -1, wp, -wp, wp + 1, wp - 1, -wp + 1, -wp - 1])
    up = np.full(n, -2, np.int8)
    depth = np.zeros(n, np.int32)
    deg = np.empty(n, np.int8)  # open moves to cells not pruned yet (set for free cells)
    stack = np.empty(n, np.int32)
    sp = 0
    for i in range(wp, n - wp):
        if free[u(i)] == 0:
            continue
        e = free[u(i + 1)]
        w = free[u(i - 1)]
        so = free[u(i + wp)]
        no = free[u(i - wp)]
        d = e + w + so + no
        d += so & e & free[u(i + wp + 1)]
        d += so & w & free[u(i + wp - 1)]
        d += no & e & free[u(i - wp + 1)]
        d += no & w & free[u(i - wp - 1)]
        deg[u(i)] = d
        if d <= 1:
            stack[sp] = i
            sp += 1
    if sp == 0:
        return up, depth, 0
    side_a = np.array([0, 0, 0, 0, 1, -1, 1, -1])  # a diagonal's side cells: i + a, i + b
    side_b = np.array([0, 0, 0, 0, wp, wp, -wp, -wp])
    order = np.empty(n, np.int32)  # pruned cells, in pruning order
    pruned = 0
    while sp > 0:
        sp -= 1
        i = stack[sp]
        e = -1
        for k in range(8):
            j = i + offs[k]
            if (
                up[u(j)] == -2
                and free[u(j)] != 0
                and (k < 4 or (free[u(i + side_a[k])] != 0 and free[u(i + side_b[k])] != 0))
            ):
                e = k  # the one neighbour left
                break
        up[u(i)] = e
        order[pruned] = i
        pruned += 1
        if e >= 0:
            j = i + offs[e]
            deg[u(j)] -= 1
            if deg[u(j)] == 1:
                stack[sp] = j
                sp += 1
    deepest = 0
    for q in range(pruned - 1, -1, -1):  # a cell's move leads to one pruned later, or the core
        i = order[q]
        if up[u(i)] >= 0:
            depth[u(i)] = depth[u(i + offs[up[u(i)]])] + 1
            deepest = max(deepest, depth[u(i)])
    return up, depth, deepest


@nb.njit(cache=True)
def route(
    up: npt.NDArray[np.int8],
    depth: npt.NDArray[np.int32],
    wp: int,
    start: int,
    goal: int,
    from_start: npt.NDArray[np.int64],
    from_goal: npt.NDArray[np.int64],
) -> tuple[int, int]:
    """Walk `start` and `goal` up their dead-end trees (`dead_ends`) until they meet or both
    reach depth 0 (a core cell or a tree root).

    `from_start[:ns]` and `from_goal[:ng]` receive the cells walked, each ending at the cell
    reached; returns (ns, ng). If both end at the same cell, that is where the two tree
    paths join (the unique path through the trees); else the path must run through the
    core between the two end cells, which exists only if both are core cells.
    """
    offs = np.array([1, -1, wp, -wp, wp + 1, wp - 1, -wp + 1, -wp - 1])
    a = start
    b = goal
    from_start[0] = a
    from_goal[0] = b
    ns = 1
    ng = 1
    while a != b and (depth[a] > 0 or depth[b] > 0):
        if depth[a] >= depth[b]:
            a += offs[up[a]]
            from_start[ns] = a
            ns += 1
        else:
            b += offs[up[b]]
            from_goal[ng] = b
            ng += 1
    return ns, ng


@nb.njit(cache=True, inline="always")
def _ray(jd: npt.NDArray[np.int16], i: Index, k: int, qx: Index, qy: Index) -> Index:
    """Steps of the straight move k from cell i to its successor, 0 if none.

    The successor is the goal, (qx, qy) cells away, if it lies on the ray within the free
    steps; else the next jump point.
    """
    d = jd[i, k] >> 1
    reach = d if d > 0 else -d
    if k < 2:  # E (+x) or W (-x)
        q = qx if k == 0 else -qx
        if qy == 0 and 0 < q <= reach:
            return q
    else:  # S (+y) or N (-y)
        q = qy if k == 2 else -qy
        if qx == 0 and 0 < q <= reach:
            return q
    return d if d > 0 else 0


@nb.njit(cache=True, error_model="numpy")
def search(
    jd: npt.NDArray[np.int16],
    m0: float,
    wp: int,
    start: int,
    goal: int,
    g: npt.NDArray[np.float64],
    parent: npt.NDArray[np.int32],
    pdir: npt.NDArray[np.int8],
    state: npt.NDArray[np.int32],
    gen: int,
    pkey: npt.NDArray[np.int64],
    pnode: npt.NDArray[np.int32],
    pnext: npt.NDArray[np.int32],
) -> tuple[int, int]:
    """JPS+ from `start` to `goal` (padded core cells) where every step costs length × `m0`.

    `jd` holds the jump tables (`jump_tables`). Same conventions as `astar._search`:
    `state[i] == gen` open, `gen + 1` expanded; the open list is the radix heap of `openlist`
    over the entry pool (pkey, pnode, pnext). `parent` links each queued node to the node
    whose expansion found it (the jump between them goes diagonally first, then straight:
    trace with `trace`), `pdir` is the move that arrived. Returns (status, nodes expanded),
    status 1 found, 0 unreachable, -1 pool too small. Indices are cast to unsigned before
    indexing so numba emits no negative-index wraparound code.
    """
    u64 = np.uint64
    offs = np.array([1, -1, wp, -wp, wp + 1, wp - 1, -wp + 1, -wp - 1])
    ddx = np.array([1, -1, 0, 0, 1, -1, 1, -1])
    ddy = np.array([0, 0, 1, -1, 1, 1, -1, -1])
    # candidate moves per arrival move, as bit masks: natural moves, and per side (0: +row or
    # +column) the forced straight move and its diagonal
    natural = np.array([1 << 0, 1 << 1, 1 << 2, 1 << 3, 0x15, 0x26, 0x49, 0x8A])
    forced = np.array([[0x14, 0x48], [0x24, 0x88], [0x11, 0x22], [0x41, 0x82]])
    comp = np.array([[0, 2], [1, 2], [0, 3], [1, 3]])  # straight parts of SE, SW, NE, NW
    # successors of one expansion: ≤ 4 straight, and per diagonal ≤ 2 per jump point on it
    nbuf = 8 * min(g.size // wp, wp) + 16
    sn = np.empty(nbuf, np.int64)  # node
    sg = np.empty(nbuf, np.float64)  # g
    sk = np.empty(nbuf, np.int64)  # arriving move
    sqx = np.empty(nbuf, np.int64)  # goal relative to the node, cells
    sqy = np.empty(nbuf, np.int64)
    tab = np.zeros((256, 8), np.int64)
    cnt = np.zeros(256, np.int64)
    for m in range(256):
        for k in range(8):
            if m >> k & 1:
                tab[m, cnt[m]] = k
                cnt[m] += 1
    head = np.full(N_BUCKETS, -1, np.int32)
    bmin = np.full(N_BUCKETS, KEY_MAX, np.int64)
    cap = pkey.size
    gx = goal % wp
    gy = goal // wp
    g[u64(start)] = 0.0
    state[u64(start)] = gen
    parent[u64(start)] = -1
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
                key = pkey[ue]
                bb = bucket_of(key, last)
                pnext[ue] = head[bb]
                head[bb] = e
                bmin[bb] = min(bmin[bb], key)
                e = e_next
            e = head[0]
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
        gcur = g[uc]
        cy = cur // wp
        rx = gx - (cur - cy * wp)  # goal relative to this node, cells
        ry = gy - cy
        d0 = np.int64(pdir[uc])
        if d0 < 0:
            moves = 0xFF
        else:
            moves = natural[d0]
            if d0 < 4:  # forced neighbours: the low bits of this cell's entries 2·d0, 2·d0 + 1
                if jd[uc, 2 * d0] & 1:
                    moves |= forced[d0, 0]
                if jd[uc, 2 * d0 + 1] & 1:
                    moves |= forced[d0, 1]
        # successors (jump points, or the goal), all with parent `cur`: a straight move's jump
        # point, and along each diagonal the jump points of the straight rays from every
        # diagonal jump point (these are not queued themselves: "intermediate pruning")
        ns = 0
        for j in range(cnt[moves]):
            k = tab[moves, j]
            if k < 4:
                s = _ray(jd, uc, k, rx, ry)
                if s > 0:
                    sn[ns] = cur + s * offs[k]
                    sg[ns] = gcur + s * m0
                    sk[ns] = k
                    sqx[ns] = rx - s * ddx[k]
                    sqy[ns] = ry - s * ddy[k]
                    prefetch(state, u64(sn[ns]))  # type: ignore[call-arg]
                    ns += 1
                continue
            ex = ddx[k]
            ey = ddy[k]
            base = cur
            bx = rx  # the goal relative to `base`
            by = ry
            t = 0  # diagonal steps from `cur` to `base`
            dist = jd[uc, k] >> 1
            while True:
                if dist > 0:  # the next diagonal jump point's row, while this one's rays run
                    prefetch(jd, u64(base + dist * offs[k]))  # type: ignore[call-arg]
                if t > 0:  # `base` is a diagonal jump point: its straight rays
                    for jc in range(2):
                        c = comp[k - 4, jc]
                        s = _ray(jd, u64(base), c, bx, by)
                        if s > 0:
                            sn[ns] = base + s * offs[c]
                            sg[ns] = gcur + (t * SQRT2 + s) * m0
                            sk[ns] = c
                            sqx[ns] = bx - s * ddx[c]
                            sqy[ns] = by - s * ddy[c]
                            prefetch(state, u64(sn[ns]))  # type: ignore[call-arg]
                            ns += 1
                reach = dist if dist > 0 else -dist
                if bx * ex > 0 and by * ey > 0:  # the diagonal crosses the goal's row/column
                    tg = min(bx * ex, by * ey)
                    if tg <= reach and (dist <= 0 or tg < dist):
                        # not a jump point, so its straight rays hold none: only the goal
                        qx = bx - tg * ex
                        qy = by - tg * ey
                        c = comp[k - 4, 0] if qy == 0 else comp[k - 4, 1]
                        rem = abs(qx + qy)
                        if rem <= -(jd[u64(base + tg * offs[k]), c] >> 1):
                            sn[ns] = goal
                            sg[ns] = gcur + ((t + tg) * SQRT2 + rem) * m0
                            sk[ns] = k if rem == 0 else c
                            sqx[ns] = 0
                            sqy[ns] = 0
                            ns += 1
                if dist <= 0:
                    break
                base += dist * offs[k]
                t += dist
                bx -= dist * ex
                by -= dist * ey
                if base == goal:
                    sn[ns] = goal
                    sg[ns] = gcur + t * SQRT2 * m0
                    sk[ns] = k
                    sqx[ns] = 0
                    sqy[ns] = 0
                    ns += 1
                    break
                dist = jd[u64(base), k] >> 1
        if top + ns > cap:
            return -1, expansions
        for j in range(ns):
            nxt = sn[j]
            un = u64(nxt)
            st = state[un]
            if st == closed:
                continue
            gn = sg[j]
            if st != gen or gn < g[un]:
                prefetch(jd, un)  # type: ignore[call-arg]  # far apart: fetch the row early
                g[un] = gn
                state[un] = gen
                parent[un] = cur
                pdir[un] = sk[j]
                dx = abs(sqx[j])
                dy = abs(sqy[j])
                h = (dx + dy) + (SQRT2 - 2.0) * min(dx, dy)
                key = f_key(gn + m0 * h, last)
                bb = bucket_of(key, last)
                ut = u64(top)
                pkey[ut] = key
                pnode[ut] = nxt
                pnext[ut] = head[bb]
                head[bb] = top
                bmin[bb] = min(bmin[bb], key)
                top += 1


@nb.njit(cache=True)
def trace(parent: npt.NDArray[np.int32], goal: int, wp: int) -> npt.NDArray[np.int64]:
    """Every cell (ix, iy) from the start to `goal`, filling in the jumps.

    A jump from a parent goes diagonally first, then straight (a diagonal's jump points
    reach their straight successors directly, `search`), so walking back from a child takes
    the straight steps first, then the diagonal ones.
    """
    n = 1
    cur = goal
    while parent[cur] != -1:
        p = parent[cur]
        n += max(abs(cur % wp - p % wp), abs(cur // wp - p // wp))
        cur = p
    out = np.empty((n, 2), np.int64)
    cur = goal
    i = n - 1
    out[i, 0] = cur % wp - 1
    out[i, 1] = cur // wp - 1
    while parent[cur] != -1:
        p = parent[cur]
        x, y = cur % wp, cur // wp
        dx, dy = p % wp - x, p // wp - y
        sx = 1 if dx > 0 else (-1 if dx < 0 else 0)
        sy = 1 if dy > 0 else (-1 if dy < 0 else 0)
        diag = min(abs(dx), abs(dy))
        for step in range(max(abs(dx), abs(dy))):
            if step < max(abs(dx), abs(dy)) - diag:  # straight: along the longer axis only
                if abs(dx) > abs(dy):
                    x += sx
                else:
                    y += sy
            else:
                x += sx
                y += sy
            i -= 1
            out[i, 0] = x - 1
            out[i, 1] = y - 1
        cur = p
    return out
