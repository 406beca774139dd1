"""The `[robot]` table: one place for the robot's figures, and every service derives from it."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
import pytest

from proto.robot import DIGIT, Mount, RobotSpec, RobotSpecError
from services.controller.follower import Follower
from services.controller.gate import CostLookup, lookahead_scale
from services.controller.geometry import Pose, Twist
from services.controller.node import ControllerConfig
from services.mapper.node import MapperConfig
from services.runtime.config import DEFAULT_STACK, ConfigError, load_config, load_robot
from services.runtime.service import load_all, standard_parser
from services.stack.stackfile import load_stack
from services.viz.node import VizConfig
from sim.core import SimConfig, Simulator
from sim.node import SimNodeConfig
from tests.support import open_field


def configs(stack: Path | None, *overrides: str) -> dict[str, object]:
    """Every robot-reading service's config as its process would load it."""
    argv = [
        *(["--config", str(stack)] if stack else []),
        *(a for o in overrides for a in ("--set", o)),
    ]
    out: dict[str, object] = {}
    for name, tp in (
        ("sim", SimNodeConfig),
        ("mapper", MapperConfig),
        ("controller", ControllerConfig),
        ("viz", VizConfig),
    ):
        cfg, _ = load_all(name, tp, standard_parser(name, "").parse_args(argv))
        out[name] = cfg
    return out


def robot_geom_size(cfg: SimConfig) -> tuple[float, float]:
    """The cylinder walker's body as MuJoCo builds it from `cfg`: radius and full height."""
    sim = Simulator(open_field(), msgspec.structs.replace(cfg, walker="cylinder"))
    size = sim.model.geom("robot").size
    return float(size[0]), float(2 * size[1])


def gate_sees_wall(cfg: ControllerConfig, clearance_m: float) -> bool:
    """Whether the controller's gate stops a sidestep along a wall `clearance_m` away."""
    data = np.zeros((100, 120), dtype=np.uint8)
    data[:, 60:] = 254  # lethal from x = 3 m on
    costs = CostLookup(data, 0.05)
    f = Follower(cfg.follower())
    pose = Pose(3.0 - clearance_m, 2.5, 0.0)
    return lookahead_scale(pose, Twist(0.0, 0.2, 0.0), costs, f.cfg.gate, f.cfg.robot) < 1.0


def variant(tmp_path: Path, **robot: float) -> Path:
    """deploy/stack.toml with these values edited in its [robot] table (and nothing else)."""
    lines, section = [], ""
    for line in DEFAULT_STACK.read_text().splitlines():
        if line.startswith("["):
            section = line.strip()
        key = line.split("=", 1)[0].strip()
        edit = section == "[robot]" and key in robot
        lines.append(f"{key} = {robot.pop(key)}" if edit else line)
    assert not robot, f"not in the stack's [robot] table: {robot}"
    out = tmp_path / "stack.toml"
    out.write_text("\n".join(lines) + "\n")
    return out


def test_the_stack_file_describes_digit_as_the_code_does() -> None:
    assert load_robot(DEFAULT_STACK) == DIGIT
    assert load_stack().tables["robot"]["footprint_radius_m"] == DIGIT.footprint_radius_m


def test_every_service_uses_the_table_defaults() -> None:
    cfgs = configs(DEFAULT_STACK)
    sim = cfgs["sim"]
    assert isinstance(sim, SimNodeConfig) and sim.robot == DIGIT
    assert robot_geom_size(sim) == pytest.approx((DIGIT.footprint_radius_m, DIGIT.height_m))
    built = Simulator(open_field(), msgspec.structs.replace(sim, walker="cylinder"))
    assert built.model.body("robot").mass[0] == pytest.approx(DIGIT.mass_kg)
    assert built.clamp(9.0, 9.0, 9.0) == (DIGIT.max_vx_mps, DIGIT.max_vy_mps, DIGIT.max_wz_radps)
    assert built.model.site("depth").pos.tolist() == pytest.approx(
        [DIGIT.mounts.depth.x_m, DIGIT.mounts.depth.y_m, DIGIT.mounts.depth.z_m]
    )
    # The default walker, the biped, is built from the table's envelope.
    assert sim.walker == "stepping"
    biped = Simulator(open_field(), sim)
    e = DIGIT.envelope
    assert biped.model.geom("left_foot").size.tolist() == pytest.approx(
        [e.sole_length_m / 2, e.sole_width_m / 2, e.sole_thickness_m / 2]
    )
    assert biped.model.geom("pelvis").size[0] == pytest.approx(e.pelvis_radius_m)
    assert biped.model.geom("right_shin").size.tolist()[:2] == pytest.approx(
        [e.leg_radius_m, e.shin_length_m / 2]
    )
    mapper = cfgs["mapper"]
    assert isinstance(mapper, MapperConfig)
    for live in (True, False):
        s = mapper.safety(live)
        assert (s.margin_m, s.inscribed_radius_m) == (
            DIGIT.safety_margin_m,
            DIGIT.footprint_radius_m,
        )
    controller = cfgs["controller"]
    assert isinstance(controller, ControllerConfig)
    assert controller.follower().robot == DIGIT
    viz = cfgs["viz"]
    assert isinstance(viz, VizConfig) and viz.robot == DIGIT
    assert mapper.band_top_m() == 1.65  # the voxel band reaches one voxel over the head


def test_a_taller_robot_maps_a_taller_band(tmp_path: Path) -> None:
    mapper = configs(variant(tmp_path, height_m=1.72))["mapper"]
    assert isinstance(mapper, MapperConfig)
    # 1.72 m and one 5 cm voxel more, in whole voxels above the band's 5 cm floor.
    assert mapper.band_top_m() == pytest.approx(1.80)


def test_another_footprint_is_one_table_edit(tmp_path: Path) -> None:
    stack = variant(tmp_path, footprint_radius_m=0.30, safety_margin_m=0.45)
    want = (0.30, 0.45)
    cfgs = configs(stack)
    sim, mapper, controller, viz = (cfgs[n] for n in ("sim", "mapper", "controller", "viz"))
    assert isinstance(sim, SimNodeConfig)
    assert isinstance(mapper, MapperConfig)
    assert isinstance(controller, ControllerConfig)
    assert isinstance(viz, VizConfig)
    assert robot_geom_size(sim)[0] == pytest.approx(0.30)
    s = mapper.safety(live=True)
    assert (s.inscribed_radius_m, s.margin_m) == want
    assert (controller.robot.footprint_radius_m, controller.robot.safety_margin_m) == want
    assert viz.robot.footprint_radius_m == 0.30
    # The gate's footprint follows: a wall 0.28 m from the centre is clear for Digit, not here.
    assert gate_sees_wall(controller, 0.28)
    digit = configs(DEFAULT_STACK)["controller"]
    assert isinstance(digit, ControllerConfig) and not gate_sees_wall(digit, 0.28)
    # Everything else in the table stays Digit's.
    d = DIGIT
    assert (
        msgspec.structs.replace(
            sim.robot, footprint_radius_m=d.footprint_radius_m, safety_margin_m=d.safety_margin_m
        )
        == d
    )


def test_set_overrides_the_robot_for_every_service() -> None:
    cfgs = configs(DEFAULT_STACK, "robot.height_m=1.7", "robot.mounts.depth.z_m=1.1")
    for cfg in cfgs.values():
        robot = cfg.robot  # type: ignore[attr-defined]
        assert robot.height_m == 1.7
        # A nested table merges over Digit's: the camera moves up and keeps its pitch.
        assert robot.mounts.depth == Mount(x_m=0.15, z_m=1.1, pitch_deg=45.0)
    sim = cfgs["sim"]
    assert isinstance(sim, SimNodeConfig)
    assert robot_geom_size(sim)[1] == pytest.approx(1.7)


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ("safety_margin_m = 0.2", r"safety_margin_m=0.2 is below robot.footprint_radius_m=0.25"),
        ("height_m = -1.6", r"height_m must be a positive number, got -1.6"),
        ("mass_kg = 0.0", r"mass_kg must be a positive number"),
        ("max_wz_radps = nan", r"max_wz_radps must be a positive number"),
        ("bogus_m = 1.0", r"unknown field `bogus_m`"),
        ('height_m = "tall"', r"Expected `float`, got `str`"),
        ("[robot.mounts.cloud]\nz_m = 2.0", r"mounts.cloud.z_m=2.0 is above robot.height_m"),
        ("[robot.mounts.lidar]\npitch_deg = 120.0", r"pitch_deg must be within"),
    ],
)
def test_a_bad_table_is_a_clear_config_error(tmp_path: Path, table: str, match: str) -> None:
    f = tmp_path / "stack.toml"
    f.write_text(f"[robot]\n{table}\n")
    with pytest.raises(ConfigError, match=match) as err:
        load_robot(f)
    assert "[robot]" in str(err.value)  # the message names the table
    # A service refuses to start on it; the stack refuses to launch it.
    with pytest.raises(ConfigError, match=match):
        load_config(MapperConfig, f, table="mapper")


def test_a_bad_table_stops_the_launch(tmp_path: Path) -> None:
    stack = variant(tmp_path, safety_margin_m=0.1)
    with pytest.raises(ConfigError, match="safety_margin_m"):
        load_stack(stack)


def test_robot_figures_cannot_be_spelled_in_a_service_table(tmp_path: Path) -> None:
    f = tmp_path / "stack.toml"
    f.write_text("[mapper.robot]\nfootprint_radius_m = 0.3\n")
    with pytest.raises(ConfigError, match=r"\[mapper\] sets 'robot'.*\[robot\] table"):
        load_config(MapperConfig, f, table="mapper")
    # The old per-service copies are gone: a stale file fails loudly, not silently.
    f.write_text("[mapper]\nmargin_m = 0.35\n")
    with pytest.raises(ConfigError, match="unknown field `margin_m`"):
        load_config(MapperConfig, f, table="mapper")
    f.write_text("[controller.gate]\nfootprint_radius_m = 0.25\n")
    with pytest.raises(ConfigError, match="unknown field `footprint_radius_m`"):
        load_config(ControllerConfig, f, table="controller")


def test_spec_checks_hold_when_built_in_code() -> None:
    with pytest.raises(RobotSpecError, match="safety_margin_m"):
        RobotSpec(footprint_radius_m=0.4)
    with pytest.raises(RobotSpecError, match="z_m"):
        Mount(z_m=0.0)
    assert RobotSpec(footprint_radius_m=0.3, safety_margin_m=0.45).height_m == DIGIT.height_m
