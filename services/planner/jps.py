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

JPS+ precomputes, per cell and move, how far the jump goes (`jump_tables`, O(cells)): a
positive value is the number of steps to the jump point, zero or negative minus the number
of free steps before a wall. A query then jumps in O(1); the goal stops a jump when it lies
on the ray (straight), or when the diagonal reaches the goal's row or column ("target"
jump point), within the free steps.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import numpy.typing as npt

from services.planner.openlist import KEY_MAX, N_BUCKETS, SQRT2, bucket_of, f_key, prefetch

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
        for x in range(1, wp - 1):  # W (-1), left to right
            i = y * wp + x
            if free[u(i)] != 0:
                j = i - 1
                if free[u(j)] == 0:
                    d = 0
                elif free[u(j - wp)] > free[u(i - wp)] or free[u(j + wp)] > free[u(i + wp)]:
                    d = 1
                else:
                    d = _further(jd[u(j), 1] >> 1)
                jd[u(i), 1] = 2 * d + (free[u(i - wp)] > free[u(i - 1 - wp)])
        for x in range(1, wp - 1):  # S (+wp), SE (+wp+1), SW (+wp-1): from the row below
            i = y * wp + x
            if free[u(i)] == 0:
                continue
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
    """JPS+ from `start` to `goal` (padded indices) where every step costs length × `m0`.

    Same conventions as `astar._search`: `state[i] == gen` open, `gen + 1` expanded; the
    open list is the radix heap of `openlist` over the entry pool (pkey, pnode, pnext).
    `parent` links jump points (trace with `trace`), `pdir` is the move that reached each.
    Returns (status, jump points expanded), status 1 found, 0 unreachable, -1 pool too small.
    Indices are cast to unsigned before indexing so numba emits no negative-index wraparound.
    """
    u64 = np.uint64
    offs = np.array([1, -1, wp, -wp, wp + 1, wp - 1, -wp + 1, -wp - 1])
    ddx = np.array([1, -1, 0, 0, 1, -1, 1, -1])
    ddy = np.array([0, 0, 1, -1, 1, 1, -1, -1])
    slen = np.array([1.0, 1.0, 1.0, 1.0, SQRT2, SQRT2, SQRT2, SQRT2])
    # candidate moves per arrival move, as bit masks: natural moves, and per side (0: +row or
    # +column) the forced straight move and its diagonal
    natural = np.array([1 << 0, 1 << 1, 1 << 2, 1 << 3, 0x15, 0x26, 0x49, 0x8A])
    forced = np.array([[0x14, 0x48], [0x24, 0x88], [0x11, 0x22], [0x41, 0x82]])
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
        if top + 8 > cap:
            return -1, expansions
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
        for j in range(cnt[moves]):
            k = tab[moves, j]
            dist = jd[uc, k] >> 1  # an int64 (numba compiles int() of an int16 as a call)
            reach = dist if dist > 0 else -dist
            ex = ddx[k]
            ey = ddy[k]
            s = 0
            if k < 4:  # the goal on this ray, within reach, stops the jump
                if ex != 0:
                    if ry == 0 and 0 < rx * ex <= reach:
                        s = rx * ex
                elif rx == 0 and 0 < ry * ey <= reach:
                    s = ry * ey
            elif rx * ex > 0 and ry * ey > 0:  # the goal's row or column stops a diagonal
                t = min(rx * ex, ry * ey)
                if t <= reach:
                    s = t
            if s == 0:
                if dist <= 0:
                    continue
                s = dist
            nxt = cur + s * offs[k]
            un = u64(nxt)
            st = state[un]
            if st == closed:
                continue
            gn = gcur + s * slen[k] * m0
            if st != gen or gn < g[un]:
                prefetch(jd, un)  # type: ignore[call-arg]  # far apart: fetch the row early
                g[un] = gn
                state[un] = gen
                parent[un] = cur
                pdir[un] = k
                dx = abs(rx - s * ex)
                dy = abs(ry - s * ey)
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
    """Every cell (ix, iy) from the start to `goal`, filling the straight/diagonal jumps."""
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
        px, py = p % wp, p // wp
        sx = 1 if px > x else (-1 if px < x else 0)
        sy = 1 if py > y else (-1 if py < y else 0)
        while x != px or y != py:
            x += sx
            y += sy
            i -= 1
            out[i, 0] = x - 1
            out[i, 1] = y - 1
        cur = p
    return out
