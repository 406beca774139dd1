"""Open-list keys and radix-heap buckets shared by the grid searches (`astar`, `jps`).

Both searches order their open list by f = g + h rounded to 2^-20 cells (an int64 key) in a
*radix heap*: with a consistent heuristic the smallest key never decreases, so a key can be
filed by the highest bit in which it differs from the last key taken off (bucket 0: equal
keys, taken off last in, first out). A push is O(1); when bucket 0 runs dry the lowest
non-empty bucket's minimum becomes the new last key and that bucket's entries move to lower
buckets, at most once per bit, so the work is O(log range) per entry with no sift-down.

Buckets are singly linked lists through a pool of entries (`key`, `node`, `next` arrays).
The heap code itself is written out inside each search kernel: numba passes arrays to a
helper function with reference counting, which costs more than the heap operation.

Rounding f makes ties exact: equal f values computed along different step orders differ in
their last bits. Distinct octile lengths a + b√2 differ far more than 2^-20 on any grid we
plan on, so rounding never changes an optimal length; with graded costs a path is optimal to
within ~2^-19 cells. LIFO among equal keys expands the newest (deepest) node first, which
keeps the search narrow on open ground.
"""

from __future__ import annotations

import math

import numba as nb
from llvmlite import ir  # type: ignore[import-untyped]
from numba.core import cgutils, types
from numba.extending import intrinsic

SQRT2 = math.sqrt(2.0)
F_QUANTUM = float(2**20)  # open-list keys count f in units of 2^-20 cells
KEY_MAX = 2**62  # larger f values (only past the thesis's MAX_OCC_COST steps) share one key
N_BUCKETS = 65  # bucket 0 (key == last) and one per differing bit


@intrinsic
def _clz64(typingctx, x):  # type: ignore[no-untyped-def]
    """Count of leading zero bits of an int64 (LLVM ctlz, one instruction)."""
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.ctlz(args[0], cgutils.false_bit)  # false: defined (64) at zero

    return sig, codegen


@intrinsic
def prefetch(typingctx, arr, index):  # type: ignore[no-untyped-def]
    """Hint the CPU to load `arr[index]` (a row, for a 2-D array) into cache; no effect else.

    A search prefetches the data of a node it pushes, which it will read when it expands it.
    """
    sig = types.void(arr, index)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        stride = cgutils.unpack_tuple(builder, ary.strides, aryty.ndim)[0]
        i8p = ir.IntType(8).as_pointer()
        index = args[1]
        if index.type.width < stride.type.width:
            index = builder.zext(index, stride.type)  # callers pass non-negative indices
        offset = builder.mul(index, stride)
        ptr = builder.gep(builder.bitcast(ary.data, i8p), [offset])
        i32 = ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0")
        builder.call(fn, [ptr, i32(0), i32(3), i32(1)])  # read, keep in all levels, data
        return context.get_dummy_value()

    return sig, codegen


@nb.njit(cache=True, inline="always")
def f_key(f: float, last: int) -> int:
    """The open-list key of f: rounded to 2^-20 cells, never below the last key taken off.

    The clamp only absorbs float wobble: with a consistent heuristic a child's exact f is
    never below its parent's, so a rounded key under `last` is a tie, not an inversion.
    """
    fq = math.floor(f * F_QUANTUM + 0.5)
    key = KEY_MAX if fq >= KEY_MAX else int(fq)  # compare as floats: no int overflow
    return max(key, last)


@nb.njit(cache=True, inline="always")
def bucket_of(key: int, last: int) -> int:
    """Radix-heap bucket of `key` (≥ `last`): 0 if equal, else 1 + the highest differing bit."""
    x = key ^ last
    return 0 if x == 0 else 64 - _clz64(x)  # type: ignore[call-arg]
