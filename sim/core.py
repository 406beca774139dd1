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
- 2D lidar, 3D lidar (16 channels over ±15°, hitting the floor too) and a depth camera
  looking forward and down at the ground ahead of the feet cast rays against the static
  world with `sim.rays.RayCaster`: the same hits as one full-range `mj_multiRay` call, bit
  for bit, at a fraction of the cost (a compiled kernel running MuJoCo's own ray-geom tests
  on the few obstacles along each beam). Gaussian noise (range noise for the lidars, depth
  noise growing with the square of depth for the camera) comes from a seeded generator, so
  runs repeat bit for bit. The robot's own body is excluded from every cast, so
  it never appears in its sensors.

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

from sim.rays import RayCaster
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
    # Depth camera looking forward and down at the ground ahead of the feet (like the
    # RealSense on Digit's pelvis): a pinhole camera, depth along its optical axis.
    depth_height_m: Pos = 1.0  # optical centre above the floor
    depth_forward_m: float = 0.15  # ahead of the body axis
    depth_pitch_deg: Annotated[float, msgspec.Meta(ge=0.0, le=90.0)] = 45.0  # down from level
    depth_hfov_deg: Annotated[float, msgspec.Meta(gt=0.0, lt=170.0)] = 87.0
    depth_vfov_deg: Annotated[float, msgspec.Meta(gt=0.0, lt=170.0)] = 58.0
    depth_width_px: Annotated[int, msgspec.Meta(ge=1, le=4096)] = 64
    depth_height_px: Annotated[int, msgspec.Meta(ge=1, le=4096)] = 48
    depth_range_min_m: NonNeg = 0.2
    depth_range_max_m: Pos = 4.0
    # Depth noise grows with the square of depth (stereo disparity error):
    # sigma(z) = depth_noise_m + depth_noise_quad_per_m * z^2
    depth_noise_m: NonNeg = 0.002
    depth_noise_quad_per_m: NonNeg = 0.002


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


def depth_rays(c: SimConfig) -> FloatArray:
    """Pinhole pixel rays (rows * cols, 3) in the camera frame, x component 1, row-major
    from the top-left pixel (y left, z up), through the pixel centres."""
    half_w = math.tan(math.radians(c.depth_hfov_deg) / 2)
    half_h = math.tan(math.radians(c.depth_vfov_deg) / 2)
    u = (np.arange(c.depth_width_px) + 0.5) / c.depth_width_px * 2 - 1  # -1 left .. 1 right
    v = (np.arange(c.depth_height_px) + 0.5) / c.depth_height_px * 2 - 1  # -1 top .. 1 bottom
    V, U = np.meshgrid(v, u, indexing="ij")
    return np.stack([np.ones(U.size), -U.ravel() * half_w, -V.ravel() * half_h], axis=1).astype(
        np.float64
    )


def depth_ray_range_m(c: SimConfig) -> float:
    """Casting range of the depth camera: its corner pixel's ray reaches the far depth limit
    at this distance, plus room for noise."""
    half_w = math.tan(math.radians(c.depth_hfov_deg) / 2)
    half_h = math.tan(math.radians(c.depth_vfov_deg) / 2)
    return c.depth_range_max_m * math.sqrt(1 + half_w**2 + half_h**2) + 0.5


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
    # bounding sphere lies beyond its cutoff, and a plane's bounding radius is 0. It sits in
    # a static body of its own: a geom that collides with nothing is left out of its body's
    # bounding volume, and mj_multiRay skips all of a body's geoms for a ray that misses
    # that volume's sphere, so in the world body the floor went unseen by rays from outside
    # the obstacles' sphere. A body without a bounding volume is never skipped. Static,
    # massless and collision-free, the floor body changes nothing in the dynamics (checked:
    # walks with wall contacts in three worlds gave the same poses, bit for bit).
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
    <body name="floor_body">
      <geom name="floor" type="box" size="{fx} {fy} 0.05" pos="{fcx} {fcy} -0.05"
            group="{GROUP_FLOOR}" contype="0" conaffinity="0"/>
    </body>
    <body name="robot" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <geom name="robot" type="cylinder" size="{c.radius_m} {half_h}" pos="0 0 {half_h}"
            mass="{c.mass_kg}" group="{GROUP_ROBOT}" friction="{c.friction} 0.005 0.0001"/>
      <site name="lidar" pos="0 0 {c.lidar_height_m}"/>
      <site name="cloud" pos="0 0 {c.cloud_height_m}"/>
      <site name="depth" pos="{c.depth_forward_m} 0 {c.depth_height_m}"/>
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
        self._depth_site = self.model.site("depth").id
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
        self.depth_caster = RayCaster(
            self.model,
            self.data,
            depth_ray_range_m(c),
            (GROUP_OBSTACLE, GROUP_FLOOR),
            self.robot_body,
        )
        # Pixel rays in the camera frame (x forward along the optical axis, y left, z up), each
        # scaled so its x component is 1: a hit at distance d along the unit ray has depth
        # d / |ray|, and the point is the ray times its depth.
        self._depth_rays_cam = depth_rays(c)
        pitch = math.radians(c.depth_pitch_deg)
        cp, sp = math.cos(pitch), math.sin(pitch)
        tilt = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])  # Ry(pitch), nose down
        norms = np.linalg.norm(self._depth_rays_cam, axis=1)
        self._depth_norms = norms
        self._depth_dirs_body = (self._depth_rays_cam / norms[:, None]) @ tilt.T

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

    def depth_pose(self) -> tuple[float, float, float, float, float, float]:
        """Depth camera pose in map: x, y, z (m), roll, pitch (positive = looking down), yaw
        (rad); its points are in this frame (x along the optical axis, y left, z up)."""
        p = self._sensor_origin(self._depth_site)
        return (
            float(p[0]),
            float(p[1]),
            float(p[2]),
            0.0,
            math.radians(self.config.depth_pitch_deg),
            self.pose().yaw,
        )

    def _world_dirs(self, dirs_body: FloatArray) -> FloatArray:
        yaw = float(self.data.qpos[2])
        c, s = math.cos(yaw), math.sin(yaw)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return dirs_body @ R.T

    def scan_exact(self, reference: bool = False) -> FloatArray:
        """Noise-free 2D ranges (m), float64 (beams,); -1 where nothing lies within range.
        `reference`: cast with one full-range `mj_multiRay` call (same ranges, slower)."""
        origin = self._sensor_origin(self._lidar_site)
        dist, _ = self.scan_caster.cast(
            self.data, origin, self._world_dirs(self._scan_dirs_body), reference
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

    def depth_exact(self) -> FloatArray:
        """Noise-free depth (m, along the optical axis) per pixel, float64 (rows * cols,),
        row-major from the top-left pixel; -1 where no surface lies within range."""
        origin = self._sensor_origin(self._depth_site)
        dist, _ = self.depth_caster.cast(self.data, origin, self._world_dirs(self._depth_dirs_body))
        return np.where(dist >= 0, dist / self._depth_norms, -1.0)

    def depth(self) -> npt.NDArray[np.float32]:
        """Depth camera points as float32 (N, 3) in the camera frame (x forward along the
        optical axis, y left, z up), with depth noise; pixels whose depth lies outside
        [depth_range_min_m, depth_range_max_m] give no point, as a real camera reports no
        depth there."""
        c = self.config
        z = self.depth_exact()
        sigma = c.depth_noise_m + c.depth_noise_quad_per_m * z * z
        noise = self._rng.normal(0.0, 1.0, len(z)) * sigma if sigma.any() else 0.0
        zn = z + noise
        keep = (z >= 0) & (zn >= c.depth_range_min_m) & (zn <= c.depth_range_max_m)
        return (self._depth_rays_cam[keep] * zn[keep, None]).astype(np.float32)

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
