"""The robot's body and limits: the one place footpath spells them (the `[robot]` table).

`RobotSpec` holds what the robot *is*: its collision footprint, height and mass, the safety
margin the stack keeps around it, the velocity and acceleration limits its walking accepts,
where its sensors are mounted, the parts of the stepping walker's collision envelope and its
stepping limits (how far and how wide a step may reach, how much it may turn, how high a swing
foot rises and what it may step over: the walker and the footstep planner read the same). Its
defaults are Agility Digit's figures. Every process reads it from the `[robot]` table of the
stack file (`services.runtime.config.load_robot`) and derives its own settings from it: the
simulator's collision body, mass, sensor sites and command limits, the mapper's safety
margin and inscribed radius, the controller's footprint and limits, the footprint the
viewers draw. No other module gives these figures a default, so a robot with another
footprint is one edit of the table.

Frames: a mount is given in `base` (x forward, y left, z up) with its origin on the floor
under the body axis, so `z_m` is the height above the floor; a positive `pitch_deg` tilts the
sensor's x axis down (a rotation about base y, as in ROS REP 103).

Pure: msgspec and the standard library only, so every process may import it.
"""

from __future__ import annotations

import math
from typing import Literal

import msgspec


class RobotSpecError(ValueError):
    """Robot figures that cannot describe a real robot (e.g. a margin inside the body)."""


def _check_positive(where: str, **values: float) -> None:
    for name, v in values.items():
        if not (math.isfinite(v) and v > 0.0):
            raise RobotSpecError(f"{where}.{name} must be a positive number, got {v}")


class Mount(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A sensor's pose on the body, in `base` (see the module docstring)."""

    x_m: float = 0.0  # forward of the body axis
    y_m: float = 0.0  # left of the body axis
    z_m: float  # above the floor
    pitch_deg: float = 0.0  # down from level

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "pitch_deg"):
            if not math.isfinite(getattr(self, name)):
                raise RobotSpecError(f"mount {name} must be finite, got {getattr(self, name)}")
        _check_positive("mount", z_m=self.z_m)
        if not -90.0 <= self.pitch_deg <= 90.0:
            raise RobotSpecError(f"mount pitch_deg must be within [-90, 90], got {self.pitch_deg}")


class SensorMounts(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Where Digit carries its sensors."""

    # The 2-D lidar's scan plane: low enough to see desks and chairs.
    lidar: Mount = msgspec.field(default_factory=lambda: Mount(z_m=0.5))
    # The 3-D lidar, a VLP-16 on the head.
    cloud: Mount = msgspec.field(default_factory=lambda: Mount(z_m=1.45))
    # The depth camera on the pelvis, looking forward and down at the ground ahead of the
    # feet (like Digit's RealSense); the mount is its optical centre.
    depth: Mount = msgspec.field(default_factory=lambda: Mount(x_m=0.15, z_m=1.0, pitch_deg=45.0))


class Envelope(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The stepping walker's collision parts: capsules for pelvis, torso and legs, box soles."""

    pelvis_radius_m: float = 0.12  # the pelvis capsule, across the hips
    hip_width_m: float = 0.2  # between the hip joints
    hip_below_com_m: float = 0.05  # the hip joints sit this far below the centre of mass
    torso_radius_m: float = 0.17  # the torso capsule, across the shoulders
    shoulder_half_m: float = 0.08  # half the torso capsule's length: it ends within the body
    shoulder_below_top_m: float = 0.3  # the shoulder line, below the top of the head
    thigh_length_m: float = 0.45
    shin_length_m: float = 0.45
    leg_radius_m: float = 0.06
    ankle_height_m: float = 0.08  # ankle joint above the sole's bottom
    sole_length_m: float = 0.2
    sole_width_m: float = 0.1
    sole_thickness_m: float = 0.04

    def __post_init__(self) -> None:
        _check_positive("envelope", **msgspec.structs.asdict(self))


CommandInterface = Literal["velocity", "footsteps"]


class Stepping(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The stepping limits: what a single step may do, shared by the walker and the footstep
    planner. Offsets are the new sole's centre in the stance sole's frame (x along its yaw)."""

    step_period_s: float = 0.4  # single-support duration of one step
    step_width_m: float = 0.28  # nominal lateral distance between the soles' centres
    step_width_min_m: float = 0.14  # the feet never come closer (or cross): wider than a sole
    step_width_max_m: float = 0.5
    step_length_max_m: float = 0.45  # forward reach of a step from the stance foot
    step_length_back_m: float = 0.35  # backward reach
    turn_per_step_max_rad: float = 0.4  # the swing foot turns at most this much per step
    swing_apex_m: float = 0.1  # swing-foot height at mid-swing (sole bottom above the floor)
    # Anything up to this high may be stepped over (never stepped on); anything taller is an
    # obstacle for the soles and the body alike. A step of a footstep plan swings its sole at
    # `step_over_apex_m`, higher by the footstep planner's swing clearance.
    step_over_height_m: float = 0.1
    step_over_apex_m: float = 0.12
    sole_margin_m: float = 0.03  # the least gap kept between a planted sole and any obstacle

    def __post_init__(self) -> None:
        _check_positive("stepping", **msgspec.structs.asdict(self))
        if self.step_over_apex_m <= self.step_over_height_m:
            raise RobotSpecError(
                f"stepping.step_over_apex_m={self.step_over_apex_m} must be above "
                f"stepping.step_over_height_m={self.step_over_height_m}: the swing clears what "
                "it steps over"
            )
        if not self.step_width_min_m < self.step_width_m < self.step_width_max_m:
            raise RobotSpecError(
                "stepping widths must satisfy step_width_min_m < step_width_m < "
                f"step_width_max_m, got {self.step_width_min_m}, {self.step_width_m}, "
                f"{self.step_width_max_m}"
            )


class RobotSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The `[robot]` table: Digit's body, margin, limits and sensor mounts (SI units)."""

    footprint_radius_m: float = 0.25  # the body's collision radius about its axis
    height_m: float = 1.6
    mass_kg: float = 48.0
    # The clearance the stack keeps from the robot's centre to any obstacle (Table 4.1's
    # margin): wider than the body, so a tracking error does not make a touch.
    safety_margin_m: float = 0.35
    # Body-frame velocity limits of the walking command (Digit's `action-move`).
    max_vx_mps: float = 1.0  # forward
    max_vx_reverse_mps: float = 0.5  # backward
    max_vy_mps: float = 0.3  # sideways, either way
    max_wz_radps: float = 0.8  # turning, either way
    # How fast the gait can change speed: linear (each body axis) and yaw.
    max_accel_mps2: float = 1.0
    max_yaw_accel_radps2: float = 2.0
    # How the walker is driven: by body-frame velocity commands (Digit's `action-move`; the
    # walker places its own feet, so nothing may be stepped over and every obstacle is one for
    # the centre of mass), or by footstep plans (Digit's research controllers take footstep
    # targets; the soles may cross what is lower than `stepping.step_over_height_m`). The
    # mapper prices steppable cells, the planner plans from the feet, the controller streams
    # the plan and the simulator's walker lands on it, all from this one setting.
    command_interface: CommandInterface = "velocity"
    mounts: SensorMounts = msgspec.field(default_factory=SensorMounts)
    envelope: Envelope = msgspec.field(default_factory=Envelope)
    stepping: Stepping = msgspec.field(default_factory=Stepping)

    def __post_init__(self) -> None:
        _check_positive(
            "robot",
            footprint_radius_m=self.footprint_radius_m,
            height_m=self.height_m,
            mass_kg=self.mass_kg,
            safety_margin_m=self.safety_margin_m,
            max_vx_mps=self.max_vx_mps,
            max_vy_mps=self.max_vy_mps,
            max_wz_radps=self.max_wz_radps,
            max_accel_mps2=self.max_accel_mps2,
            max_yaw_accel_radps2=self.max_yaw_accel_radps2,
        )
        if not (math.isfinite(self.max_vx_reverse_mps) and self.max_vx_reverse_mps >= 0.0):
            raise RobotSpecError(
                f"robot.max_vx_reverse_mps must be a number >= 0, got {self.max_vx_reverse_mps}"
            )
        # The margin is measured from the robot's centre: below the body's radius it would let
        # the body itself overlap an obstacle.
        if self.safety_margin_m < self.footprint_radius_m:
            raise RobotSpecError(
                f"robot.safety_margin_m={self.safety_margin_m} is below "
                f"robot.footprint_radius_m={self.footprint_radius_m}: the margin is measured "
                "from the robot's centre and must hold the whole body"
            )
        # Side by side at the least width, two soles must not overlap.
        if self.envelope.sole_width_m >= self.stepping.step_width_min_m:
            raise RobotSpecError(
                f"robot.envelope.sole_width_m={self.envelope.sole_width_m} is not below "
                f"robot.stepping.step_width_min_m={self.stepping.step_width_min_m}: the soles "
                "would overlap"
            )
        for name in ("lidar", "cloud", "depth"):
            m: Mount = getattr(self.mounts, name)
            if m.z_m > self.height_m:
                raise RobotSpecError(
                    f"robot.mounts.{name}.z_m={m.z_m} is above robot.height_m={self.height_m}"
                )


DIGIT = RobotSpec()  # the defaults: Agility Digit as footpath models it
