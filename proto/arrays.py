"""Packed numeric arrays for messages: little-endian bytes plus explicit dtype and shape.

Large arrays (grids, scans, clouds, circle sets, paths) travel as one `Array` struct so that
msgpack carries them as a single binary blob and JSON carries them as base64. Decoding checks
that the byte count matches dtype x shape, so a truncated or padded array is a typed error at
the edge of the process, never a reshape crash deep inside a service.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import msgspec
import numpy as np
import numpy.typing as npt

# Little-endian numpy dtype strings allowed on the wire ("|" for single-byte types).
DType = Literal["|i1", "|u1", "<i2", "<u2", "<i4", "<u4", "<i8", "<f4", "<f8"]
_ALLOWED: frozenset[str] = frozenset(DType.__args__)  # type: ignore[attr-defined]
# bytes per element of each allowed dtype (checked on every decode, so looked up, not computed)
_ITEMSIZE: dict[str, int] = {d: np.dtype(d).itemsize for d in _ALLOWED}


class ArraySizeError(ValueError):
    """The packed bytes do not match dtype x shape, or the shape is not the expected one."""


class Array(msgspec.Struct, frozen=True, kw_only=True):
    """An n-dimensional array: `dtype` (numpy little-endian string), `shape`, row-major `data`."""

    dtype: DType
    shape: tuple[int, ...]
    data: bytes

    def __post_init__(self) -> None:
        itemsize = _ITEMSIZE.get(self.dtype)
        if itemsize is None:
            raise ArraySizeError(f"dtype {self.dtype!r} is not one of {sorted(_ALLOWED)}")
        if self.shape and min(self.shape) < 0:
            raise ArraySizeError(f"negative dimension in shape {self.shape}")
        expected = math.prod(self.shape) * itemsize
        if len(self.data) != expected:
            raise ArraySizeError(
                f"array of dtype {self.dtype} and shape {self.shape} needs {expected} bytes, "
                f"got {len(self.data)}"
            )

    @classmethod
    def from_numpy(cls, a: npt.ArrayLike, dtype: DType | None = None) -> Array:
        """Pack `a` (converted to `dtype`, little-endian) into an Array."""
        arr = np.asarray(a)
        target = np.dtype(dtype) if dtype is not None else arr.dtype.newbyteorder("<")
        packed = np.ascontiguousarray(arr, dtype=target)
        name = packed.dtype.str
        if name not in _ALLOWED:
            raise ArraySizeError(f"dtype {name!r} cannot travel on the wire")
        return cls(dtype=name, shape=tuple(int(n) for n in packed.shape), data=packed.tobytes())  # type: ignore[arg-type]

    def to_numpy(self, shape: tuple[int | None, ...] | None = None) -> npt.NDArray[Any]:
        """A read-only numpy view of the data; `shape` (None = any size) is checked if given."""
        if shape is not None:
            ok = len(shape) == len(self.shape) and all(
                want is None or want == got for want, got in zip(shape, self.shape, strict=True)
            )
            if not ok:
                raise ArraySizeError(f"expected shape {shape}, got {self.shape}")
        return np.frombuffer(self.data, dtype=np.dtype(self.dtype)).reshape(self.shape)
