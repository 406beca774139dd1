"""The simulator's pure core: a Digit-sized walker in MuJoCo with lidars, no Zenoh, no I/O.

`Simulator(world, config)` builds a MuJoCo model from a `World` with the model-editing API
(`mujoco.MjSpec`). The `walker` setting picks the robot:

- `stepping`: a Digit-sized biped on feet. `sim.biped` (an angular-momentum linear inverted
  pendulum over footsteps placed one step ahead, see there) gives the pelvis (CoM) and both
  soles; MuJoCo holds the robot as kinematic bodies (pelvis and torso capsules, thigh and shin
  capsules per leg, box soles of 0.2 x 0.1 m), each on a free joint whose position is set from
  the model every physics step (a compiled kernel), followed, wherever a part could reach an
  obstacle (a coarse distance field of the world says) or a person, by `mj_kinematics` and
  `mj_collision`; elsewhere the kinematics wait until a sensor reads the bodies
  (`Simulator.data`). No integration: the reduced-order model is the robot's dynamics.
  People (`[[person]]`, `sim.people`) are mocap bodies moved along their routes every step.
  Joints rather than mocap
  bodies because MuJoCo never collides mocap bodies with static geoms, and the contacts are
  the point: a sole or a leg touching an obstacle is a `Contact` naming the part and the
  geom. The robot's parts do not collide with each other nor with the floor. Pelvis or torso
  pressed into an obstacle moves the whole robot back out (a wall stops the body, and the
  gait stays balanced over its feet); soles and legs only report. Touchdowns accumulate in
  `footsteps`; the gait state, capture point and stopping distance are in `walker_state()`.
  When the watchdog trips, the walker makes a capture stop (the setpoint drops to zero at
  once and the footstep controller brings it to rest in the steps it needs); `watchdog_stop`
  holds the prediction made then. This is the default.
- `cylinder`, kept for comparison: a collision cylinder of the robot's footprint radius, height and
  mass (the `[robot]` table, `proto.robot.RobotSpec`) on planar x/y slides and a yaw hinge
  driven by velocity servos behind a setpoint ramped at the robot's acceleration limits; the
  servos push with bounded force, so walls stop the body (contact resolved by MuJoCo). A
  lateral sway (default 3 cm at 1.5 Hz) is added to the body-frame lateral velocity while
  walking. Legs and footsteps are not modelled.

Both: commands are body-frame velocities (vx, vy, wz), like Digit's `action-move`, clamped to
the robot's limits; the pose is the pelvis's in `map`; a watchdog (default 0.5 s of
simulated time) zeroes the command when none arrives.

Sensors, at the robot's mounts: the 2D lidar, the 3D lidar (16 channels over ±15°, hitting
the floor too) and a depth camera looking forward and down at the ground ahead of the feet
cast rays against the static world with `sim.rays.RayCaster`: the same hits as one full-range
`mj_multiRay` call, bit for bit, at a fraction of the cost (a compiled kernel running MuJoCo's
own ray-geom tests on the few obstacles along each beam). Gaussian noise (range noise for the
lidars, depth noise growing with the square of depth for the camera) comes from a seeded
generator, so runs repeat bit for bit. The robot's own parts are excluded from every cast, so
they never appear in its sensors.

Time (`time_ns`) is `start_time_s` plus an integer count of physics steps, so periods never
drift.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, NamedTuple

import msgspec
import mujoco
import numba as nb
import numpy as np
import numpy.typing as npt

from proto.messages import WalkerKind
from proto.robot import RobotSpec
from sim.biped import Biped, BipedConfig, FootPose, FootstepPlanError, Side, StopPrediction
from sim.rays import RayCaster, depth_points, lidar_points, rotate_yaw
from sim.world import World, sole_outline

NS_PER_S = 1_000_000_000
FloatArray = npt.NDArray[np.float64]
Pos = Annotated[float, msgspec.Meta(gt=0.0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]

GROUP_OBSTACLE = 0  # static obstacles
GROUP_FLOOR = 1
GROUP_ROBOT = 2
# The stepping robot's parts: MuJoCo body = geom name = the part a contact names.
LEG_PARTS = ("thigh", "shin")
PARTS = (
    "pelvis",
    "torso",
    *(f"{side}_{part}" for side in ("left", "right") for part in (*LEG_PARTS, "foot")),
)


class SimConfigError(ValueError):
    """Simulator settings that cannot work together (e.g. a period not a multiple of the step)."""


class SimConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Sensor, walker and integration settings of the core simulator (SI units); the robot's
    body, limits and sensor mounts are `robot` (the `[robot]` table)."""

    timestep_s: Pos = 0.01  # physics step (implicit velocity servos and contacts are stable here)
    control_period_s: Pos = 0.05  # one lockstep period (the controller runs at 20 Hz)
    seed: int = 0  # sensor noise generator
    start_time_s: NonNeg = 0.0  # simulated time at the start, a whole number of control periods
    # The robot: a biped on feet (the default), or the planar cylinder kept for comparison.
    walker: WalkerKind = "stepping"
    gait: BipedConfig = msgspec.field(default_factory=BipedConfig)  # the stepping walker
    # The robot: body (cylinder radius, height, mass; the stepping walker's envelope), command
    # limits and the setpoint's acceleration limits, sensor mounts. Filled from `[robot]`.
    robot: RobotSpec = msgspec.field(default_factory=RobotSpec)
    friction: NonNeg = 0.05  # sliding friction against obstacles (a walker slides along walls)
    # Velocity servos: tracking time constant and the largest acceleration their force allows
    servo_time_constant_s: Pos = 0.05
    servo_max_accel_mps2: Pos = 4.0
    # Gait sway: lateral oscillation while walking (0 amplitude disables it)
    sway_amplitude_m: NonNeg = 0.03
    sway_frequency_hz: Pos = 1.5
    watchdog_s: Pos = 0.5  # simulated seconds without a command -> stop
    # 2D lidar (level, at robot.mounts.lidar)
    lidar_beams: Annotated[int, msgspec.Meta(ge=1, le=100_000)] = 360
    lidar_range_min_m: NonNeg = 0.1
    lidar_range_max_m: Pos = 20.0
    lidar_noise_m: NonNeg = 0.01  # Gaussian range noise, standard deviation
    # 3D lidar (a VLP-16 on Digit's head, level, at robot.mounts.cloud)
    cloud_channels: Annotated[int, msgspec.Meta(ge=1, le=256)] = 16
    cloud_fov_deg: NonNeg = 30.0  # vertical, centred on the horizon (±15°)
    cloud_azimuth_step_deg: Pos = 1.0
    cloud_range_max_m: Pos = 20.0
    cloud_noise_m: NonNeg = 0.01
    # Depth camera looking forward and down at the ground ahead of the feet (like the
    # RealSense on Digit's pelvis; robot.mounts.depth): a pinhole camera, depth along its
    # optical axis.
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
    part: str = "body"  # robot part: "body" (the cylinder) or one of PARTS
    z: float = 0.0  # m, contact point height


@dataclass(frozen=True)
class FootstepEvent:
    """A sole's touchdown (stepping walker)."""

    side: Side
    x: float  # m, sole centre, map frame
    y: float
    yaw: float  # rad
    stamp_ns: int  # simulated time of the touchdown


class WalkerState(NamedTuple):
    """The gait now, and what stopping would take (map frame, SI units)."""

    walker: WalkerKind
    mode: str  # stepping: standing | starting | walking; cylinder: standing | walking
    stance: str  # left | right | double (both feet down) | none (cylinder)
    capture_x: float  # m, instantaneous capture point CoM + v / w (cylinder: where it stops)
    capture_y: float
    stop_distance_m: float  # farthest the pelvis gets from here when stopping now
    rest_x: float  # m, where it comes to rest when stopping now
    rest_y: float
    step_phase: float  # 0..1 through the current step (0 when not walking)
    # The swing sole now (stance left or right; zeros otherwise): centre, height, yaw
    swing_x: float = 0.0
    swing_y: float = 0.0
    swing_z: float = 0.0
    swing_yaw: float = 0.0
    # The footstep plan (`Biped.footstep_status`): none | executing | done | aborted, and the
    # planned touchdowns not yet made.
    footstep_status: str = "none"
    steps_left: int = 0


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


def _sites_xml(c: SimConfig) -> str:
    m = c.robot.mounts
    return "".join(
        f"""
      <site name="{name}" pos="{mount.x_m} {mount.y_m} {mount.z_m}"/>"""
        for name, mount in (("lidar", m.lidar), ("cloud", m.cloud), ("depth", m.depth))
    )


def _robot_xml(c: SimConfig) -> str:
    r = c.robot
    if c.walker == "cylinder":
        half_h = r.height_m / 2
        return f"""
    <body name="robot" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <geom name="robot" type="cylinder" size="{r.footprint_radius_m} {half_h}" pos="0 0 {half_h}"
            mass="{r.mass_kg}" group="{GROUP_ROBOT}" friction="{c.friction} 0.005 0.0001"/>
      {_sites_xml(c)}
    </body>"""
    # Stepping: kinematic parts, each on a free joint posed from the biped model. They collide
    # with obstacles (contype 1 meets the obstacles' conaffinity 1) but not with each other
    # nor with the floor (conaffinity 0, and the floor has contype 0).
    e = r.envelope
    H = c.gait.com_height_m
    top = r.height_m - e.shoulder_below_top_m  # shoulder line: the torso capsule's axis
    robot = f'group="{GROUP_ROBOT}" contype="1" conaffinity="0" mass="1"'
    leg = ""
    for side in ("left", "right"):
        for part, length in (("thigh", e.thigh_length_m), ("shin", e.shin_length_m)):
            leg += f"""
    <body name="{side}_{part}"><freejoint/>
      <geom name="{side}_{part}" type="capsule" size="{e.leg_radius_m} {length / 2}" {robot}/>
    </body>"""
        leg += f"""
    <body name="{side}_foot"><freejoint/>
      <geom name="{side}_foot" type="box" {robot}
            size="{e.sole_length_m / 2} {e.sole_width_m / 2} {e.sole_thickness_m / 2}"/>
    </body>"""
    return f"""
    <body name="robot" pos="0 0 0"><freejoint/>
      <geom name="pelvis" type="capsule" size="{e.pelvis_radius_m}" {robot}
            fromto="0 {-e.hip_width_m / 2} {H} 0 {e.hip_width_m / 2} {H}"/>
      <geom name="torso" type="capsule" size="{e.torso_radius_m}" {robot}
            fromto="0 {-e.shoulder_half_m} {top} 0 {e.shoulder_half_m} {top}"/>
      {_sites_xml(c)}
    </body>{leg}"""


def _actuator_xml(c: SimConfig) -> str:
    r = c.robot
    kv_lin = r.mass_kg / c.servo_time_constant_s
    inertia_z = 0.5 * r.mass_kg * r.footprint_radius_m**2
    kv_yaw = inertia_z / (c.servo_time_constant_s / 2.5)  # stiffer: rubbing a wall must not spin it
    f_lin = r.mass_kg * c.servo_max_accel_mps2
    f_yaw = inertia_z * 16.0  # 16 rad/s² of authority; the setpoint ramp is the real limit
    return f"""<actuator>
    <velocity name="vx" joint="x" kv="{kv_lin}" forcelimited="true" forcerange="{-f_lin} {f_lin}"/>
    <velocity name="vy" joint="y" kv="{kv_lin}" forcelimited="true" forcerange="{-f_lin} {f_lin}"/>
    <velocity name="wz" joint="yaw" kv="{kv_yaw}" forcelimited="true"
              forcerange="{-f_yaw} {f_yaw}"/>
  </actuator>"""


def build_spec(world: World, config: SimConfig) -> mujoco.MjSpec:
    """The MuJoCo model of `world` with the robot at the origin (its pose lives in qpos)."""
    c = config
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
    {_robot_xml(c)}
  </worldbody>
  {_actuator_xml(c) if c.walker == "cylinder" else ""}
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
    # People: kinematic (mocap) bodies moved along their routes every step, seen by every
    # sensor (obstacle group) and touched by the robot (conaffinity 1 meets the robot's
    # contype 1); MuJoCo never collides a mocap body with the static world.
    for person in world.people:
        t0 = person.at(c.start_time_s)
        body = wb.add_body(name=f"person:{person.name}", mocap=True, pos=[t0[0], t0[1], 0.0])
        body.add_geom(
            name=person.name,
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[person.radius_m, person.height_m / 2, 0.0],
            pos=[0.0, 0.0, person.height_m / 2],
            group=GROUP_OBSTACLE,
            contype=0,
            conaffinity=1,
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
        mounts = c.robot.mounts
        for name, mount in (("lidar", mounts.lidar), ("cloud", mounts.cloud)):
            if mount.pitch_deg != 0.0:  # their beams are cast in the body's level plane
                raise SimConfigError(
                    f"robot.mounts.{name}.pitch_deg={mount.pitch_deg}: the simulated {name} "
                    "is mounted level"
                )
        self.spec = build_spec(world, c)
        self.model = self.spec.compile()
        self._data = mujoco.MjData(self.model)
        self._kinematics_stale = False  # stepping: qpos posed, mj_kinematics not yet run
        x0, y0, yaw0 = start if start is not None else world.start
        self.robot_body = self.model.body("robot").id
        self.stepping = c.walker == "stepping"
        self._contacts_possible = True  # the cylinder's contacts come from every mj_step
        self.footsteps: list[FootstepEvent] = []  # every touchdown so far (stepping)
        # The watchdog's capture stop: (sim time of the trip, the prediction made then).
        self.watchdog_stop: tuple[int, StopPrediction] | None = None
        # A footstep plan waiting for the go (`follow_footsteps`), and why the last one that
        # waited was refused when it came ("" = none was).
        self._pending_plan: list[tuple[str, float, float, float]] | None = None
        self.refused_plan = ""
        self._was_tripped = True
        self._quat = np.zeros(4)
        if self.stepping:
            try:
                self.biped: Biped | None = Biped(c.gait, c.timestep_s, x0, y0, yaw0, c.robot)
            except ValueError as exc:
                raise SimConfigError(str(exc)) from exc
            m = self.model
            self.part_geoms = {int(m.geom(n).id): n for n in PARTS}
            self.robot_geom = int(m.geom("pelvis").id)
            # qpos addresses of the free joints: the robot (pelvis, torso), then per side
            # (left, right) thigh, shin, foot, as `_pose_parts` writes them.
            self._qadr = np.array(
                [m.jnt_qposadr[m.body(n).jntadr[0]] for n in ("robot", *PARTS[2:])], np.int64
            )
            e = c.robot.envelope
            self._legs = np.array(
                [
                    c.gait.com_height_m - e.hip_below_com_m,
                    e.hip_width_m / 2,
                    e.thigh_length_m,
                    e.shin_length_m,
                    e.sole_thickness_m / 2,
                    e.ankle_height_m,
                ]
            )
            self._feet = np.zeros((2, 4))
            # Contacts need MuJoCo's collision pass only near obstacles: a coarse distance
            # field (capped where no part of the robot can reach) tells when to skip it.
            xmin, ymin, xmax, ymax = world.bounds()
            pad = 2.0
            self._field_res = 0.1
            field_m, self._field_origin = world.distance_field(
                self._field_res, 1.5, (xmin - pad, ymin - pad, xmax + pad, ymax + pad)
            )
            self._field: list[list[float]] = field_m.tolist()  # plain floats to look up
            self._contacts_possible = True
            self._pose_robot()
        else:
            self.biped = None
            self.robot_geom = int(self.model.geom("robot").id)
            self.part_geoms = {self.robot_geom: "body"}
            self._data.qpos[:3] = [x0, y0, yaw0]
            mujoco.mj_forward(self.model, self._data)
        self._lidar_site = self.model.site("lidar").id
        self._cloud_site = self.model.site("cloud").id
        self._depth_site = self.model.site("depth").id
        self._steps = 0
        # Each person's own clock (ns): it stops while they give way to the robot.
        self._person_ns = [self.start_ns] * len(world.people)
        self._cmd: tuple[float, float, float] = (0.0, 0.0, 0.0)  # clamped, body frame
        self._cmd_ns: int | None = None  # sim time of the last command (None = never)
        self._setpoint: tuple[float, float, float] = (0.0, 0.0, 0.0)  # ramped, body frame
        self._sway_scale = 0.0  # 0 standing .. 1 walking
        self._rng = np.random.default_rng(c.seed)
        self._watchdog_ns = round(c.watchdog_s * NS_PER_S)
        self._dv_lin = c.robot.max_accel_mps2 * c.timestep_s  # largest setpoint change per step
        self._dv_yaw = c.robot.max_yaw_accel_radps2 * c.timestep_s
        self._sway_amp = c.sway_amplitude_m
        self._sway_omega = 2 * math.pi * c.sway_frequency_hz
        self._sway_fade = 2 * c.timestep_s
        # The casters copy the static geoms' poses: from data with its kinematics run.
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
        pitch = math.radians(c.robot.mounts.depth.pitch_deg)
        cp, sp = math.cos(pitch), math.sin(pitch)
        tilt = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])  # Ry(pitch), nose down
        norms = np.linalg.norm(self._depth_rays_cam, axis=1)
        self._depth_norms = norms
        self._depth_dirs_body = (self._depth_rays_cam / norms[:, None]) @ tilt.T
        # Each sensor's ray azimuths in the body frame
        self._scan_az, self._cloud_az, self._depth_az = (
            np.arctan2(d[:, 1], d[:, 0])
            for d in (self._scan_dirs_body, self._cloud_dirs_body, self._depth_dirs_body)
        )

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
        r = self.config.robot
        return (
            min(max(float(vx), -r.max_vx_reverse_mps), r.max_vx_mps),
            min(max(float(vy), -r.max_vy_mps), r.max_vy_mps),
            min(max(float(wz), -r.max_wz_radps), r.max_wz_radps),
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
        self._setpoint = (0.0, 0.0, 0.0)
        self._cmd, self._cmd_ns = (0.0, 0.0, 0.0), None
        self._sway_scale = 0.0
        self._was_tripped = True
        if self.biped is not None:
            self.biped.place(x, y, yaw)
            self._pose_robot()
            return
        self._data.qpos[:3] = [x, y, yaw]
        self._data.qvel[:] = 0.0
        self._data.ctrl[:] = 0.0
        mujoco.mj_forward(self.model, self._data)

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

    def people(self) -> list[tuple[str, float, float, float, float]]:
        """Every person now: name, centre x, y (m), walking direction (rad), radius (m)."""
        return [
            (p.name, *p.at(t / NS_PER_S), p.radius_m)
            for p, t in zip(self.world.people, self._person_ns, strict=True)
        ]

    def _move_people(self) -> None:
        """Every person one step on along their route, unless they give way to the robot
        (`Person.gives_way`, from where they and the robot are at the start of the step)."""
        mocap = self._data.mocap_pos
        b = self.biped
        rx, ry = (b.cx, b.cy) if b is not None else (self._data.qpos[0], self._data.qpos[1])
        r = self.config.robot.footprint_radius_m
        for k, person in enumerate(self.world.people):
            t_ns = self._person_ns[k]
            x, y, heading = person.at(t_ns / NS_PER_S)
            if person.gives_way(x, y, heading, rx, ry, r):
                continue
            t_ns += self.step_ns
            self._person_ns[k] = t_ns
            x, y, _ = person.at(t_ns / NS_PER_S)
            mocap[k, 0], mocap[k, 1] = x, y

    def _physics_step(self) -> None:
        if self.world.people:  # where they are at the end of this step
            self._move_people()
        if self.biped is not None:
            self._walk_step()
            return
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
        qpos = self._data.qpos
        cy, sy_ = math.cos(qpos[2]), math.sin(qpos[2])
        ctrl = self._data.ctrl
        ctrl[0] = cy * vx - sy_ * by
        ctrl[1] = sy_ * vx + cy * by
        ctrl[2] = wz
        mujoco.mj_step(self.model, self._data)
        self._steps += 1

    # ------------------------------------------------------------------ stepping walker
    def follow_footsteps(self, steps: Sequence[tuple[str, float, float, float]]) -> None:
        """Walk the footstep plan `steps` (side "left" / "right", x, y (m), yaw (rad): absolute
        soles in `map`, in walking order; `Biped.follow`), replacing any plan. While it
        executes, any non-zero command lets it go on (the command itself is not tracked); a
        zero command or a tripped watchdog stops it on its soles (`Biped.step` with capture).
        A standing walker takes the plan up with the first non-zero command (a plan that comes
        while the robot is held waits for the go). Once the plan is done (or a capture stop has
        the walker standing), velocity commands drive it again -- unless the robot is on
        footstep plans (`RobotSpec.command_interface`), which then stands. Raises
        `sim.biped.FootstepPlanError` for a plan the walker refuses (nothing changes),
        `SimConfigError` for the cylinder."""
        b = self.biped
        if b is None:
            raise SimConfigError(
                "follow_footsteps needs the stepping walker: the cylinder has no feet"
            )
        if b.mode == "standing" and b.footstep_status != "executing" and self._stopped():
            b.check_plan(steps)
            self._pending_plan = list(steps)
            return
        self._pending_plan = None
        b.follow(steps)

    def _stopped(self) -> bool:
        """Whether the walker is told to stop: no command, a zero one, or a stale one."""
        return self._tripped(self.start_ns + self._steps * self.step_ns) or self._zero_cmd()

    def _tripped(self, now_ns: int) -> bool:
        """The watchdog: no command yet, or the last one older than its timeout."""
        return self._cmd_ns is None or now_ns - self._cmd_ns > self._watchdog_ns

    def _zero_cmd(self) -> bool:
        """A stop from the controller or the collision monitor."""
        vx, vy, wz = self._cmd
        return abs(vx) + abs(vy) + abs(wz) < 1e-9

    def _walk_step(self) -> None:
        b = self.biped
        assert b is not None
        now_ns = self.start_ns + self._steps * self.step_ns
        tripped = self._tripped(now_ns)
        if tripped and not self._was_tripped and b.mode != "standing":
            self.watchdog_stop = (now_ns, b.stop_prediction())
        self._was_tripped = tripped
        if self._pending_plan is not None and not (tripped or self._zero_cmd()):
            steps, self._pending_plan = self._pending_plan, None
            try:
                b.follow(steps)
            except FootstepPlanError as exc:  # the stance has settled since it was checked
                self.refused_plan = str(exc)
        if b.footstep_status == "executing":
            # A zero command or the watchdog stops the plan on its soles; anything else walks it.
            fs = b.step(self._cmd, capture=tripped or self._zero_cmd())
        else:
            # A tripped watchdog makes a capture stop: no ramp, the footsteps that stop it
            # soonest. A robot on footstep plans never walks by velocity: without a plan to
            # execute it stands (its commands only say go or stop).
            by_velocity = self.config.robot.command_interface == "velocity"
            cmd = self._cmd if by_velocity and not tripped else (0.0, 0.0, 0.0)
            fs = b.step(cmd, capture=tripped)
        self._steps += 1
        if fs is not None:
            self.footsteps.append(
                FootstepEvent(
                    fs.side, fs.x, fs.y, fs.yaw, self.start_ns + self._steps * self.step_ns
                )
            )
            b.footsteps.clear()
        self._pose_robot()
        self._push_out()

    def _near_obstacle(self) -> bool:
        """Whether some part of the robot could touch an obstacle now: the CoM's distance to
        the nearest obstacle (from the field, less its cell's half-diagonal) or person
        against the farthest reach of a part (a sole's corner, or the body's footprint)."""
        b = self.biped
        assert b is not None
        ox, oy = self._field_origin
        res = self._field_res
        i, j = int((b.cy - oy) // res), int((b.cx - ox) // res)
        f = self._field
        if not (0 <= i < len(f) and 0 <= j < len(f[0])):
            return True  # outside the field: check
        r = self.config.robot
        corner = math.hypot(r.envelope.sole_length_m, r.envelope.sole_width_m) / 2
        reach = r.footprint_radius_m
        for foot in b.feet.values():
            reach = max(reach, math.hypot(foot.x - b.cx, foot.y - b.cy) + corner)
        t = b.target
        reach = max(reach, math.hypot(t.x - b.cx, t.y - b.cy) + corner) + 0.05
        mocap = self._data.mocap_pos
        for k, person in enumerate(self.world.people):
            if math.hypot(mocap[k, 0] - b.cx, mocap[k, 1] - b.cy) - person.radius_m < reach:
                return True
        return f[i][j] - res * 0.75 < reach

    @property
    def data(self) -> mujoco.MjData:
        """The MuJoCo state, its kinematics up to date (the stepping walker runs
        `mj_kinematics` only when something reads the bodies: contacts or sensors)."""
        if self._kinematics_stale:
            mujoco.mj_kinematics(self.model, self._data)
            self._kinematics_stale = False
        return self._data

    def _pose_robot(self) -> None:
        """Every part's pose from the biped model, then, wherever a part could touch an
        obstacle, MuJoCo's kinematics and collisions."""
        b = self.biped
        assert b is not None
        feet = self._feet
        poses = b.foot_poses()
        sides: tuple[Side, Side] = ("left", "right")
        for row, side in enumerate(sides):
            f = poses[side]
            feet[row, 0], feet[row, 1], feet[row, 2], feet[row, 3] = f.x, f.y, f.z, f.yaw
        _pose_parts(self._data.qpos, self._qadr, b.cx, b.cy, b.yaw, feet, self._legs)
        self._contacts_possible = self._near_obstacle()
        if self._contacts_possible:
            mujoco.mj_kinematics(self.model, self._data)
            mujoco.mj_collision(self.model, self._data)
            self._kinematics_stale = False
        else:
            self._kinematics_stale = True

    def _push_out(self) -> None:
        """Pelvis or torso inside an obstacle: move the robot (CoM and feet together) back out
        along the deepest contact's normal, so a wall stops the body. The gait's state
        relative to its feet is kept: changing the CoM's velocity instead would leave a
        state the footstep limits cannot capture, and the pendulum would fall."""
        b = self.biped
        assert b is not None
        if not self._contacts_possible:
            return
        d = self._data
        best = None
        for i in range(d.ncon):
            con = d.contact[i]
            g1, g2 = int(con.geom1), int(con.geom2)
            part = self.part_geoms.get(g1) or self.part_geoms.get(g2)
            if part not in ("pelvis", "torso") or con.dist >= 0:
                continue
            if best is None or con.dist < best[0]:
                sign = -1.0 if g1 in self.part_geoms else 1.0  # frame[0:3] points geom1 -> geom2
                best = (float(con.dist), sign * float(con.frame[0]), sign * float(con.frame[1]))
        if best is None:
            return
        depth, nx, ny = -best[0], best[1], best[2]
        n = math.hypot(nx, ny)
        if n < 1e-9:
            return
        b.shift(nx / n * depth, ny / n * depth)

    def walker_state(self) -> WalkerState:
        """The gait, the capture point and what stopping now would take."""
        b = self.biped
        if b is not None:
            pred = b.stop_prediction()
            xi = b.capture_point()
            stance = b.stance if b.mode == "walking" else "double"
            phase = b.k / b.n_step if b.mode == "walking" else 0.0
            sw = b.swing_foot() if b.mode == "walking" else FootPose(0.0, 0.0, 0.0, 0.0)
            return WalkerState(
                "stepping",
                b.mode,
                stance,
                xi[0],
                xi[1],
                pred.distance_m,
                pred.rest_x,
                pred.rest_y,
                phase,
                sw.x,
                sw.y,
                sw.z,
                sw.yaw,
                b.footstep_status,
                b.steps_left,
            )
        p = self.pose()
        # The cylinder's setpoint ramps down at the acceleration limit: v^2 / 2a along v.
        speed = math.hypot(p.vx, p.vy)
        dist = speed * speed / (2 * self.config.robot.max_accel_mps2)
        c, s = math.cos(p.yaw), math.sin(p.yaw)
        ux, uy = (
            ((c * p.vx - s * p.vy) / speed, (s * p.vx + c * p.vy) / speed)
            if speed > 0
            else (0.0, 0.0)
        )
        rx, ry = p.x + ux * dist, p.y + uy * dist
        mode = "walking" if speed > 1e-3 or abs(p.wz) > 1e-3 else "standing"
        return WalkerState("cylinder", mode, "none", rx, ry, dist, rx, ry, 0.0)

    def feet(self) -> dict[Side, FootPose]:
        """Both soles now (stepping walker; empty for the cylinder)."""
        return self.biped.foot_poses() if self.biped is not None else {}

    def feet_clearance(self) -> float:
        """Least planar distance (m) from the soles' outlines to an obstacle (stepping walker;
        +inf for the cylinder, which has no feet)."""
        if self.biped is None:
            return math.inf
        e = self.config.robot.envelope
        pts = [
            sole_outline(f.x, f.y, f.yaw, e.sole_length_m, e.sole_width_m)
            for f in self.biped.foot_poses().values()
        ]
        return float(self.world.distance_to_obstacles(np.concatenate(pts)).min())

    # ------------------------------------------------------------------ state and sensors
    def _yaw(self) -> float:
        return self.biped.yaw if self.biped is not None else float(self._data.qpos[2])

    def pose(self) -> Pose:
        b = self.biped
        if b is not None:
            bvx, bvy = b.body_velocity()
            return Pose(x=b.cx, y=b.cy, yaw=b.yaw, vx=bvx, vy=bvy, wz=b.wz)
        q, v = self._data.qpos, self._data.qvel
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
            math.radians(self.config.robot.mounts.depth.pitch_deg),
            self.pose().yaw,
        )

    def _world_dirs(self, dirs_body: FloatArray) -> FloatArray:
        return rotate_yaw(dirs_body, self._yaw())

    def _cast(
        self,
        caster: RayCaster,
        site: int,
        dirs_body: FloatArray,
        az_body: FloatArray,
        reference: bool = False,
    ) -> FloatArray:
        """Distances along a sensor's fixed body-frame rays from its site (see `RayCaster`):
        the rays turn with the body's heading, so their azimuths are the body-frame ones
        plus the heading, and the caster need not recover them from the directions."""
        origin = self._sensor_origin(site)
        az = az_body + self._yaw()
        dist, _ = caster.cast(self._data, origin, self._world_dirs(dirs_body), reference, az)
        return dist

    def scan_exact(self, reference: bool = False) -> FloatArray:
        """Noise-free 2D ranges (m), float64 (beams,); -1 where nothing lies within range.
        `reference`: cast with one full-range `mj_multiRay` call (same ranges, slower)."""
        return self._cast(
            self.scan_caster, self._lidar_site, self._scan_dirs_body, self._scan_az, reference
        )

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
        dist = self._cast(
            self.cloud_caster, self._cloud_site, self._cloud_dirs_body, self._cloud_az
        )
        n = len(dist)
        noise = self._rng.normal(0.0, c.cloud_noise_m, n) if c.cloud_noise_m else np.zeros(n)
        out = np.empty((n, 3), np.float32)
        kept = lidar_points(self._cloud_dirs_body, dist, noise, c.cloud_range_max_m, out)
        return out[:kept]

    def depth_exact(self) -> FloatArray:
        """Noise-free depth (m, along the optical axis) per pixel, float64 (rows * cols,),
        row-major from the top-left pixel; -1 where no surface lies within range."""
        dist = self._cast(
            self.depth_caster, self._depth_site, self._depth_dirs_body, self._depth_az
        )
        return np.where(dist >= 0, dist / self._depth_norms, -1.0)

    def depth(self) -> npt.NDArray[np.float32]:
        """Depth camera points as float32 (N, 3) in the camera frame (x forward along the
        optical axis, y left, z up), with depth noise; pixels whose depth lies outside
        [depth_range_min_m, depth_range_max_m] give no point, as a real camera reports no
        depth there."""
        c = self.config
        dist = self._cast(
            self.depth_caster, self._depth_site, self._depth_dirs_body, self._depth_az
        )
        n = len(dist)
        noisy = c.depth_noise_m > 0 or c.depth_noise_quad_per_m > 0
        unit = self._rng.normal(0.0, 1.0, n) if noisy else np.zeros(n)
        out = np.empty((n, 3), np.float32)
        kept = depth_points(
            self._depth_rays_cam,
            dist,
            self._depth_norms,
            unit,
            c.depth_noise_m,
            c.depth_noise_quad_per_m,
            c.depth_range_min_m,
            c.depth_range_max_m,
            out,
        )
        return out[:kept]

    def contacts(self) -> list[Contact]:
        """Current contacts between the robot (any part) and obstacles."""
        if not self._contacts_possible:
            return []  # far from every obstacle: the collision pass was skipped
        d = self._data
        parts = self.part_geoms
        out: list[Contact] = []
        for i in range(d.ncon):
            con = d.contact[i]
            g1, g2 = int(con.geom1), int(con.geom2)
            if g1 in parts:
                part, other = parts[g1], g2
            elif g2 in parts:
                part, other = parts[g2], g1
            else:
                continue
            out.append(
                Contact(
                    x=float(con.pos[0]),
                    y=float(con.pos[1]),
                    other=self.model.geom(other).name,
                    depth_m=float(-con.dist),
                    part=part,
                    z=float(con.pos[2]),
                )
            )
        return out

    def clearance(self) -> float:
        """Distance (m) from the robot's centre to the nearest obstacle surface (exact)."""
        p = self.pose()
        return float(self.world.distance_to_obstacles(np.array([[p.x, p.y]]))[0])


@nb.njit(cache=True, nogil=True)
def _knee(
    hx: float,
    hy: float,
    hz: float,
    ax: float,
    ay: float,
    az: float,
    l1: float,
    l2: float,
    fx: float,
    fy: float,
) -> tuple[float, float, float]:
    """Two-link leg: the knee for thigh `l1` and shin `l2` (m) from hip (hx, hy, hz) to ankle
    (ax, ay, az), bent towards the foot's forward direction (fx, fy); a straight leg where
    out of reach."""
    dx, dy, dz = ax - hx, ay - hy, az - hz
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    ux, uy, uz = dx / d, dy / d, dz / d
    d = min(max(d, abs(l1 - l2) + 1e-6), l1 + l2)
    a = (l1 * l1 - l2 * l2 + d * d) / (2 * d)  # along the hip-ankle line
    b = math.sqrt(max(l1 * l1 - a * a, 0.0))  # off it, forward
    dot = fx * ux + fy * uy
    nx, ny, nz = fx - dot * ux, fy - dot * uy, -dot * uz
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    if nn == 0.0:
        nn = 1.0
    return hx + a * ux + b * nx / nn, hy + a * uy + b * ny / nn, hz + a * uz + b * nz / nn


@nb.njit(cache=True, nogil=True)
def _free(
    qpos: FloatArray,
    a: int,
    x: float,
    y: float,
    z: float,
    qw: float,
    qx: float,
    qy: float,
    qz: float,
) -> None:
    qpos[a], qpos[a + 1], qpos[a + 2] = x, y, z
    qpos[a + 3], qpos[a + 4], qpos[a + 5], qpos[a + 6] = qw, qx, qy, qz


@nb.njit(cache=True, nogil=True)
def _segment(
    qpos: FloatArray, a: int, x0: float, y0: float, z0: float, x1: float, y1: float, z1: float
) -> None:
    """Pose a capsule (axis = its body's z) between p0 and p1, p0 the upper end."""
    dx, dy, dz = x0 - x1, y0 - y1, z0 - z1
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    ux, uy, uz = dx / n, dy / n, dz / n
    # The shortest rotation taking +z to u: q = (1 + uz, -uy, ux, 0), normalised; u points
    # up the leg (a capsule is symmetric), far from its singularity at u = -z.
    qn = math.sqrt((1 + uz) ** 2 + uy * uy + ux * ux)
    _free(
        qpos, a, (x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2, (1 + uz) / qn, -uy / qn, ux / qn, 0.0
    )


@nb.njit(cache=True, nogil=True)
def _pose_parts(
    qpos: FloatArray,
    adr: npt.NDArray[np.int64],
    cx: float,
    cy: float,
    yaw: float,
    feet: FloatArray,
    legs: FloatArray,
) -> None:
    """Write the stepping robot's free joints into `qpos`: the robot body (pelvis, torso) at
    the CoM (cx, cy) heading `yaw`; per side (rows of `feet`: left, right; x, y, z of the
    sole's underside, yaw) the sole, and thigh and shin from the hip to the ankle through the
    knee. `legs`: hip height, half hip width, thigh, shin, half sole thickness, ankle height
    (m); `adr`: qpos addresses (robot, then thigh, shin, foot per side). Compiled: this runs
    every physics step."""
    hip_z, half_hip, l1, l2, half_sole, ankle_h = (
        legs[0],
        legs[1],
        legs[2],
        legs[3],
        legs[4],
        legs[5],
    )
    _free(qpos, adr[0], cx, cy, 0.0, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    c, s = math.cos(yaw), math.sin(yaw)
    for row in range(2):
        fx, fy, fz, fyaw = feet[row, 0], feet[row, 1], feet[row, 2], feet[row, 3]
        base = 1 + 3 * row
        _free(
            qpos,
            adr[base + 2],
            fx,
            fy,
            fz + half_sole,
            math.cos(fyaw / 2),
            0.0,
            0.0,
            math.sin(fyaw / 2),
        )
        half = half_hip if row == 0 else -half_hip
        hx, hy = cx - s * half, cy + c * half
        az = fz + ankle_h
        kx, ky, kz = _knee(hx, hy, hip_z, fx, fy, az, l1, l2, math.cos(fyaw), math.sin(fyaw))
        _segment(qpos, adr[base], hx, hy, hip_z, kx, ky, kz)
        _segment(qpos, adr[base + 1], kx, ky, kz, fx, fy, az)
