"""Map files in and out: ROS `map_server` YAML + image, Moving AI `.map`, plain images, `.npy`.

Every loader returns a `GridMap`: occupancy int8 (H, W) with **row 0 at the bottom** (y up),
-1 unknown, 0 free .. 100 occupied, plus the cell size and the map-frame pose of cell (0, 0)'s
outer corner — the conventions of `nav_msgs/OccupancyGrid` and of `proto.messages.OccupancyGrid`.

Image files list rows top first, so every image loader flips them vertically.

ROS `map_server` YAML (`image`, `resolution`, `origin: [x, y, yaw]`, `negate`,
`occupied_thresh`, `free_thresh`, optional `mode`: trinary (default) / scale / raw). A pixel's
shade is the mean of its colour channels scaled to 0..1 (in trinary mode an alpha channel is
averaged in as well, as map_server does); `p = 1 - shade` (or `shade` with `negate: 1`);
trinary: p > occupied_thresh -> 100, p < free_thresh -> 0, else -1; scale: the same ends and
`round(100·(p - free)/(occupied - free))` between them, transparent pixels unknown; raw: the
pixel value itself when it is 0..100, else unknown. Origin yaw is kept (map_server and Nav2
ignore it; `GridMap.world_to_cell` / `cell_center` honour it).

Moving AI `.map` (`type octile`, `height H`, `width W`, `map`, then H rows of W characters,
top row first): `.`, `G`, `S` are passable (0), `@`, `O`, `T`, `W` blocked (100). Cell size
defaults to 1.0 m, origin (0, 0). Because file rows are listed top first and row 0 of a
GridMap is the bottom, a scenario's point (x = column, y = row, row 0 = first file row) is the
cell `(ix, iy) = (x, H - 1 - y)`; `movingai_cell` does this conversion.

Plain images (.png, .pgm, .ppm, .jpg, .jpeg, .bmp, .tif, .tiff) are read with map_server's
trinary defaults (negate 0, thresholds 0.65 / 0.196) and need `resolution_m`. A `.npy` array
is already in GridMap order (row 0 = bottom); bool arrays mean occupied, integer arrays must
hold -1..100, float arrays are probabilities 0..1 (NaN = unknown); it needs `resolution_m`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, overload

import cv2
import numpy as np
import numpy.typing as npt
import yaml

from proto.arrays import Array, ArraySizeError
from proto.messages import Header, OccupancyGrid, Pose2D

IMAGE_SUFFIXES = frozenset({".png", ".pgm", ".ppm", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"})
MOVINGAI_PASSABLE = frozenset(".GS")
MOVINGAI_BLOCKED = frozenset("@OTW")
MapMode = Literal["trinary", "scale", "raw"]
_MODES: tuple[MapMode, ...] = ("trinary", "scale", "raw")

# map_server's defaults for an image given without a YAML file.
DEFAULT_OCCUPIED_THRESH = 0.65
DEFAULT_FREE_THRESH = 0.196


class InvalidMap(ValueError):  # noqa: N818 (a typed failure, named as docs/design.md names it)
    """A map file (or grid) cannot be used; the message names the file and the problem."""


PathLike = str | os.PathLike[str]
IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class GridMap:
    """An occupancy grid: int8 (H, W), row 0 = bottom (y up); -1 unknown, 0 free .. 100 occupied."""

    occupancy: np.ndarray
    resolution_m: float
    origin_x: float = 0.0  # m, map-frame pose of cell (0,0)'s outer corner
    origin_y: float = 0.0  # m
    origin_yaw: float = 0.0  # rad, rotation of the grid's x axis from the map's x axis
    source: str = ""  # file it came from, for messages

    def __post_init__(self) -> None:
        occ = self.occupancy
        where = self.source or "grid"
        if not isinstance(occ, np.ndarray) or occ.ndim != 2:
            raise InvalidMap(f"{where}: occupancy must be a 2-D numpy array")
        if occ.dtype != np.int8:
            raise InvalidMap(f"{where}: occupancy must be int8, got {occ.dtype}")
        if occ.size and (int(occ.min()) < -1 or int(occ.max()) > 100):
            raise InvalidMap(f"{where}: occupancy values must lie in -1..100")
        for name in ("resolution_m", "origin_x", "origin_y", "origin_yaw"):
            if not math.isfinite(float(getattr(self, name))):
                raise InvalidMap(f"{where}: {name} must be finite")
        if not self.resolution_m > 0:
            raise InvalidMap(f"{where}: resolution_m must be positive, got {self.resolution_m}")

    @property
    def height(self) -> int:
        return int(self.occupancy.shape[0])

    @property
    def width(self) -> int:
        return int(self.occupancy.shape[1])

    def occupied(self, threshold: int = 50) -> npt.NDArray[np.bool_]:
        """Cells whose occupancy is at least `threshold` (unknown cells are not occupied)."""
        return self.occupancy >= threshold

    def free(self, threshold: int = 50) -> npt.NDArray[np.bool_]:
        """Known cells below `threshold`."""
        return (self.occupancy >= 0) & (self.occupancy < threshold)

    def unknown(self) -> npt.NDArray[np.bool_]:
        return self.occupancy < 0

    def bounds(self) -> tuple[float, float, float, float]:
        """Axis-aligned map-frame box around the grid: xmin, ymin, xmax, ymax (m)."""
        w, h = self.width * self.resolution_m, self.height * self.resolution_m
        corners = np.array([[0.0, 0.0], [w, 0.0], [0.0, h], [w, h]])
        c, s = math.cos(self.origin_yaw), math.sin(self.origin_yaw)
        xs = self.origin_x + c * corners[:, 0] - s * corners[:, 1]
        ys = self.origin_y + s * corners[:, 0] + c * corners[:, 1]
        return float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())

    @overload
    def world_to_cell(self, xy: tuple[float, float]) -> tuple[int, int]: ...
    @overload
    def world_to_cell(self, xy: npt.ArrayLike) -> tuple[Any, Any]: ...
    def world_to_cell(self, xy: npt.ArrayLike) -> tuple[Any, Any]:
        """Cell indices (ix = column, iy = row from the bottom) holding map-frame point(s) `xy`.

        `xy` is (2,) -> two ints, or (N, 2) -> two int64 arrays. Indices may fall outside the
        grid; check them with `in_bounds`.
        """
        p = np.asarray(xy, dtype=np.float64)
        if p.shape[-1:] != (2,):
            raise ValueError(f"xy must have shape (2,) or (N, 2), got {p.shape}")
        dx, dy = p[..., 0] - self.origin_x, p[..., 1] - self.origin_y
        if self.origin_yaw != 0.0:
            c, s = math.cos(self.origin_yaw), math.sin(self.origin_yaw)
            dx, dy = c * dx + s * dy, -s * dx + c * dy
        ix = np.floor(dx / self.resolution_m).astype(np.int64)
        iy = np.floor(dy / self.resolution_m).astype(np.int64)
        if p.ndim == 1:
            return int(ix), int(iy)
        return ix, iy

    @overload
    def cell_center(self, ix: int, iy: int) -> tuple[float, float]: ...
    @overload
    def cell_center(self, ix: npt.ArrayLike, iy: npt.ArrayLike) -> tuple[Any, Any]: ...
    def cell_center(self, ix: npt.ArrayLike, iy: npt.ArrayLike) -> tuple[Any, Any]:
        """Map-frame centre (x, y) in m of cell(s) (ix, iy); scalars in -> floats out."""
        lx = (np.asarray(ix, dtype=np.float64) + 0.5) * self.resolution_m
        ly = (np.asarray(iy, dtype=np.float64) + 0.5) * self.resolution_m
        if self.origin_yaw != 0.0:
            c, s = math.cos(self.origin_yaw), math.sin(self.origin_yaw)
            lx, ly = c * lx - s * ly, s * lx + c * ly
        x, y = lx + self.origin_x, ly + self.origin_y
        if np.ndim(x) == 0:
            return float(x), float(y)
        return x, y

    def in_bounds(self, ix: npt.ArrayLike, iy: npt.ArrayLike) -> Any:
        """Whether cell index/indices lie inside the grid (bool or bool array)."""
        ixa, iya = np.asarray(ix), np.asarray(iy)
        inside = (ixa >= 0) & (ixa < self.width) & (iya >= 0) & (iya < self.height)
        return bool(inside) if inside.ndim == 0 else inside


def movingai_cell(grid: GridMap, x: int, y: int) -> tuple[int, int]:
    """GridMap cell of a Moving AI scenario point (x = column, y = row, row 0 = first file row)."""
    return int(x), grid.height - 1 - int(y)


# --------------------------------------------------------------------------------------------
# Loading


def load_map(path: PathLike, resolution_m: float | None = None) -> GridMap:
    """Load any supported map file; `resolution_m` sets (or overrides) the cell size in m.

    `.yaml`/`.yml`: ROS map_server; `.map`: Moving AI (default 1.0 m cells); images and `.npy`
    need `resolution_m`. Raises `InvalidMap` naming the file and the problem.
    """
    p = Path(path)
    if resolution_m is not None and not (math.isfinite(resolution_m) and resolution_m > 0):
        raise InvalidMap(f"{p}: resolution_m must be a positive number, got {resolution_m}")
    if not p.is_file():
        raise InvalidMap(f"{p}: no such map file")
    suffix = p.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return _load_ros_yaml(p, resolution_m)
    if suffix == ".map":
        return _load_movingai(p, 1.0 if resolution_m is None else resolution_m)
    if suffix in IMAGE_SUFFIXES or suffix == ".npy":
        if resolution_m is None:
            raise InvalidMap(f"{p}: a {suffix} map needs resolution_m (cell size in m)")
        if suffix == ".npy":
            return _load_npy(p, resolution_m)
        occ = image_to_occupancy(
            _read_image(p), DEFAULT_OCCUPIED_THRESH, DEFAULT_FREE_THRESH, False, "trinary"
        )
        return GridMap(occupancy=occ, resolution_m=float(resolution_m), source=str(p))
    raise InvalidMap(
        f"{p}: unknown map format {suffix!r} (expected .yaml, .map, .npy or an image "
        f"{sorted(IMAGE_SUFFIXES)})"
    )


def _read_image(p: Path) -> np.ndarray:
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InvalidMap(f"{p}: cannot read the image (missing, empty or not an image)")
    if img.ndim not in (2, 3) or img.size == 0:
        raise InvalidMap(f"{p}: image has an unsupported shape {img.shape}")
    return np.asarray(img)


def image_to_occupancy(
    img: np.ndarray,
    occupied_thresh: float,
    free_thresh: float,
    negate: bool,
    mode: MapMode,
) -> npt.NDArray[np.int8]:
    """map_server's pixel rule on an image (rows top first, OpenCV channel order).

    Returns occupancy int8 (H, W) with row 0 = the image's BOTTOM row.
    """
    full = float(np.iinfo(img.dtype).max) if np.issubdtype(img.dtype, np.integer) else 1.0
    chans = img.reshape(img.shape[0], img.shape[1], -1).astype(np.float64)
    n = chans.shape[2]
    has_alpha = n in (2, 4)
    colour = chans[:, :, : n - 1] if has_alpha else chans
    alpha = chans[:, :, n - 1] if has_alpha else None
    if mode == "trinary" and alpha is not None:
        # map_server averages the alpha channel in with the colours in trinary mode.
        shade = chans.mean(axis=2) / full
    else:
        shade = colour.mean(axis=2) / full
    p = shade if negate else 1.0 - shade
    occ = np.full(p.shape, -1, dtype=np.int8)
    if mode == "raw":
        value = np.rint(shade * 255.0)
        ok = (value >= 0) & (value <= 100)
        occ[ok] = value[ok].astype(np.int8)
    else:
        occ[p > occupied_thresh] = 100
        occ[p < free_thresh] = 0
        if mode == "scale":
            mid = (p >= free_thresh) & (p <= occupied_thresh)
            scaled = np.rint((p - free_thresh) / (occupied_thresh - free_thresh) * 100.0)
            occ[mid] = np.clip(scaled[mid], 0, 100).astype(np.int8)
            if alpha is not None:
                occ[alpha < full] = -1
    return np.ascontiguousarray(occ[::-1])


def _number(doc: Mapping[str, Any], key: str, where: Path, default: float | None = None) -> float:
    if key not in doc:
        if default is None:
            raise InvalidMap(f"{where}: missing field {key!r}")
        return default
    value = doc[key]
    if isinstance(value, bool):
        raise InvalidMap(f"{where}: field {key!r} must be a number, got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise InvalidMap(f"{where}: field {key!r} must be a number, got {value!r}") from None
    if not math.isfinite(out):
        raise InvalidMap(f"{where}: field {key!r} must be finite, got {value!r}")
    return out


def read_ros_yaml(path: PathLike) -> dict[str, Any]:
    """Parse and validate a map_server YAML file; returns normalised fields."""
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidMap(f"{p}: cannot read: {exc}") from None
    except yaml.YAMLError as exc:
        raise InvalidMap(f"{p}: not valid YAML: {exc}") from None
    if not isinstance(doc, dict):
        raise InvalidMap(f"{p}: expected a YAML mapping with image, resolution, origin, ...")
    image = doc.get("image")
    if not isinstance(image, str) or not image.strip():
        raise InvalidMap(f"{p}: field 'image' must name the map image")
    resolution = _number(doc, "resolution", p)
    if resolution <= 0:
        raise InvalidMap(f"{p}: field 'resolution' must be positive, got {resolution}")
    origin = doc.get("origin")
    if not isinstance(origin, list | tuple) or len(origin) != 3:
        raise InvalidMap(f"{p}: field 'origin' must be a list [x, y, yaw], got {origin!r}")
    origin_xyz = [_number({"origin": v}, "origin", p) for v in origin]
    occupied_thresh = _number(doc, "occupied_thresh", p, DEFAULT_OCCUPIED_THRESH)
    free_thresh = _number(doc, "free_thresh", p, DEFAULT_FREE_THRESH)
    if not 0.0 <= free_thresh <= occupied_thresh <= 1.0:
        raise InvalidMap(
            f"{p}: thresholds need 0 <= free_thresh ({free_thresh}) <= occupied_thresh "
            f"({occupied_thresh}) <= 1"
        )
    negate_raw = doc.get("negate", 0)
    if isinstance(negate_raw, bool) or negate_raw in (0, 1):
        negate = bool(negate_raw)
    else:
        raise InvalidMap(f"{p}: field 'negate' must be 0 or 1, got {negate_raw!r}")
    mode = doc.get("mode", "trinary")
    if mode not in _MODES:
        raise InvalidMap(f"{p}: unknown mode {mode!r} (expected one of {list(_MODES)})")
    image_path = Path(image)
    if not image_path.is_absolute():
        image_path = p.parent / image_path
    return {
        "image": image_path,
        "resolution": resolution,
        "origin": tuple(origin_xyz),
        "occupied_thresh": occupied_thresh,
        "free_thresh": free_thresh,
        "negate": negate,
        "mode": mode,
    }


def _load_ros_yaml(p: Path, resolution_m: float | None) -> GridMap:
    meta = read_ros_yaml(p)
    image_path: Path = meta["image"]
    if not image_path.is_file():
        raise InvalidMap(f"{p}: image {str(image_path)!r} does not exist")
    img = _read_image(image_path)
    occ = image_to_occupancy(
        img, meta["occupied_thresh"], meta["free_thresh"], meta["negate"], meta["mode"]
    )
    ox, oy, oyaw = meta["origin"]
    return GridMap(
        occupancy=occ,
        resolution_m=float(meta["resolution"] if resolution_m is None else resolution_m),
        origin_x=ox,
        origin_y=oy,
        origin_yaw=oyaw,
        source=str(p),
    )


def _load_movingai(p: Path, resolution_m: float) -> GridMap:
    try:
        text = p.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidMap(f"{p}: cannot read as an ASCII Moving AI map: {exc}") from None
    lines = text.replace("\r", "").split("\n")
    if len(lines) < 4:
        raise InvalidMap(f"{p}: bad header: expected type/height/width/map lines")
    header: dict[str, str] = {}
    for lineno, line in enumerate(lines[:4], start=1):
        parts = line.split()
        if parts == ["map"]:
            if lineno != 4:
                raise InvalidMap(f"{p}: bad header: 'map' on line {lineno}, expected line 4")
            continue
        if len(parts) != 2 or parts[0] not in ("type", "height", "width"):
            raise InvalidMap(f"{p}: bad header line {lineno}: {line!r}")
        header[parts[0]] = parts[1]
    if set(header) != {"type", "height", "width"} or lines[3].strip() != "map":
        raise InvalidMap(f"{p}: bad header: need 'type', 'height', 'width' then 'map'")
    try:
        height, width = int(header["height"]), int(header["width"])
    except ValueError:
        raise InvalidMap(f"{p}: bad header: height/width must be integers") from None
    if height <= 0 or width <= 0:
        raise InvalidMap(f"{p}: bad header: height and width must be positive")
    rows = lines[4:]
    while rows and rows[-1] == "":
        rows.pop()
    if len(rows) != height:
        raise InvalidMap(f"{p}: header says height {height} but the file has {len(rows)} rows")
    for i, row in enumerate(rows):
        if len(row) != width:
            raise InvalidMap(
                f"{p}: map row {i} (file line {i + 5}) has {len(row)} characters, "
                f"expected width {width}"
            )
    chars = np.frombuffer("".join(rows).encode("ascii"), dtype=np.uint8).reshape(height, width)
    blocked = np.isin(chars, np.frombuffer("".join(MOVINGAI_BLOCKED).encode(), np.uint8))
    passable = np.isin(chars, np.frombuffer("".join(MOVINGAI_PASSABLE).encode(), np.uint8))
    bad = ~(blocked | passable)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise InvalidMap(
            f"{p}: unknown terrain character {chr(chars[r, c])!r} at row {r}, column {c} "
            f"(expected one of {''.join(sorted(MOVINGAI_PASSABLE | MOVINGAI_BLOCKED))})"
        )
    occ = np.where(blocked, np.int8(100), np.int8(0)).astype(np.int8)[::-1]
    return GridMap(
        occupancy=np.ascontiguousarray(occ), resolution_m=float(resolution_m), source=str(p)
    )


def _load_npy(p: Path, resolution_m: float) -> GridMap:
    try:
        arr = np.load(p, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise InvalidMap(f"{p}: cannot read as a .npy array: {exc}") from None
    if arr.ndim != 2:
        raise InvalidMap(f"{p}: expected a 2-D array, got shape {arr.shape}")
    if arr.dtype == np.bool_:
        occ = np.where(arr, 100, 0).astype(np.int8)
    elif np.issubdtype(arr.dtype, np.integer):
        if arr.size and (int(arr.min()) < -1 or int(arr.max()) > 100):
            raise InvalidMap(f"{p}: integer occupancy must lie in -1..100")
        occ = arr.astype(np.int8)
    elif np.issubdtype(arr.dtype, np.floating):
        known = np.isfinite(arr)
        if known.any() and (float(arr[known].min()) < 0.0 or float(arr[known].max()) > 1.0):
            raise InvalidMap(f"{p}: float occupancy must be probabilities in 0..1 (NaN unknown)")
        occ = np.full(arr.shape, -1, dtype=np.int8)
        occ[known] = np.rint(arr[known] * 100.0).astype(np.int8)
    else:
        raise InvalidMap(f"{p}: unsupported array dtype {arr.dtype}")
    return GridMap(
        occupancy=np.ascontiguousarray(occ), resolution_m=float(resolution_m), source=str(p)
    )


# --------------------------------------------------------------------------------------------
# Saving and messages


def save_ros_map(
    grid: GridMap,
    yaml_path: PathLike,
    mode: Literal["trinary", "raw"] = "trinary",
    occupied_thresh: float = DEFAULT_OCCUPIED_THRESH,
    free_thresh: float = DEFAULT_FREE_THRESH,
) -> None:
    """Write `grid` as a map_server map: `yaml_path` plus a PGM image beside it.

    trinary (map_saver's output): occupied (>= occupied_thresh·100) -> 0, free
    (<= free_thresh·100) -> 254, anything else or unknown -> 205; raw: the value itself,
    unknown -> 255 (lossless).
    """
    yp = Path(yaml_path)
    image_name = yp.with_suffix(".pgm").name
    occ = grid.occupancy
    if mode == "trinary":
        img = np.full(occ.shape, 205, dtype=np.uint8)
        img[(occ >= 0) & (occ <= free_thresh * 100.0)] = 254
        img[occ >= occupied_thresh * 100.0] = 0
    elif mode == "raw":
        img = np.where(occ < 0, 255, occ).astype(np.uint8)
    else:
        raise ValueError(f"save_ros_map: mode must be 'trinary' or 'raw', got {mode!r}")
    yp.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(yp.parent / image_name), np.ascontiguousarray(img[::-1])):
        raise OSError(f"{yp.parent / image_name}: could not write the map image")
    doc = {
        "image": image_name,
        "mode": mode,
        "resolution": float(grid.resolution_m),
        "origin": [float(grid.origin_x), float(grid.origin_y), float(grid.origin_yaw)],
        "negate": 0,
        "occupied_thresh": float(occupied_thresh),
        "free_thresh": float(free_thresh),
    }
    yp.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")


def to_message(grid: GridMap, header: Header | None = None) -> OccupancyGrid:
    """The grid as an `OccupancyGrid` message (int8 data, row 0 at the bottom)."""
    return OccupancyGrid(
        header=header if header is not None else Header(),
        resolution_m=float(grid.resolution_m),
        origin=Pose2D(x=float(grid.origin_x), y=float(grid.origin_y), yaw=float(grid.origin_yaw)),
        data=Array.from_numpy(grid.occupancy, dtype="|i1"),
    )


def from_message(msg: OccupancyGrid) -> GridMap:
    """A `GridMap` from an `OccupancyGrid` message; raises `InvalidMap` on bad data."""
    try:
        occ = msg.data.to_numpy((None, None))
    except ArraySizeError as exc:
        raise InvalidMap(f"OccupancyGrid message: {exc}") from None
    if occ.dtype != np.int8:
        raise InvalidMap(f"OccupancyGrid message: data dtype must be int8, got {occ.dtype}")
    return GridMap(
        occupancy=np.array(occ),
        resolution_m=float(msg.resolution_m),
        origin_x=msg.origin.x,
        origin_y=msg.origin.y,
        origin_yaw=msg.origin.yaw,
        source="message",
    )
