"""Read CARMEN laser logs (`FLASER` lines, optionally gzipped) as planar scans with poses.

A line reads `FLASER n r_1 .. r_n x y theta odom_x odom_y odom_theta timestamp host logger_ts`
(ranges in m, laser pose in m / rad). The beams span 180 degrees: beam i points at
`theta + (i - n/2)·π/n`, i.e. -90 .. +89 degrees for n = 180. Other message types are skipped.
"""

from __future__ import annotations

import gzip
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt


class InvalidLog(ValueError):  # noqa: N818 (pairs with InvalidMap)
    """A laser log line cannot be parsed; the message names the file, line and problem."""


@dataclass(frozen=True)
class LaserRecord:
    """One scan: ranges (n,) m, laser pose in the map frame, beam geometry, time."""

    ranges: npt.NDArray[np.float64]
    x: float  # m
    y: float  # m
    theta: float  # rad
    angle_min_rad: float
    angle_increment_rad: float
    timestamp_s: float


def read_flaser(path: str | Path) -> Iterator[LaserRecord]:
    """Yield every FLASER record of a CARMEN log (`.gz` read transparently)."""
    p = Path(path)
    opener = gzip.open if p.suffix == ".gz" else open
    try:
        fh = opener(p, "rt", encoding="ascii")
    except OSError as exc:
        raise InvalidLog(f"{p}: cannot open: {exc}") from None
    with fh:
        for lineno, line in enumerate(fh, start=1):
            if not line.startswith("FLASER"):
                continue
            parts = line.split()
            try:
                n = int(parts[1])
                values = [float(v) for v in parts[2 : 2 + n + 3]]
                ts = float(parts[2 + n + 6])
            except (IndexError, ValueError):
                raise InvalidLog(f"{p}:{lineno}: malformed FLASER line") from None
            if len(values) != n + 3 or n <= 0:
                raise InvalidLog(f"{p}:{lineno}: FLASER line has too few fields")
            inc = math.pi / n
            yield LaserRecord(
                ranges=np.asarray(values[:n]),
                x=values[n],
                y=values[n + 1],
                theta=values[n + 2],
                angle_min_rad=-(n // 2) * inc,
                angle_increment_rad=inc,
                timestamp_s=ts,
            )
