"""The simulator's pure core: a Digit-sized walker in MuJoCo with lidars, no Zenoh, no I/O.

`Simulator(world, config)` builds a MuJoCo model from a `World` with the model-editing API
(`mujoco.MjSpec`): a 1.6 m, 48 kg collision cylinder of 0.25 m radius on planar x/y slides and
a yaw hinge, driven by velocity servos. What it models, and what it does not:

- Commands are body-frame velocities (vx, vy, wz), like Digit's `action-move`, clamped to the
  configured limits. The setpoint is ramped at bounded accelerations (a walker cannot change
  speed or turn instantly), and the servos push with bounded force, so walls stop the body:
  contact is resolved by MuJoCo, never by teleporting.
- A lateral gait sway (default 3 cm at 1.5 Hz) is added to the body-frame lateral velocity while
  walking, so trajectories wobble as a real biped's do. Legs and footsteps are not modelled.
- A watchdog (default 0.5 s of simulated time) zeroes the command when none arrives.
- 2D lidar and 3D lidar (16 channels over ±15°, hitting the floor too) cast rays with batched
  `mj_multiRay` calls, with Gaussian range noise from a seeded generator, so runs repeat
  bit for bit. In cluttered worlds rays are cast in two culled stages (see `RayCaster`),
  which gives the same ranges as one full-range call at a fraction of the cost.

Time (`time_ns`) is `start_time_s` plus an integer count of physics steps, so periods never
drift.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, NamedTuple

import msgspec
import mujoco
import numpy as np
import numpy.typing as npt

from sim.world import World

NS_PER_S = 1_000_000_000
FloatArray = npt.NDArray[np.float64]
Pos = Annotated[float, msgspec.Meta(gt=0.0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]

GROUP_OBSTACLE = 0  # static obstacles
GROUP_FLOOR = 1
GROUP_ROBOT = 2


class SimConfigError(ValueError):
    """Simulator settings that cannot work together (e.g. a period not a multiple of the step)."""


class SimConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Robot, sensor and integration settings of the core simulator (SI units)."""

    timestep_s: Pos = 0.01  # physics step (implicit velocity servos and contacts are stable here)
    control_period_s: Pos = 0.05  # one lockstep period (the controller runs at 20 Hz)
    seed: int = 0  # sensor noise generator
    start_time_s: NonNeg = 0.0  # simulated time at the start, a whole number of control periods
    # Body (Digit-sized)
    mass_kg: Pos = 48.0
    radius_m: Pos = 0.25  # collision cylinder
    height_m: Pos = 1.6
    friction: NonNeg = 0.05  # sliding friction against obstacles (a walker slides along walls)
    # Command limits, body frame
    vx_min: float = -0.5  # m/s
    vx_max: float = 1.0  # m/s
    vy_max: NonNeg = 0.3  # m/s, either side
    wz_max: NonNeg = 0.8  # rad/s, either way
    # Setpoint acceleration limits (how fast the walker changes gait speed)
    accel_lin_mps2: Pos = 1.0
    accel_yaw_radps2: Pos = 2.0
    # Velocity servos: tracking time constant and the largest acceleration their force allows
    servo_time_constant_s: Pos = 0.05
    servo_max_accel_mps2: Pos = 4.0
    # Gait sway: lateral oscillation while walking (0 amplitude disables it)
    sway_amplitude_m: NonNeg = 0.03
    sway_frequency_hz: Pos = 1.5
    watchdog_s: Pos = 0.5  # simulated seconds without a command -> stop
    # 2D lidar
    lidar_height_m: Pos = 0.5  # scan plane above the floor (sees desks and chairs)
    lidar_beams: Annotated[int, msgspec.Meta(ge=1, le=100_000)] = 360
    lidar_range_min_m: NonNeg = 0.1
    lidar_range_max_m: Pos = 20.0
    lidar_noise_m: NonNeg = 0.01  # Gaussian range noise, standard deviation
    # 3D lidar (a VLP-16 on Digit's head)
    cloud_height_m: Pos = 1.45
    cloud_channels: Annotated[int, msgspec.Meta(ge=1, le=256)] = 16
    cloud_fov_deg: NonNeg = 30.0  # vertical, centred on the horizon (±15°)
    cloud_azimuth_step_deg: Pos = 1.0
    cloud_range_max_m: Pos = 20.0
    cloud_noise_m: NonNeg = 0.01


class Pose(NamedTuple):
    """Planar pose (map frame) and velocity (body frame)."""

    x: float  # m
    y: float  # m
    yaw: float  # rad, in (-pi, pi]
    vx: float  # m/s forward
    vy: float  # m/s left
    wz: float  # rad/s


@dataclass(frozen=True)
class Contact:
    """The robot touching an obstacle."""

    x: float  # m, contact point, map frame
    y: float
    other: str  # obstacle geom name
    depth_m: float  # penetration (positive = overlap)


def _unique(names: list[str]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for n in names:
        k = seen.get(n, 0)
        seen[n] = k + 1
        out.append(n if k == 0 else f"{n}_{k}")
    return out


def build_spec(world: World, config: SimConfig) -> mujoco.MjSpec:
    """The MuJoCo model of `world` with the robot at the origin (its pose lives in qpos)."""
    c = config
    kv_lin = c.mass_kg / c.servo_time_constant_s
    inertia_z = 0.5 * c.mass_kg * c.radius_m**2
    kv_yaw = inertia_z / (c.servo_time_constant_s / 2.5)  # stiffer: rubbing a wall must not spin it
    f_lin = c.mass_kg * c.servo_max_accel_mps2
    f_yaw = inertia_z * 16.0  # 16 rad/s² of authority; the setpoint ramp is the real limit
    half_h = c.height_m / 2
    # The floor is a thin box rather than an infinite plane: mj_multiRay drops geoms whose
    # bounding sphere lies beyond its cutoff, and a plane's bounding radius is 0.
    xmin, ymin, xmax, ymax = world.bounds()
    sx, sy = world.start[0], world.start[1]
    xmin, ymin, xmax, ymax = min(xmin, sx), min(ymin, sy), max(xmax, sx), max(ymax, sy)
    margin = max(c.lidar_range_max_m, c.cloud_range_max_m) + 10.0
    fx, fy = (xmax - xmin) / 2 + margin, (ymax - ymin) / 2 + margin
    fcx, fcy = (xmin + xmax) / 2, (ymin + ymax) / 2
    xml = f"""
<mujoco model="footpath_{world.name}">
  <option timestep="{c.timestep_s}" integrator="implicitfast"/>
  <worldbody>
    <geom name="floor" type="box" size="{fx} {fy} 0.05" pos="{fcx} {fcy} -0.05"
          group="{GROUP_FLOOR}" contype="0" conaffinity="0"/>
    <body name="robot" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <geom name="robot" type="cylinder" size="{c.radius_m} {half_h}" pos="0 0 {half_h}"
            mass="{c.mass_kg}" group="{GROUP_ROBOT}" friction="{c.friction} 0.005 0.0001"/>
      <site name="lidar" pos="0 0 {c.lidar_height_m}"/>
      <site name="cloud" pos="0 0 {c.cloud_height_m}"/>
    </body>
  </worldbody>
  <actuator>
    <velocity name="vx" joint="x" kv="{kv_lin}" forcelimited="true" forcerange="{-f_lin} {f_lin}"/>
    <velocity name="vy" joint="y" kv="{kv_lin}" forcelimited="true" forcerange="{-f_lin} {f_lin}"/>
    <velocity name="wz" joint="yaw" kv="{kv_yaw}" forcelimited="true"
              forcerange="{-f_yaw} {f_yaw}"/>
  </actuator>
</mujoco>"""
    spec = mujoco.MjSpec.from_string(xml)
    wb = spec.worldbody
    for name, b in zip(_unique(list(world.box_names)), world.boxes, strict=True):
        wb.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[b[2], b[3], b[5] / 2],
            pos=[b[0], b[1], b[5] / 2],
            quat=[math.cos(b[4] / 2), 0.0, 0.0, math.sin(b[4] / 2)],
            group=GROUP_OBSTACLE,
            friction=[c.friction, 0.005, 0.0001],
        )
    for name, cy in zip(_unique(list(world.cylinder_names)), world.cylinders, strict=True):
        wb.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[cy[2], cy[3] / 2, 0.0],
            pos=[cy[0], cy[1], cy[3] / 2],
            group=GROUP_OBSTACLE,
            friction=[c.friction, 0.005, 0.0001],
        )
    return spec


@dataclass(frozen=True)
class _Tile:
    """A model to cast in: its obstacles' geom ids there, and their indices in `RayCaster`'s
    obstacle arrays; `ids` maps its geom ids to the full model's."""

    model: mujoco.MjModel
    data: mujoco.MjData
    ids: npt.NDArray[np.int32]  # full-model geom id of each geom of this model
    obst_geoms: npt.NDArray[np.int64]  # this model's geom ids of the obstacles
    obst_idx: npt.NDArray[np.int64]  # their rows in RayCaster._obst
    exclude_body: int


class _NearField:
    """Small MuJoCo models holding only the static obstacles near one square tile of the world.

    A ray cast's cost grows with the number of geoms in the model (`mj_multiRay` visits every
    geom for every ray, if only to skip it), so casts with a cutoff go to the model of the tile
    the sensor is in: it holds every obstacle whose footprint comes within `reach_m` of the
    tile, hence every surface a ray from inside the tile can meet within `reach_m`. Tiles are
    compiled on first use and kept (a few ms each).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        obst: npt.NDArray[np.int64],
        footprint: FloatArray,
        reach_m: float,
        tile_m: float,
        floor: int | None,
    ) -> None:
        self.model, self.data = model, data
        self.obst, self.footprint = obst, footprint
        self.reach_m, self.tile_m = reach_m, tile_m
        self.floor = floor
        self.tiles: dict[tuple[int, int], _Tile] = {}

    def tile(self, origin: FloatArray) -> _Tile:
        key = (math.floor(origin[0] / self.tile_m), math.floor(origin[1] / self.tile_m))
        hit = self.tiles.get(key)
        if hit is None:
            hit = self.tiles[key] = self._build(key)
        return hit

    def _build(self, key: tuple[int, int]) -> _Tile:
        x0, y0 = key[0] * self.tile_m, key[1] * self.tile_m
        pos = self.data.geom_xpos[self.obst]
        # Distance from each obstacle centre to the tile square, minus its footprint radius.
        dx = np.maximum(np.maximum(x0 - pos[:, 0], pos[:, 0] - (x0 + self.tile_m)), 0.0)
        dy = np.maximum(np.maximum(y0 - pos[:, 1], pos[:, 1] - (y0 + self.tile_m)), 0.0)
        idx = np.flatnonzero(np.hypot(dx, dy) - self.footprint <= self.reach_m)
        keep = self.obst[idx]
        ids = keep if self.floor is None else np.append(keep, self.floor)
        spec = mujoco.MjSpec()
        quat = np.empty(4)
        for g in ids:
            mujoco.mju_mat2Quat(quat, self.data.geom_xmat[g])
            spec.worldbody.add_geom(
                type=mujoco.mjtGeom(int(self.model.geom_type[g])),
                size=self.model.geom_size[g].copy(),
                pos=self.data.geom_xpos[g].copy(),
                quat=quat.copy(),
                # Collidable (the default) although never stepped: MuJoCo builds the bounding
                # volumes that mj_multiRay's culling needs only for collidable geoms.
                group=int(self.model.geom_group[g]),
            )
        m = spec.compile()
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        return _Tile(m, d, ids.astype(np.int32), np.arange(len(keep)), idx, -1)


class RayCaster:
    """Batched ray casting with `mj_multiRay`: exact nearest hits, cheap in cluttered worlds.

    One `mj_multiRay` call over a model of G geoms costs about G·(0.3 µs) to prepare and then
    visits every geom for every ray, so a 360-beam scan of a 1000-pole forest takes ~2.5 ms
    although most beams hit a pole a few metres away. With many obstacles we cast in stages of
    growing cutoff (a quarter, a half, all of the range). Each stage casts the rays still
    without a hit in a model holding only the obstacles near the sensor's tile
    (`_NearField`, the full model for the last stage); a hit within the cutoff is final,
    since any surface nearer than it lies in that model. From the second stage on, obstacles
    whose azimuth span meets none of the remaining rays are hidden (moved to an excluded geom
    group) and rays whose azimuth meets no obstacle wait for the next stage (or, at the last,
    are misses without a cast). The ranges are identical to one full-range call
    (`staged=False`); the tests check that.
    """

    EXCLUDED_GROUP = 5

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        range_max_m: float,
        groups: tuple[int, ...],
        exclude_body: int,
        near_tile_m: float = 4.0,
    ) -> None:
        self.model = model
        self.floor = GROUP_FLOOR in groups
        self.range_max_m = range_max_m
        self.exclude_body = exclude_body
        self.geomgroup = np.zeros(6, dtype=np.uint8)
        self.geomgroup[list(groups)] = 1
        # Static obstacles (world body, obstacle group): their poses never change.
        static = (model.geom_bodyid == 0) & (model.geom_group == GROUP_OBSTACLE)
        self._obst = np.flatnonzero(static)
        self._obst_pos = np.array(data.geom_xpos[self._obst], dtype=np.float64)
        # Horizontal footprint radius: every obstacle is a vertical prism (box or cylinder),
        # much tighter than MuJoCo's bounding sphere for tall thin poles.
        size = model.geom_size[self._obst]
        is_box = model.geom_type[self._obst] == mujoco.mjtGeom.mjGEOM_BOX
        self._obst_rb = np.where(is_box, np.hypot(size[:, 0], size[:, 1]), size[:, 0])
        floor_id = int(np.flatnonzero(model.geom_group == GROUP_FLOOR)[0]) if self.floor else None
        self.near_cutoff_m = range_max_m / 4
        self.levels: list[tuple[_NearField | None, float]] = [
            (
                _NearField(model, data, self._obst, self._obst_rb, reach, near_tile_m, floor_id),
                reach,
            )
            for reach in (range_max_m / 4, range_max_m / 2)
        ]
        self.levels.append((None, range_max_m))
        self._full = _Tile(
            model,
            data,
            np.arange(model.ngeom, dtype=np.int32),
            self._obst,
            np.arange(len(self._obst)),
            exclude_body,
        )
        # With few obstacles one full-range call is cheaper than the staging arithmetic.
        self.stage_threshold = 150
        self.cull_from = 1  # first stage whose rays get azimuth culling
        self.calls = 0

    def cast(
        self, data: mujoco.MjData, origin: FloatArray, dirs: FloatArray, staged: bool | None = None
    ) -> tuple[FloatArray, npt.NDArray[np.int32]]:
        """Distances (N,) to the nearest hit along unit world-frame `dirs` (N, 3); -1 = none
        within range. Also returns the hit geom ids in the full model (-1 = none).
        `staged` None = automatic (staged when there are many obstacles)."""
        if staged is None:
            staged = len(self._obst) > self.stage_threshold
        if not staged:
            return self._multi(self.model, data, origin, dirs, self.range_max_m, self.exclude_body)
        n = len(dirs)
        dist = np.full(n, -1.0)
        gid = np.full(n, -1, dtype=np.int32)
        todo = np.arange(n)
        bins: tuple[FloatArray, npt.NDArray[np.int64], npt.NDArray[np.int64]] | None = None
        last = len(self.levels) - 1
        for k, (field, cutoff) in enumerate(self.levels):
            if len(todo) == 0:
                break
            tile = self._full if field is None else field.tile(origin)
            if k < self.cull_from:  # most rays still to do: culling would not pay
                rays = todo
                sub_dirs = dirs if len(rays) == n else dirs[rays]
                d, g = self._multi(
                    tile.model, tile.data, origin, sub_dirs, cutoff, tile.exclude_body
                )
            else:
                if bins is None:
                    bins = self._arc_bins(origin)
                near, lo_all, hi_all = bins
                sub = tile.obst_idx
                in_range = near[sub] <= cutoff
                lo, hi = lo_all[sub][in_range], hi_all[sub][in_range]
                ray_bin = _azimuth_bin(dirs[todo])
                can_hit = _arcs_cover(lo, hi, ray_bin)
                if self.floor:
                    dz = dirs[todo, 2]
                    can_hit |= (dz < -1e-9) & (origin[2] <= -dz * cutoff)
                rays = todo[can_hit]
                if k == last:
                    todo = rays  # the others meet nothing within range: misses
                if len(rays) == 0:
                    continue
                cand = np.zeros(len(sub), dtype=bool)
                cand[in_range] = _arcs_hold_rays(lo, hi, ray_bin[can_hit])
                groups = tile.model.geom_group
                groups[tile.obst_geoms] = np.where(cand, GROUP_OBSTACLE, self.EXCLUDED_GROUP)
                try:
                    d, g = self._multi(
                        tile.model, tile.data, origin, dirs[rays], cutoff, tile.exclude_body
                    )
                finally:
                    groups[tile.obst_geoms] = GROUP_OBSTACLE
            hit = g >= 0
            dist[rays[hit]] = d[hit]
            gid[rays[hit]] = tile.ids[g[hit]]
            done = np.zeros(n, dtype=bool)
            done[rays[hit]] = True
            todo = todo[~done[todo]]
        return dist, gid

    def _arc_bins(
        self, origin: FloatArray
    ) -> tuple[FloatArray, npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """Per obstacle: least horizontal distance to its footprint (m) and the azimuth bins
        (see `_azimuth_bin`) its span covers, first and last."""
        rel = self._obst_pos[:, :2] - origin[:2]
        horiz = np.hypot(rel[:, 0], rel[:, 1])
        rb = self._obst_rb
        with np.errstate(invalid="ignore", divide="ignore"):
            half = np.where(horiz > rb, np.arcsin(np.minimum(1.0, rb / horiz)), np.pi)
        az_c = np.arctan2(rel[:, 1], rel[:, 0])
        scale = _AZ_BINS / (2 * np.pi)
        lo = ((az_c - half + 3 * np.pi) * scale).astype(np.int64)
        hi = ((az_c + half + 3 * np.pi) * scale).astype(np.int64)
        return horiz - rb, lo, hi

    def _multi(
        self,
        m: mujoco.MjModel,
        d: mujoco.MjData,
        origin: FloatArray,
        dirs: FloatArray,
        cutoff: float,
        exclude: int,
    ) -> tuple[FloatArray, npt.NDArray[np.int32]]:
        """One `mj_multiRay` call; hits beyond `cutoff` count as misses (-1)."""
        n = len(dirs)
        dist = np.empty(n)
        gid = np.empty(n, dtype=np.int32)
        mujoco.mj_multiRay(
            m,
            d,
            origin,
            np.ascontiguousarray(dirs).reshape(-1),
            self.geomgroup,
            1,
            exclude,
            gid,
            dist,
            None,
            n,
            cutoff,
        )
        self.calls += 1
        miss = (gid < 0) | (dist > cutoff)
        dist[miss], gid[miss] = -1.0, -1
        return dist, gid


# Azimuths are binned (0.25°) over three turns [-3pi, 3pi), so arcs crossing ±pi need no
# care; an arc and a ray sharing a bin count as meeting (conservative: at worst a needless
# candidate, never a missed one).
_AZ_BINS = 1440  # bins per turn


def _azimuth_bin(dirs: FloatArray) -> npt.NDArray[np.int64]:
    """Middle-turn bin of each direction's azimuth."""
    b = ((np.arctan2(dirs[:, 1], dirs[:, 0]) + 3 * np.pi) * (_AZ_BINS / (2 * np.pi))).astype(
        np.int64
    )
    return np.minimum(b, 2 * _AZ_BINS - 1)  # +pi exactly: the middle turn's last bin


def _arcs_cover(
    lo: npt.NDArray[np.int64], hi: npt.NDArray[np.int64], ray_bin: npt.NDArray[np.int64]
) -> npt.NDArray[np.bool_]:
    """For each ray bin: does any arc [lo, hi] (in any of the three turns) cover it?"""
    nb = _AZ_BINS
    cover = np.cumsum(
        np.bincount(lo, minlength=3 * nb + 1) - np.bincount(hi + 1, minlength=3 * nb + 1)
    )
    return (cover[ray_bin - nb] + cover[ray_bin] + cover[ray_bin + nb]) > 0


def _arcs_hold_rays(
    lo: npt.NDArray[np.int64], hi: npt.NDArray[np.int64], ray_bin: npt.NDArray[np.int64]
) -> npt.NDArray[np.bool_]:
    """For each arc [lo, hi]: does it hold any of the rays (in any turn)?"""
    nb = _AZ_BINS
    rays_in = np.bincount(
        np.concatenate([ray_bin - nb, ray_bin, ray_bin + nb]), minlength=3 * nb + 1
    )
    before = np.concatenate([[0], np.cumsum(rays_in)])  # rays in bins < k
    held: npt.NDArray[np.bool_] = before[hi + 1] - before[lo] > 0
    return held


class Simulator:
    """A world plus the robot, advanced in physics steps; see the module docstring."""

    def __init__(
        self,
        world: World,
        config: SimConfig | None = None,
        start: tuple[float, float, float] | None = None,
    ) -> None:
        self.world = world
        self.config = c = config or SimConfig()
        self.step_ns = round(c.timestep_s * NS_PER_S)
        self.period_ns = round(c.control_period_s * NS_PER_S)
        if self.step_ns <= 0 or self.period_ns % self.step_ns:
            raise SimConfigError(
                f"control_period_s={c.control_period_s} must be a whole number of "
                f"timestep_s={c.timestep_s}"
            )
        self.start_ns = round(c.start_time_s * NS_PER_S)
        if self.start_ns % self.period_ns:
            raise SimConfigError(
                f"start_time_s={c.start_time_s} must be a whole number of control periods"
            )
        if c.vx_min > c.vx_max:
            raise SimConfigError(f"vx_min={c.vx_min} is above vx_max={c.vx_max}")
        self.spec = build_spec(world, c)
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        x0, y0, yaw0 = start if start is not None else world.start
        self.data.qpos[:3] = [x0, y0, yaw0]
        mujoco.mj_forward(self.model, self.data)
        self.robot_body = self.model.body("robot").id
        self.robot_geom = self.model.geom("robot").id
        self._lidar_site = self.model.site("lidar").id
        self._cloud_site = self.model.site("cloud").id
        self._steps = 0
        self._cmd: tuple[float, float, float] = (0.0, 0.0, 0.0)  # clamped, body frame
        self._cmd_ns: int | None = None  # sim time of the last command (None = never)
        self._setpoint: tuple[float, float, float] = (0.0, 0.0, 0.0)  # ramped, body frame
        self._sway_scale = 0.0  # 0 standing .. 1 walking
        self._rng = np.random.default_rng(c.seed)
        self._watchdog_ns = round(c.watchdog_s * NS_PER_S)
        self._dv_lin = c.accel_lin_mps2 * c.timestep_s  # largest setpoint change per step
        self._dv_yaw = c.accel_yaw_radps2 * c.timestep_s
        self._sway_amp = c.sway_amplitude_m
        self._sway_omega = 2 * math.pi * c.sway_frequency_hz
        self._sway_fade = 2 * c.timestep_s
        self.scan_caster = RayCaster(
            self.model, self.data, c.lidar_range_max_m, (GROUP_OBSTACLE,), self.robot_body
        )
        self.cloud_caster = RayCaster(
            self.model,
            self.data,
            c.cloud_range_max_m,
            (GROUP_OBSTACLE, GROUP_FLOOR),
            self.robot_body,
        )
        az = np.linspace(-math.pi, math.pi, c.lidar_beams, endpoint=False)
        self.scan_angles = az  # sensor frame, beam i at angle_min + i * increment
        self._scan_dirs_body = np.column_stack([np.cos(az), np.sin(az), np.zeros_like(az)])
        n_az = max(1, round(360.0 / c.cloud_azimuth_step_deg))
        caz = np.linspace(-math.pi, math.pi, n_az, endpoint=False)
        half = math.radians(c.cloud_fov_deg) / 2
        el = np.linspace(-half, half, c.cloud_channels) if c.cloud_channels > 1 else np.zeros(1)
        E, A = np.meshgrid(el, caz, indexing="ij")
        self._cloud_dirs_body = np.stack(
            [np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1
        ).reshape(-1, 3)

    # ------------------------------------------------------------------ time and commands
    @property
    def time_ns(self) -> int:
        return self.start_ns + self._steps * self.step_ns

    @property
    def command(self) -> tuple[float, float, float]:
        """The clamped body-frame command currently in force (zero after the watchdog)."""
        if self.watchdog_tripped:
            return (0.0, 0.0, 0.0)
        return self._cmd

    @property
    def watchdog_tripped(self) -> bool:
        """No command yet, or the last one is older than `watchdog_s` of simulated time."""
        if self._cmd_ns is None:
            return True
        return self.time_ns - self._cmd_ns > self._watchdog_ns

    def clamp(self, vx: float, vy: float, wz: float) -> tuple[float, float, float]:
        c = self.config
        return (
            min(max(float(vx), c.vx_min), c.vx_max),
            min(max(float(vy), -c.vy_max), c.vy_max),
            min(max(float(wz), -c.wz_max), c.wz_max),
        )

    def set_command(self, vx: float, vy: float, wz: float) -> tuple[float, float, float]:
        """Accept a body-frame command now (restarts the watchdog); returns it clamped."""
        vals = self.clamp(vx, vy, wz)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"velocity command must be finite, got {(vx, vy, wz)}")
        self._cmd = vals
        self._cmd_ns = self.time_ns
        return vals

    def place(self, x: float, y: float, yaw: float) -> None:
        """Put the robot at rest at (x, y, yaw) (map frame), e.g. to start another run; the
        command is cleared and the watchdog tripped until the next one."""
        self.data.qpos[:3] = [x, y, yaw]
        self.data.qvel[:] = 0.0
        self.data.ctrl[:] = 0.0
        self._setpoint = (0.0, 0.0, 0.0)
        self._cmd, self._cmd_ns = (0.0, 0.0, 0.0), None
        self._sway_scale = 0.0
        mujoco.mj_forward(self.model, self.data)

    def step_period(self, cmd: tuple[float, float, float] | None = None) -> Pose:
        """Advance one control period, first applying `cmd` if given; returns the new pose."""
        if cmd is not None:
            self.set_command(*cmd)
        self.advance(self.period_ns)
        return self.pose()

    def step(self, vx: float, vy: float, wz: float) -> Pose:
        """Command (vx, vy, wz) and advance one control period."""
        return self.step_period((vx, vy, wz))

    def advance(self, duration_ns: int) -> None:
        """Advance by `duration_ns`, a whole number of physics steps."""
        n, rem = divmod(int(duration_ns), self.step_ns)
        if rem:
            raise SimConfigError(
                f"{duration_ns} ns is not a whole number of {self.step_ns} ns steps"
            )
        for _ in range(n):
            self._physics_step()

    def _physics_step(self) -> None:
        # Plain floats and precomputed constants: this runs 100 times per simulated second,
        # and numpy's per-call overhead on 3-vectors would cost more than the MuJoCo step.
        now_ns = self.start_ns + self._steps * self.step_ns
        if self._cmd_ns is None or now_ns - self._cmd_ns > self._watchdog_ns:
            tx = ty = tw = 0.0
        else:
            tx, ty, tw = self._cmd
        sx, sy, sw = self._setpoint
        a_lin, a_yaw = self._dv_lin, self._dv_yaw
        vx = sx + min(max(tx - sx, -a_lin), a_lin)
        vy = sy + min(max(ty - sy, -a_lin), a_lin)
        wz = sw + min(max(tw - sw, -a_yaw), a_yaw)
        self._setpoint = (vx, vy, wz)
        by = vy
        if self._sway_amp > 0:
            walking = 1.0 if (abs(vx) + abs(vy) > 0.05 or abs(wz) > 0.1) else 0.0
            # Fade the sway in and out over 0.5 s instead of starting it with a jerk.
            fade = self._sway_fade
            self._sway_scale += min(max(walking - self._sway_scale, -fade), fade)
            if self._sway_scale > 0:
                phase = self._sway_omega * (self._steps * self.config.timestep_s)
                by += self._sway_scale * self._sway_amp * self._sway_omega * math.cos(phase)
        qpos = self.data.qpos
        cy, sy_ = math.cos(qpos[2]), math.sin(qpos[2])
        ctrl = self.data.ctrl
        ctrl[0] = cy * vx - sy_ * by
        ctrl[1] = sy_ * vx + cy * by
        ctrl[2] = wz
        mujoco.mj_step(self.model, self.data)
        self._steps += 1

    # ------------------------------------------------------------------ state and sensors
    def pose(self) -> Pose:
        q, v = self.data.qpos, self.data.qvel
        yaw = float(q[2])
        c, s = math.cos(yaw), math.sin(yaw)
        return Pose(
            x=float(q[0]),
            y=float(q[1]),
            yaw=math.atan2(s, c),
            vx=float(c * v[0] + s * v[1]),
            vy=float(-s * v[0] + c * v[1]),
            wz=float(v[2]),
        )

    def _sensor_origin(self, site: int) -> FloatArray:
        return np.array(self.data.site_xpos[site], dtype=np.float64)

    def lidar_pose(self) -> tuple[float, float, float, float]:
        """2D lidar pose in map: x, y, z (m), yaw (rad)."""
        p = self._sensor_origin(self._lidar_site)
        return float(p[0]), float(p[1]), float(p[2]), self.pose().yaw

    def cloud_pose(self) -> tuple[float, float, float, float]:
        """3D lidar pose in map: x, y, z (m), yaw (rad)."""
        p = self._sensor_origin(self._cloud_site)
        return float(p[0]), float(p[1]), float(p[2]), self.pose().yaw

    def _world_dirs(self, dirs_body: FloatArray) -> FloatArray:
        yaw = float(self.data.qpos[2])
        c, s = math.cos(yaw), math.sin(yaw)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return dirs_body @ R.T

    def scan_exact(self, staged: bool | None = None) -> FloatArray:
        """Noise-free 2D ranges (m), float64 (beams,); -1 where nothing lies within range."""
        origin = self._sensor_origin(self._lidar_site)
        dist, _ = self.scan_caster.cast(
            self.data, origin, self._world_dirs(self._scan_dirs_body), staged
        )
        return dist

    def scan(self) -> npt.NDArray[np.float32]:
        """2D lidar ranges (m), float32 (beams,), with noise; +inf = no return within range."""
        c = self.config
        dist = self.scan_exact()
        noise = self._rng.normal(0.0, c.lidar_noise_m, len(dist)) if c.lidar_noise_m else 0.0
        r = dist + noise
        out = np.where(dist < 0, np.inf, np.maximum(r, c.lidar_range_min_m))
        out[(dist >= 0) & (dist < c.lidar_range_min_m)] = np.nan  # too close to measure
        out[(dist >= 0) & (r > c.lidar_range_max_m)] = np.inf
        return out.astype(np.float32)

    def cloud(self) -> npt.NDArray[np.float32]:
        """3D lidar returns as float32 (N, 3) points in the sensor frame (x fwd, y left, z up),
        including floor hits; beams without a return within range give no point."""
        c = self.config
        origin = self._sensor_origin(self._cloud_site)
        dist, _ = self.cloud_caster.cast(self.data, origin, self._world_dirs(self._cloud_dirs_body))
        noise = self._rng.normal(0.0, c.cloud_noise_m, len(dist)) if c.cloud_noise_m else 0.0
        r = dist + noise
        keep = (dist >= 0) & (r <= c.cloud_range_max_m) & (r > 0)
        return (self._cloud_dirs_body[keep] * r[keep, None]).astype(np.float32)

    def contacts(self) -> list[Contact]:
        """Current contacts between the robot's body and obstacles."""
        d = self.data
        out: list[Contact] = []
        for i in range(d.ncon):
            con = d.contact[i]
            g1, g2 = int(con.geom1), int(con.geom2)
            if self.robot_geom not in (g1, g2):
                continue
            other = g2 if g1 == self.robot_geom else g1
            out.append(
                Contact(
                    x=float(con.pos[0]),
                    y=float(con.pos[1]),
                    other=self.model.geom(other).name,
                    depth_m=float(-con.dist),
                )
            )
        return out

    def clearance(self) -> float:
        """Distance (m) from the robot's centre to the nearest obstacle surface (exact)."""
        p = self.pose()
        return float(self.world.distance_to_obstacles(np.array([[p.x, p.y]]))[0])
