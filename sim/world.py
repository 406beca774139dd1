"""Simulated worlds: obstacle geometry, world files, map-file worlds, distances and rasters.

A `World` is a flat list of static obstacles standing on the floor, all with vertical sides:
oriented boxes (walls and furniture become boxes) and upright cylinders (poles, round tables),
plus the robot's start pose and an optional default goal, and people walking routes
(`sim.people`, moving, so kept apart from the static obstacles). It is pure geometry (numpy,
no MuJoCo); `sim.core` turns it into a MuJoCo model.

World files live in `sim/worlds/<name>.toml` (`load_world("office")`) or anywhere
(`load_world("path/to/file.toml")`); a map file (`.yaml`, `.map`, `.png`, `.npy`, ...) loads
through the mapper's `load_map` and becomes boxes (`world_from_map`). A world file holds:

    name = "office"                       # optional, defaults to the file stem
    description = "..."
    bounds = [xmin, ymin, xmax, ymax]     # optional, m; default: around everything
    [robot]    x = 1.0  y = 1.0  yaw_deg = 0.0
    [goal]     x = 9.0  y = 5.0           # optional default goal
    [[wall]]     start = [x, y]  end = [x, y]  thickness = 0.15  height = 2.5  name = "..."
    [[box]]      center = [x, y]  size = [sx, sy]  yaw_deg = 0  height = 0.75  name = "..."
    [[cylinder]] center = [x, y]  radius = 0.3  height = 1.0  name = "..."
    [[poles]]    count = 1000  area = [xmin, ymin, xmax, ymax]  radius = [0.05, 0.1]
                 min_gap_m = 0.5  seed = 1  height = 2.0  keepout_m = 1.0
                 trail = [[x, y], ...]  trail_half_width_m = 0.55
    [[maze]]     origin = [x, y]  cells = [nx, ny]  cell_m = 2.0  thickness = 0.15
                 height = 2.0  seed = 1
    [[person]]   route = [[x, y], ...]  speed_mps = 1.0  mode = "back_and_forth" | "loop"
                 pause_s = 0.0  start_s = 0.0  radius = 0.25  height = 1.7  name = "..."
                 sees_robot = true

`poles` scatters thin upright cylinders at random (seeded, so every load gives the same forest)
with at least `min_gap_m` between neighbouring surfaces and none within `keepout_m` of the
start or the goal, nor within `trail_half_width_m` of the `trail` polyline (a forest path);
`maze` builds a perfect maze (one route between any two cells) of walls.

`extends = "office"` starts from another world (a shipped name, or a file beside this one):
its obstacles and people come first, this file's are added, and this file's `name`,
`description`, `bounds`, `[robot]` and `[goal]` replace the base's where given (a world with
people in the office is the office plus its `[[person]]` tables). Any error raises
`InvalidWorld` naming the file and the line (a base file's own errors name the base).
"""

from __future__ import annotations

import itertools
import math
import random
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import cv2
import msgspec
import numpy as np
import numpy.typing as npt

from services.mapper.maps import GridMap, InvalidMap, load_map
from sim.people import Person, RouteMode

WORLDS_DIR = Path(__file__).resolve().parent / "worlds"
MAP_SUFFIXES = (".yaml", ".yml", ".map", ".png", ".pgm", ".ppm", ".jpg", ".jpeg", ".bmp", ".npy")
MAP_OBSTACLE_HEIGHT_M = 2.0  # walls built from map cells

FloatArray = npt.NDArray[np.float64]


class InvalidWorld(ValueError):  # noqa: N818 (a typed failure named like InvalidMap)
    """A world file (or map) is malformed; the message names the file and the line."""


# ---------------------------------------------------------------------------------------------
# World file schema (msgspec validates types and ranges; errors carry a `$.path` we map to lines)

Pos = Annotated[float, msgspec.Meta(gt=0.0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]
XY = tuple[float, float]


class _Spec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    pass


class RobotSpec(_Spec, frozen=True, kw_only=True):
    x: float
    y: float
    yaw_deg: float = 0.0


class GoalSpec(_Spec, frozen=True, kw_only=True):
    x: float
    y: float


class WallSpec(_Spec, frozen=True, kw_only=True):
    start: XY
    end: XY
    thickness: Pos = 0.15
    height: Pos = 2.5
    name: str = ""


class BoxSpec(_Spec, frozen=True, kw_only=True):
    center: XY
    size: tuple[Pos, Pos]  # full extents along the box's own x and y, m
    yaw_deg: float = 0.0
    height: Pos = 1.0
    name: str = ""


class CylinderSpec(_Spec, frozen=True, kw_only=True):
    center: XY
    radius: Pos
    height: Pos = 1.5
    name: str = ""


class PolesSpec(_Spec, frozen=True, kw_only=True):
    count: Annotated[int, msgspec.Meta(ge=1, le=100_000)]
    area: tuple[float, float, float, float]
    radius: tuple[Pos, Pos] = (0.05, 0.1)
    min_gap_m: NonNeg = 0.5
    seed: int = 0
    height: Pos = 2.0
    keepout_m: NonNeg = 1.0
    trail: list[XY] = []  # polyline kept free of poles (a forest path)
    trail_half_width_m: NonNeg = 0.55  # least distance from the trail's centre line to a pole


class MazeSpec(_Spec, frozen=True, kw_only=True):
    origin: XY = (0.0, 0.0)
    cells: tuple[
        Annotated[int, msgspec.Meta(ge=1, le=200)], Annotated[int, msgspec.Meta(ge=1, le=200)]
    ]
    cell_m: Pos = 2.0
    thickness: Pos = 0.15
    height: Pos = 2.0
    seed: int = 0


class PersonSpec(_Spec, frozen=True, kw_only=True):
    route: list[XY]  # waypoints, two or more
    speed_mps: Annotated[float, msgspec.Meta(gt=0.0, le=3.0)] = 1.0
    mode: RouteMode = "back_and_forth"
    pause_s: NonNeg = 0.0
    start_s: NonNeg = 0.0
    radius: Pos = 0.25
    height: Pos = 1.7
    name: str = ""
    sees_robot: bool = True  # stops for the robot in their way; false: walks into it


class WorldFile(_Spec, frozen=True, kw_only=True):
    extends: str = ""  # the base world (merged into the document before this parse)
    name: str = ""
    description: str = ""
    bounds: tuple[float, float, float, float] | None = None
    robot: RobotSpec
    goal: GoalSpec | None = None
    wall: list[WallSpec] = []
    box: list[BoxSpec] = []
    cylinder: list[CylinderSpec] = []
    poles: list[PolesSpec] = []
    maze: list[MazeSpec] = []
    person: list[PersonSpec] = []


# ---------------------------------------------------------------------------------------------
# The world


@dataclass(frozen=True)
class World:
    """Static obstacles, a start pose and an optional default goal (all map frame, SI units).

    `boxes` is float64 (M, 6): centre x, centre y, half-size x, half-size y, yaw (rad), height;
    `cylinders` is float64 (K, 4): centre x, centre y, radius, height. Every obstacle stands on
    the floor (z = 0) with vertical sides, so its footprint is all a planar robot meets.
    """

    name: str
    boxes: FloatArray
    cylinders: FloatArray
    start: tuple[float, float, float]  # x (m), y (m), yaw (rad)
    goal: tuple[float, float] | None = None
    box_names: tuple[str, ...] = ()
    cylinder_names: tuple[str, ...] = ()
    description: str = ""
    source: str = ""
    declared_bounds: tuple[float, float, float, float] | None = None
    # People walking routes (`sim.people`): not obstacles of the map, so not in the
    # distances and rasters below, which are the static world's.
    people: tuple[Person, ...] = ()
    _cache: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.boxes.shape[1:] != (6,) or self.cylinders.shape[1:] != (4,):
            raise InvalidWorld(f"{self.source or self.name}: obstacle arrays have the wrong shape")
        if len(self.box_names) != len(self.boxes):
            object.__setattr__(self, "box_names", tuple(f"box{i}" for i in range(len(self.boxes))))
        if len(self.cylinder_names) != len(self.cylinders):
            object.__setattr__(
                self, "cylinder_names", tuple(f"cylinder{i}" for i in range(len(self.cylinders)))
            )

    @property
    def obstacle_count(self) -> int:
        return len(self.boxes) + len(self.cylinders)

    def bounds(self) -> tuple[float, float, float, float]:
        """xmin, ymin, xmax, ymax (m): the declared bounds, else a box around everything."""
        if self.declared_bounds is not None:
            return self.declared_bounds
        xs = [self.start[0]] + ([self.goal[0]] if self.goal else [])
        ys = [self.start[1]] + ([self.goal[1]] if self.goal else [])
        lo, hi = [min(xs), min(ys)], [max(xs), max(ys)]
        if len(self.boxes):
            b = self.boxes
            ext_x = np.abs(np.cos(b[:, 4])) * b[:, 2] + np.abs(np.sin(b[:, 4])) * b[:, 3]
            ext_y = np.abs(np.sin(b[:, 4])) * b[:, 2] + np.abs(np.cos(b[:, 4])) * b[:, 3]
            lo = [
                min(lo[0], float((b[:, 0] - ext_x).min())),
                min(lo[1], float((b[:, 1] - ext_y).min())),
            ]
            hi = [
                max(hi[0], float((b[:, 0] + ext_x).max())),
                max(hi[1], float((b[:, 1] + ext_y).max())),
            ]
        if len(self.cylinders):
            c = self.cylinders
            lo = [
                min(lo[0], float((c[:, 0] - c[:, 2]).min())),
                min(lo[1], float((c[:, 1] - c[:, 2]).min())),
            ]
            hi = [
                max(hi[0], float((c[:, 0] + c[:, 2]).max())),
                max(hi[1], float((c[:, 1] + c[:, 2]).max())),
            ]
        return lo[0], lo[1], hi[0], hi[1]

    def distance_to_obstacles(
        self, points: npt.ArrayLike, above_m: float | None = None
    ) -> FloatArray:
        """Exact planar distance (m) from each point (N, 2) to the nearest obstacle surface
        (of the obstacles taller than `above_m`, if given: what a body passes over does not
        count).

        Negative inside an obstacle (minus the depth to its nearest side); +inf in a world
        without obstacles.
        """
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"points must have shape (N, 2), got {p.shape}")
        boxes, cylinders = self._taller(above_m)
        out = np.full(len(p), np.inf)
        chunk = max(1, 2_000_000 // max(1, self.obstacle_count))  # bound the (N, M) temporaries
        for i in range(0, len(p), chunk):
            q = p[i : i + chunk]
            out[i : i + chunk] = np.minimum(
                _box_sdf(q, boxes).min(axis=1, initial=np.inf),
                _cylinder_sdf(q, cylinders).min(axis=1, initial=np.inf),
            )
        return out

    def _taller(self, above_m: float | None) -> tuple[FloatArray, FloatArray]:
        if above_m is None:
            return self.boxes, self.cylinders
        return self.boxes[self.boxes[:, 5] > above_m], self.cylinders[
            self.cylinders[:, 3] > above_m
        ]

    def nearest_obstacle(self, point: npt.ArrayLike, above_m: float | None = None) -> str:
        """Name of the obstacle whose surface is nearest to `point` (x, y) (of those taller
        than `above_m`, if given), "" if none."""
        q = np.asarray(point, dtype=np.float64).reshape(1, 2)
        keep_b = np.ones(len(self.boxes), bool) if above_m is None else self.boxes[:, 5] > above_m
        keep_c = (
            np.ones(len(self.cylinders), bool)
            if above_m is None
            else self.cylinders[:, 3] > above_m
        )
        db = (
            np.where(keep_b, _box_sdf(q, self.boxes)[0], np.inf) if len(self.boxes) else np.empty(0)
        )
        dc = (
            np.where(keep_c, _cylinder_sdf(q, self.cylinders)[0], np.inf)
            if len(self.cylinders)
            else np.empty(0)
        )
        if not (len(db) or len(dc)):
            return ""
        ib = int(np.argmin(db)) if len(db) else -1
        ic = int(np.argmin(dc)) if len(dc) else -1
        if ic < 0 or (ib >= 0 and db[ib] <= dc[ic]):
            return self.box_names[ib]
        return self.cylinder_names[ic]

    def distance_field(
        self,
        resolution_m: float,
        max_distance_m: float = 1.0,
        bounds: tuple[float, float, float, float] | None = None,
    ) -> tuple[FloatArray, tuple[float, float]]:
        """Signed distance (m) at each cell centre over `bounds`, capped at `max_distance_m`.

        Returns (field (H, W), row 0 at the bottom; origin (x, y) of cell (0, 0)'s corner).
        Each obstacle only touches the cells within `max_distance_m` of it, so a 1000-pole
        forest at 5 cm costs about as much as its pole count.
        """
        if not resolution_m > 0:
            raise ValueError(f"resolution_m must be positive, got {resolution_m}")
        xmin, ymin, xmax, ymax = bounds or self.bounds()
        W = max(1, math.ceil((xmax - xmin) / resolution_m - 1e-9))
        H = max(1, math.ceil((ymax - ymin) / resolution_m - 1e-9))
        field_m = np.full((H, W), float(max_distance_m))

        def window(
            cx: float, cy: float, ext_x: float, ext_y: float
        ) -> tuple[slice, slice, FloatArray]:
            i0 = max(0, math.floor((cx - ext_x - max_distance_m - xmin) / resolution_m))
            i1 = min(W, math.ceil((cx + ext_x + max_distance_m - xmin) / resolution_m) + 1)
            j0 = max(0, math.floor((cy - ext_y - max_distance_m - ymin) / resolution_m))
            j1 = min(H, math.ceil((cy + ext_y + max_distance_m - ymin) / resolution_m) + 1)
            xs = xmin + (np.arange(i0, i1) + 0.5) * resolution_m
            ys = ymin + (np.arange(j0, j1) + 0.5) * resolution_m
            X, Y = np.meshgrid(xs, ys)
            return slice(j0, j1), slice(i0, i1), np.stack([X.ravel(), Y.ravel()], axis=1)

        for b in self.boxes:
            ext = math.hypot(b[2], b[3])
            rows, cols, pts = window(b[0], b[1], ext, ext)
            if pts.size:
                d = _box_sdf(pts, b[None, :])[:, 0].reshape(rows.stop - rows.start, -1)
                np.minimum(field_m[rows, cols], d, out=field_m[rows, cols])
        for c in self.cylinders:
            rows, cols, pts = window(c[0], c[1], c[2], c[2])
            if pts.size:
                d = _cylinder_sdf(pts, c[None, :])[:, 0].reshape(rows.stop - rows.start, -1)
                np.minimum(field_m[rows, cols], d, out=field_m[rows, cols])
        return field_m, (xmin, ymin)

    def to_grid(
        self, resolution_m: float, bounds: tuple[float, float, float, float] | None = None
    ) -> GridMap:
        """Rasterised occupancy: a cell is occupied (100) when an obstacle covers its centre
        or comes within half a cell of it (so thin poles never fall between cell centres), else
        free (0)."""
        sdf, (ox, oy) = self.distance_field(resolution_m, resolution_m, bounds)
        occ = np.where(sdf < resolution_m / 2 - 1e-9, 100, 0).astype(np.int8)
        return GridMap(
            occupancy=occ,
            resolution_m=float(resolution_m),
            origin_x=ox,
            origin_y=oy,
            source=f"world {self.name}",
        )

    def reachable(
        self,
        start: tuple[float, float],
        goal: tuple[float, float],
        clearance_m: float,
        resolution_m: float = 0.05,
    ) -> bool:
        """Whether a path from `start` to `goal` keeps `clearance_m` from every obstacle
        (checked on a grid of cell centres at `resolution_m`, inside `bounds()`)."""
        # Only inside the world's bounds: a planner's map ends there too.
        sdf, (ox, oy) = self.distance_field(resolution_m, clearance_m + resolution_m)
        free = (sdf >= clearance_m).astype(np.uint8)
        _, labels = cv2.connectedComponents(free, connectivity=8)

        def cell(p: tuple[float, float]) -> tuple[int, int]:
            return int((p[1] - oy) / resolution_m), int((p[0] - ox) / resolution_m)

        (si, sj), (gi, gj) = cell(start), cell(goal)
        if not (
            0 <= si < labels.shape[0]
            and 0 <= sj < labels.shape[1]
            and 0 <= gi < labels.shape[0]
            and 0 <= gj < labels.shape[1]
        ):
            return False
        s, g = labels[si, sj], labels[gi, gj]
        return bool(s != 0 and s == g)


def _box_sdf(p: FloatArray, boxes: FloatArray) -> FloatArray:
    """Signed distance (N, M) from points (N, 2) to boxes (M, >=5: cx, cy, hx, hy, yaw)."""
    if len(boxes) == 0:
        return np.full((len(p), 0), np.inf)
    dx = p[:, None, 0] - boxes[None, :, 0]
    dy = p[:, None, 1] - boxes[None, :, 1]
    c, s = np.cos(boxes[:, 4]), np.sin(boxes[:, 4])
    qx = np.abs(c * dx + s * dy) - boxes[:, 2]
    qy = np.abs(-s * dx + c * dy) - boxes[:, 3]
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    inside = np.minimum(np.maximum(qx, qy), 0.0)
    return outside + inside


def _cylinder_sdf(p: FloatArray, cyl: FloatArray) -> FloatArray:
    """Signed distance (N, K) from points (N, 2) to upright cylinders (K, >=3: cx, cy, r)."""
    if len(cyl) == 0:
        return np.full((len(p), 0), np.inf)
    return np.hypot(p[:, None, 0] - cyl[None, :, 0], p[:, None, 1] - cyl[None, :, 1]) - cyl[:, 2]


# ---------------------------------------------------------------------------------------------
# Loading world files


def world_path(name_or_path: str | Path) -> Path:
    """The file behind a world name (`sim/worlds/<name>.toml`) or a path."""
    p = Path(name_or_path)
    if p.suffix == "" and not p.exists():
        p = WORLDS_DIR / f"{name_or_path}.toml"
    return p


def available_worlds() -> list[str]:
    """Names of the worlds shipped in `sim/worlds/`."""
    return sorted(p.stem for p in WORLDS_DIR.glob("*.toml"))


def load_world(
    name_or_path: str | Path,
    resolution_m: float | None = None,
    start: Sequence[float] | None = None,
) -> World:
    """Load a shipped world by name, a world file (.toml), or a map file (through `load_map`).

    `resolution_m` is passed to `load_map` (images and .npy need it); `start` (x, y[, yaw])
    overrides a map world's start pose (default: the free cell farthest from obstacles).
    """
    p = world_path(name_or_path)
    if not p.is_file():
        names = ", ".join(available_worlds())
        raise InvalidWorld(f"{p}: no such world file (shipped worlds: {names})")
    if p.suffix.lower() in MAP_SUFFIXES:
        try:
            grid = load_map(p, resolution_m)
        except InvalidMap as exc:
            raise InvalidWorld(str(exc)) from None
        return world_from_map(grid, start=start, name=p.stem)
    if p.suffix.lower() != ".toml":
        raise InvalidWorld(
            f"{p}: a world is a .toml file or a map file ({', '.join(MAP_SUFFIXES)})"
        )
    return parse_world(p.read_text(encoding="utf-8"), str(p), default_name=p.stem)


# The lists a world file adds to its base's; every other key replaces the base's.
_ADDED = ("wall", "box", "cylinder", "poles", "maze", "person")


def _extend(doc: dict[str, Any], source: str, seen: tuple[str, ...] = ()) -> dict[str, Any]:
    """`doc` merged onto its base (`extends`), resolved beside `source` or among the shipped
    worlds; bases may extend further bases, never in a cycle."""
    name = doc["extends"]
    beside = Path(source).parent / f"{name}.toml" if source != "<string>" else None
    path = beside if beside is not None and beside.is_file() else world_path(name)
    if not path.is_file():
        raise InvalidWorld(
            f"{source}:{_line_of_key(source, 'extends')}: no world {name!r} to extend"
        )
    if str(path) in seen:
        raise InvalidWorld(f"{source}: worlds extend each other in a cycle: {' -> '.join(seen)}")
    text = path.read_text(encoding="utf-8")
    try:
        base = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidWorld(f"{path}: TOML syntax error: {exc}") from None
    if isinstance(base.get("extends"), str):
        base = _extend(base, str(path), (*seen, str(path)))
    merged = {k: v for k, v in base.items() if k not in ("name", "description")}
    for k, v in doc.items():
        if k == "extends":
            continue
        merged[k] = [*base.get(k, []), *v] if k in _ADDED and isinstance(v, list) else v
    return merged


def _line_of_key(source: str, key: str) -> str:
    """The line of `key = ...` in file `source` ("?" when it cannot be read)."""
    try:
        lines = Path(source).read_text(encoding="utf-8").splitlines()
    except OSError:
        return "?"
    return next((str(i + 1) for i, t in enumerate(lines) if t.startswith(key)), "?")


def parse_world(text: str, source: str = "<string>", default_name: str = "world") -> World:
    """Parse world-file text; errors raise `InvalidWorld` as `<source>:<line>: <problem>`."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"\(at line (\d+), column (\d+)\)", str(exc))
        line = m.group(1) if m else "?"
        raise InvalidWorld(f"{source}:{line}: TOML syntax error: {exc}") from None
    if isinstance(doc.get("extends"), str):
        doc = _extend(doc, source)
    try:
        spec = msgspec.convert(doc, WorldFile, strict=False)
    except msgspec.ValidationError as exc:
        msg = str(exc)
        raise InvalidWorld(f"{source}:{_line_of(text, msg)}: {msg}") from None

    def fail(path: str, problem: str) -> InvalidWorld:
        return InvalidWorld(
            f"{source}:{_line_of(text, '- at `' + path + '`')}: {problem} - at `{path}`"
        )

    boxes: list[list[float]] = []
    box_names: list[str] = []
    cylinders: list[list[float]] = []
    cyl_names: list[str] = []
    for i, w in enumerate(spec.wall):
        (x0, y0), (x1, y1) = w.start, w.end
        length = math.hypot(x1 - x0, y1 - y0)
        if length <= 0:
            raise fail(f"$.wall[{i}]", "wall start and end coincide")
        # Extend by half the thickness at both ends so walls meeting at a corner close it.
        boxes.append(
            [
                (x0 + x1) / 2,
                (y0 + y1) / 2,
                length / 2 + w.thickness / 2,
                w.thickness / 2,
                math.atan2(y1 - y0, x1 - x0),
                w.height,
            ]
        )
        box_names.append(w.name or f"wall{i}")
    for i, b in enumerate(spec.box):
        boxes.append(
            [
                b.center[0],
                b.center[1],
                b.size[0] / 2,
                b.size[1] / 2,
                math.radians(b.yaw_deg),
                b.height,
            ]
        )
        box_names.append(b.name or f"box{i}")
    for i, c in enumerate(spec.cylinder):
        cylinders.append([c.center[0], c.center[1], c.radius, c.height])
        cyl_names.append(c.name or f"cylinder{i}")
    start = (spec.robot.x, spec.robot.y, math.radians(spec.robot.yaw_deg))
    goal = (spec.goal.x, spec.goal.y) if spec.goal else None
    for i, mz in enumerate(spec.maze):
        for j, seg in enumerate(_maze_walls(mz)):
            boxes.append(seg)
            box_names.append(f"maze{i}_wall{j}")
    keep = [(start[0], start[1])] + ([goal] if goal else [])
    for i, ps in enumerate(spec.poles):
        xmin, ymin, xmax, ymax = ps.area
        if not (xmax > xmin and ymax > ymin):
            raise fail(f"$.poles[{i}].area", "area must be [xmin, ymin, xmax, ymax] with max > min")
        if ps.radius[1] < ps.radius[0]:
            raise fail(f"$.poles[{i}].radius", "radius must be [min, max] with max >= min")
        try:
            poles = _scatter_poles(ps, keep)
        except ValueError as exc:
            raise fail(f"$.poles[{i}]", str(exc)) from None
        for j, (x, y, r) in enumerate(poles):
            cylinders.append([x, y, r, ps.height])
            cyl_names.append(f"pole{i}_{j}" if len(spec.poles) > 1 else f"pole{j}")
    people: list[Person] = []
    for i, pe in enumerate(spec.person):
        try:
            people.append(
                Person(
                    pe.name or f"person{i}",
                    tuple(pe.route),
                    pe.speed_mps,
                    pe.mode,
                    pe.pause_s,
                    pe.start_s,
                    pe.radius,
                    pe.height,
                    pe.sees_robot,
                )
            )
        except ValueError as exc:
            raise fail(f"$.person[{i}]", str(exc)) from None
    names = {*box_names, *cyl_names}
    for i, person in enumerate(people):
        if person.name in names or [q.name for q in people].count(person.name) > 1:
            raise fail(f"$.person[{i}].name", f"name {person.name!r} is taken")
    if spec.bounds is not None:
        bx0, by0, bx1, by1 = spec.bounds
        if not (bx1 > bx0 and by1 > by0):
            raise fail("$.bounds", "bounds must be [xmin, ymin, xmax, ymax] with max > min")
    world = World(
        name=spec.name or default_name,
        boxes=np.array(boxes, dtype=np.float64).reshape(-1, 6),
        cylinders=np.array(cylinders, dtype=np.float64).reshape(-1, 4),
        start=start,
        goal=goal,
        box_names=tuple(box_names),
        cylinder_names=tuple(cyl_names),
        description=spec.description,
        source=source,
        declared_bounds=spec.bounds,
        people=tuple(people),
    )
    if world.distance_to_obstacles(np.array([start[:2]]))[0] < 0.0:
        raise fail("$.robot", f"the robot starts inside an obstacle at ({start[0]}, {start[1]})")
    if goal is not None and world.distance_to_obstacles(np.array([goal]))[0] < 0.0:
        raise fail("$.goal", f"the goal lies inside an obstacle at ({goal[0]}, {goal[1]})")
    for i, person in enumerate(people):
        # People walk around the furniture, not through it: every 5 cm of the route keeps
        # their body clear of the static obstacles.
        for p0, p1 in person.legs:
            n = max(2, math.ceil(math.dist(p0, p1) / 0.05) + 1)
            pts = np.linspace(p0, p1, n)
            d = world.distance_to_obstacles(pts)
            k = int(np.argmin(d))
            if d[k] < person.radius_m:
                raise fail(
                    f"$.person[{i}].route",
                    f"{person.name} would walk into {world.nearest_obstacle(pts[k])} at "
                    f"({pts[k][0]:.2f}, {pts[k][1]:.2f})",
                )
    return world


def _line_of(text: str, error: str) -> int | str:
    """Best-effort line number for a msgspec error path like `$.wall[3].thickness`."""
    m = re.search(r"- at `\$((?:\.[A-Za-z_]\w*|\[\d+\])*)`", error)
    lines = text.splitlines()
    if not m:
        return 1
    parts = re.findall(r"\.([A-Za-z_]\w*)|\[(\d+)\]", m.group(1))
    unknown = re.search(r"unknown field `([^`]+)`", error)
    keys = [(name, int(idx) if idx else None) for name, idx in parts]
    # Merge "name" followed by "[i]" into one step.
    steps: list[tuple[str, int | None]] = []
    for name, idx in keys:
        if name:
            steps.append((name, None))
        elif steps and steps[-1][1] is None and idx is not None:
            steps[-1] = (steps[-1][0], idx)
    lo, hi = 0, len(lines)  # current search window
    found = 1
    table = ""
    for name, idx in steps:
        table = f"{table}.{name}" if table else name
        header = re.compile(
            r"^\s*\[\[\s*" + re.escape(table) + r"\s*\]\]"
            if idx is not None
            else r"^\s*\[\s*" + re.escape(table) + r"\s*\]"
        )
        hits = [k for k in range(lo, hi) if header.match(lines[k])]
        if idx is not None and idx < len(hits):
            lo = hits[idx]
            nxt = [k for k in range(lo + 1, hi) if re.match(r"^\s*\[", lines[k])]
            hi = nxt[0] if nxt else hi
            found = lo + 1
            continue
        if idx is None and hits:
            lo = hits[0]
            nxt = [k for k in range(lo + 1, len(lines)) if re.match(r"^\s*\[", lines[k])]
            hi = nxt[0] if nxt else len(lines)
            found = lo + 1
            continue
        key = re.compile(r"^\s*" + re.escape(name) + r"\s*=")
        hits = [k for k in range(lo, hi) if key.match(lines[k])]
        if hits:
            return hits[0] + 1
        return found
    if unknown:
        key = re.compile(r"^\s*" + re.escape(unknown.group(1)) + r"\s*=")
        hits = [k for k in range(lo, hi) if key.match(lines[k])]
        if hits:
            return hits[0] + 1
    return found


def _scatter_poles(
    spec: PolesSpec, keepout: list[tuple[float, float]]
) -> list[tuple[float, float, float]]:
    """Random sequential placement with a minimum surface gap (seeded, deterministic)."""
    rng = np.random.default_rng(spec.seed)
    xmin, ymin, xmax, ymax = spec.area
    rmax = spec.radius[1]
    cell = 2 * rmax + spec.min_gap_m  # neighbours that could violate the gap lie in 3x3 cells
    buckets: dict[tuple[int, int], list[tuple[float, float, float]]] = {}
    poles: list[tuple[float, float, float]] = []
    trail = list(spec.trail)
    tries = 0
    max_tries = 200 * spec.count
    misses = 0  # consecutive rejections: many in a row means the area is full
    while len(poles) < spec.count:
        tries += 1
        misses += 1
        if tries > max_tries or misses > 20_000:
            raise ValueError(
                f"could only place {len(poles)} of {spec.count} poles with min_gap_m="
                f"{spec.min_gap_m} in the area; lower count or min_gap_m"
            )
        x, y = float(rng.uniform(xmin, xmax)), float(rng.uniform(ymin, ymax))
        r = float(rng.uniform(spec.radius[0], spec.radius[1]))
        if any(math.hypot(x - kx, y - ky) < spec.keepout_m + r for kx, ky in keepout):
            continue
        if trail and _polyline_distance(x, y, trail) < spec.trail_half_width_m + r:
            continue
        ci, cj = int((x - xmin) // cell), int((y - ymin) // cell)
        ok = True
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                for ox, oy, orad in buckets.get((ci + di, cj + dj), ()):
                    if math.hypot(x - ox, y - oy) < r + orad + spec.min_gap_m:
                        ok = False
                        break
                if not ok:
                    break
            if not ok:
                break
        if ok:
            misses = 0
            poles.append((x, y, r))
            buckets.setdefault((ci, cj), []).append((x, y, r))
    return poles


def _polyline_distance(x: float, y: float, pts: list[tuple[float, float]]) -> float:
    """Distance (m) from (x, y) to a polyline (a single point if it has one vertex)."""
    if len(pts) == 1:
        return math.hypot(x - pts[0][0], y - pts[0][1])
    best = math.inf
    for (ax, ay), (bx, by) in itertools.pairwise(pts):
        dx, dy = bx - ax, by - ay
        L2 = dx * dx + dy * dy
        t = 0.0 if L2 == 0 else min(1.0, max(0.0, ((x - ax) * dx + (y - ay) * dy) / L2))
        best = min(best, math.hypot(x - ax - t * dx, y - ay - t * dy))
    return best


def _maze_walls(spec: MazeSpec) -> list[list[float]]:
    """Walls (box rows: cx, cy, hx, hy, yaw, height) of a perfect maze by randomised DFS."""
    nx, ny = spec.cells
    rng = random.Random(spec.seed)
    # open_e[i][j]: passage between cell (i, j) and (i+1, j); open_n: between (i, j) and (i, j+1).
    open_e = [[False] * ny for _ in range(nx)]
    open_n = [[False] * ny for _ in range(nx)]
    seen = [[False] * ny for _ in range(nx)]
    stack = [(0, 0)]
    seen[0][0] = True
    while stack:
        i, j = stack[-1]
        nbrs = [
            (i + di, j + dj)
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
            if 0 <= i + di < nx and 0 <= j + dj < ny and not seen[i + di][j + dj]
        ]
        if not nbrs:
            stack.pop()
            continue
        a, b = rng.choice(nbrs)
        if a != i:
            open_e[min(a, i)][j] = True
        else:
            open_n[i][min(b, j)] = True
        seen[a][b] = True
        stack.append((a, b))
    ox, oy, c, t, h = spec.origin[0], spec.origin[1], spec.cell_m, spec.thickness, spec.height
    walls: list[list[float]] = []

    def add(x0: float, y0: float, x1: float, y1: float) -> None:
        horizontal = y0 == y1
        length = abs(x1 - x0) if horizontal else abs(y1 - y0)
        hx, hy = (length / 2 + t / 2, t / 2) if horizontal else (t / 2, length / 2 + t / 2)
        walls.append([(x0 + x1) / 2, (y0 + y1) / 2, hx, hy, 0.0, h])

    # Horizontal lines y = oy + k*c, k = 0..ny: a wall under cell (i, k) unless open.
    for k in range(ny + 1):
        run_start: int | None = None
        for i in range(nx + 1):
            closed = i < nx and (k in (0, ny) or not open_n[i][k - 1])
            if closed and run_start is None:
                run_start = i
            if not closed and run_start is not None:
                add(ox + run_start * c, oy + k * c, ox + i * c, oy + k * c)
                run_start = None
    for k in range(nx + 1):
        run_start = None
        for j in range(ny + 1):
            closed = j < ny and (k in (0, nx) or not open_e[k - 1][j])
            if closed and run_start is None:
                run_start = j
            if not closed and run_start is not None:
                add(ox + k * c, oy + run_start * c, ox + k * c, oy + j * c)
                run_start = None
    return walls


# ---------------------------------------------------------------------------------------------
# Map-file worlds


def occupied_boxes(occupied: npt.NDArray[np.bool_]) -> npt.NDArray[np.int64]:
    """Cover the True cells exactly with few axis-aligned rectangles.

    Returns int64 (R, 4): column, row, width, height in cells. Runs of occupied cells in each
    row are merged with identical runs in the rows above, so walls become one box each.
    """
    occ = np.asarray(occupied, dtype=bool)
    H, W = occ.shape
    done: list[tuple[int, int, int, int]] = []
    active: dict[tuple[int, int], int] = {}  # (col0, col1) -> first row of the open rectangle
    padded = np.zeros((H, W + 2), dtype=np.int8)
    padded[:, 1:-1] = occ
    edges = np.diff(padded, axis=1)
    for row in range(H + 1):
        runs: set[tuple[int, int]] = set()
        if row < H:
            starts = np.flatnonzero(edges[row] == 1)
            ends = np.flatnonzero(edges[row] == -1)
            runs = {(int(s), int(e)) for s, e in zip(starts, ends, strict=True)}
        for run in list(active):
            if run not in runs:
                r0 = active.pop(run)
                done.append((run[0], r0, run[1] - run[0], row - r0))
        for run in runs:
            active.setdefault(run, row)
    return np.array(done, dtype=np.int64).reshape(-1, 4)


def world_from_map(grid: GridMap, start: Sequence[float] | None = None, name: str = "map") -> World:
    """A world whose obstacles are exactly the grid's occupied cells (merged into boxes, along
    rows or along columns, whichever gives fewer).

    Unknown cells are left free. The start pose is `start` (x, y[, yaw]) or the centre of the
    free cell farthest from any occupied one.
    """
    occ = grid.occupied()
    rects = occupied_boxes(occ)
    by_columns = occupied_boxes(occ.T)[:, [1, 0, 3, 2]]  # merged along columns instead
    if len(by_columns) < len(rects):
        rects = by_columns
    res = grid.resolution_m
    c, s = math.cos(grid.origin_yaw), math.sin(grid.origin_yaw)
    lx = (rects[:, 0] + rects[:, 2] / 2) * res
    ly = (rects[:, 1] + rects[:, 3] / 2) * res
    boxes = np.column_stack(
        [
            grid.origin_x + c * lx - s * ly,
            grid.origin_y + s * lx + c * ly,
            rects[:, 2] * res / 2,
            rects[:, 3] * res / 2,
            np.full(len(rects), grid.origin_yaw),
            np.full(len(rects), MAP_OBSTACLE_HEIGHT_M),
        ]
    ).reshape(-1, 6)
    if start is None:
        free = (~occ).astype(np.uint8)
        if not free.any():
            raise InvalidWorld(f"{grid.source or name}: the map has no free cell to start in")
        padded = np.pad(free, 1)  # the map's edge counts as an obstacle
        dist = cv2.distanceTransform(padded, cv2.DIST_L2, 5)[1:-1, 1:-1]
        iy, ix = np.unravel_index(int(np.argmax(dist)), dist.shape)
        sx, sy = grid.cell_center(int(ix), int(iy))
        start3 = (float(sx), float(sy), 0.0)
    else:
        st = [float(v) for v in start]
        start3 = (st[0], st[1], st[2] if len(st) > 2 else 0.0)
    return World(
        name=name,
        boxes=boxes,
        cylinders=np.zeros((0, 4)),
        start=start3,
        goal=None,
        box_names=tuple(f"map{i}" for i in range(len(boxes))),
        description=f"occupied cells of {grid.source or name}",
        source=grid.source,
        declared_bounds=grid.bounds(),
    )


def sole_outline(x: float, y: float, yaw: float, length_m: float, width_m: float) -> FloatArray:
    """Eight points (8, 2), m, round a sole's rectangle centred at (x, y) with its length along
    `yaw`: corners at the even indices, edge midpoints between them. A sole's clearance to
    obstacles is measured on them; the corners alone (`[::2]`) draw its outline."""
    hl, hw = length_m / 2, width_m / 2
    uv = np.array(
        [(hl, hw), (hl, 0), (hl, -hw), (0, -hw), (-hl, -hw), (-hl, 0), (-hl, hw), (0, hw)]
    )
    c, s = math.cos(yaw), math.sin(yaw)
    return np.column_stack((x + c * uv[:, 0] - s * uv[:, 1], y + s * uv[:, 0] + c * uv[:, 1]))
