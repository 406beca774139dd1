"""Read CARMEN laser logs (`FLASER` lines, optionally gzipped) as planar scans with poses.

A line reads `FLASER n r_1 .. r_n x y theta odom_x odom_y odom_theta timestamp host logger_ts`
(ranges in m, laser pose in m / rad). The beams span 180 degrees: beam i points at
`theta + (i - n/2)·π/n`, i.e. -90 .. +89 degrees for n = 180. Other message types are skipped.
`build_map` integrates a whole log into an occupancy grid (`footpath map LOG.gz` uses it).
"""

from __future__ import annotations

import gzip
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from services.mapper.maps import GridMap
from services.mapper.occupancy import LogOddsGrid, LogOddsParams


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


def build_map(
    path: str | Path,
    resolution_m: float = 0.05,
    max_range_m: float = 50.0,
    no_return_m: float = 80.0,
    p_miss: float = 0.48,
    keep_before_hit_m: float = 0.1,
) -> GridMap:
    """Integrate every FLASER scan of a log into a log-odds grid sized to the scans' reach.

    Readings at or above `no_return_m` are no-returns (CARMEN logs write the sensor maximum,
    81.83 m for the Intel log); returns beyond `max_range_m` are not trusted. The defaults are
    the ones the Intel Research Lab test measures (misses weaker than hits, p_miss 0.48, since
    the corrected poses still carry a few centimetres of error).
    """
    recs = list(read_flaser(path))
    if not recs:
        raise InvalidLog(f"{path}: no FLASER lines")
    ends_x, ends_y = [], []
    for r in recs:
        ok = r.ranges < max_range_m
        ang = r.theta + r.angle_min_rad + np.flatnonzero(ok) * r.angle_increment_rad
        ends_x.append(r.x + r.ranges[ok] * np.cos(ang))
        ends_y.append(r.y + r.ranges[ok] * np.sin(ang))
    xs = np.concatenate([*ends_x, [r.x for r in recs]])
    ys = np.concatenate([*ends_y, [r.y for r in recs]])
    pad = 2 * resolution_m
    x0, y0 = float(xs.min()) - pad, float(ys.min()) - pad
    w = math.ceil((float(xs.max()) + pad - x0) / resolution_m)
    h = math.ceil((float(ys.max()) + pad - y0) / resolution_m)
    grid = LogOddsGrid(
        w,
        h,
        resolution_m,
        x0,
        y0,
        LogOddsParams(p_miss=p_miss),
        keep_before_hit_m=keep_before_hit_m,
    )
    for r in recs:
        grid.insert_scan(
            r.ranges,
            r.angle_min_rad,
            r.angle_increment_rad,
            0.0,
            no_return_m,
            r.x,
            r.y,
            r.theta,
            max_range_m=max_range_m,
        )
    return grid.to_gridmap(source=str(path))
