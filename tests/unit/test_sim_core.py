"""The simulator core with real MuJoCo: walking, walls, watchdog, limits, sway, lidars, repeats.

Both walkers: `cylinder` (planar servos) and `stepping` (the biped on feet); tests of what
only one of them does name it."""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import mujoco
import numpy as np
import pytest

from sim import rays
from sim.core import Contact, SimConfig, SimConfigError, Simulator, WalkerKind
from sim.walker import GotoTarget, GotoWalker
from sim.world import World, load_world, parse_world
from tests.support import open_field

ROOM = """
[robot]
x = 0.0
y = 0.0
[[wall]]
name = "east"
start = [4.0, -3.0]
end = [4.0, 3.0]
thickness = 0.2
[[wall]]
name = "west"
start = [-2.0, -3.0]
end = [-2.0, 3.0]
thickness = 0.2
[[wall]]
name = "north"
start = [-2.0, 3.0]
end = [4.0, 3.0]
thickness = 0.2
[[wall]]
name = "south"
start = [-2.0, -3.0]
end = [4.0, -3.0]
thickness = 0.2
"""
# Inner faces of the room: x = -1.9 .. 3.9, y = -2.9 .. 2.9.


def room() -> World:
    return parse_world(ROOM, "room.toml")


def run(sim: Simulator, cmd: tuple[float, float, float], seconds: float) -> None:
    for _ in range(round(seconds / sim.config.control_period_s)):
        sim.step(*cmd)


CYLINDER = SimConfig(walker="cylinder")
STEPPING = SimConfig(walker="stepping")
WALKERS = pytest.mark.parametrize("kind", ["cylinder", "stepping"])


def test_straight_walk_reaches_the_expected_distance() -> None:
    cfg = CYLINDER
    sim = Simulator(open_field(), cfg, start=(0.0, 0.0, math.pi / 2))
    v, T = 0.6, 10.0
    run(sim, (v, 0.0, 0.0), T)
    p = sim.pose()
    # Body-frame forward at yaw 90° is +y. Ramp-up at the acceleration limit costs v²/2a.
    expected = v * T - v**2 / (2 * cfg.robot.max_accel_mps2)
    assert p.y == pytest.approx(expected, rel=0.03)
    assert abs(p.x) < 2 * cfg.sway_amplitude_m + 0.01  # sway is lateral and zero-mean
    assert p.vx == pytest.approx(v, abs=0.02)
    assert sim.time_ns == round(T * 1e9)


def test_walk_into_a_wall_stops_at_the_wall_and_reports_contacts() -> None:
    cfg = CYLINDER
    sim = Simulator(room(), cfg)
    touched: set[str] = set()
    for _ in range(160):  # 8 s at full speed toward the east wall, 3.9 m away
        sim.step(1.0, 0.0, 0.0)
        touched |= {c.other for c in sim.contacts()}
    p = sim.pose()
    face = 3.9
    assert p.x == pytest.approx(
        face - cfg.robot.footprint_radius_m, abs=0.02
    )  # pressed against it, not through
    assert "east" in touched
    assert sim.clearance() > cfg.robot.footprint_radius_m - 0.02
    assert abs(p.vx) < 0.05


def test_watchdog_stops_the_robot_half_a_second_after_the_last_command() -> None:
    cfg = SimConfig(walker="cylinder", sway_amplitude_m=0.0)
    sim = Simulator(open_field(), cfg)
    run(sim, (0.8, 0.0, 0.0), 2.0)
    sim.step_period()  # no new command from here on
    for _ in range(6):
        sim.step_period()
    assert not sim.watchdog_tripped  # 0.35 s since the last command: still walking
    assert sim.pose().vx > 0.7
    for _ in range(40):
        sim.step_period()
    assert sim.watchdog_tripped and sim.command == (0.0, 0.0, 0.0)
    x_stop = sim.pose().x
    run_idle = [sim.step_period().x for _ in range(10)]
    assert abs(sim.pose().vx) < 1e-3
    assert max(run_idle) - x_stop < 1e-3


def test_commands_are_clamped_and_speed_changes_are_rate_limited() -> None:
    cfg = SimConfig(walker="cylinder", sway_amplitude_m=0.0)
    sim = Simulator(open_field(), cfg)
    assert sim.set_command(5.0, -2.0, 3.0) == (
        cfg.robot.max_vx_mps,
        -cfg.robot.max_vy_mps,
        cfg.robot.max_wz_radps,
    )
    assert sim.clamp(-3.0, 0.0, -9.0) == (
        -cfg.robot.max_vx_reverse_mps,
        0.0,
        -cfg.robot.max_wz_radps,
    )
    p = sim.step(1.0, 0.0, 0.8)  # one 50 ms period
    assert p.vx <= cfg.robot.max_accel_mps2 * 0.05 + 1e-6  # cannot reach 1 m/s at once
    assert p.wz <= cfg.robot.max_yaw_accel_radps2 * 0.05 + 1e-6  # cannot turn instantly
    run(sim, (1.0, 0.0, 0.8), 2.0)
    assert sim.pose().vx == pytest.approx(1.0, abs=0.02)
    assert sim.pose().wz == pytest.approx(0.8, abs=0.02)
    with pytest.raises(ValueError):
        sim.set_command(float("nan"), 0.0, 0.0)


def test_gait_sway_wobbles_a_few_centimetres_at_the_configured_frequency() -> None:
    cfg = SimConfig(walker="cylinder", sway_amplitude_m=0.03, sway_frequency_hz=1.5)
    sim = Simulator(open_field(), cfg)
    run(sim, (0.5, 0.0, 0.0), 2.0)  # let the sway fade in
    ys = []
    for _ in range(400):  # 8 s, sampled every 20 ms
        sim.set_command(0.5, 0.0, 0.0)
        sim.advance(20_000_000)
        ys.append(sim.pose().y)
    y = np.array(ys) - np.mean(ys)
    assert 0.04 < np.ptp(y) < 0.08  # ~2 x 3 cm peak to peak
    spectrum = np.abs(np.fft.rfft(y))
    freqs = np.fft.rfftfreq(len(y), d=0.02)
    assert freqs[np.argmax(spectrum)] == pytest.approx(1.5, abs=0.15)
    still = Simulator(open_field(), SimConfig(walker="cylinder", sway_amplitude_m=0.0))
    run(still, (0.5, 0.0, 0.0), 4.0)
    assert abs(still.pose().y) < 1e-6


def _room_ranges(x: float, y: float, angles: np.ndarray) -> np.ndarray:
    """Exact distance from (x, y) along each angle to the inner faces of ROOM."""
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (3.9 - x) / c, np.where(c < 0, (-1.9 - x) / c, np.inf))
        ty = np.where(s > 0, (2.9 - y) / s, np.where(s < 0, (-2.9 - y) / s, np.inf))
    return np.minimum(tx, ty)


@WALKERS
@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0])
def test_scan_of_a_known_room_matches_its_geometry(yaw: float, kind: WalkerKind) -> None:
    cfg = msgspec.structs.replace(SimConfig(lidar_noise_m=0.01), walker=kind)
    sim = Simulator(room(), cfg, start=(0.5, -0.4, yaw))
    ranges = sim.scan().astype(np.float64)
    assert ranges.shape == (360,)
    x, y, _, lyaw = sim.lidar_pose()
    expected = _room_ranges(x, y, sim.scan_angles + lyaw)
    err = ranges - expected
    assert np.abs(err).max() < 5 * cfg.lidar_noise_m
    assert abs(err.mean()) < 0.003
    assert 0.005 < err.std() < 0.015  # the noise is there, with the configured spread
    # Beam 180 points straight ahead (sensor angle 0).
    assert sim.scan_angles[180] == pytest.approx(0.0)


def test_out_of_range_beams_are_inf() -> None:
    sim = Simulator(open_field(), SimConfig(lidar_range_max_m=20.0))
    assert np.isinf(sim.scan()).all()


@pytest.mark.parametrize(
    "pose", [(1.5, 1.5, 0.8), (15.0, 15.0, 0.3), (8.0, 22.0, -2.0), (29.5, 4.0, 3.0)]
)
def test_compiled_ray_casting_equals_one_full_range_call(pose: tuple[float, float, float]) -> None:
    sim = Simulator(load_world("forest"), SimConfig(), start=pose)
    assert sim.scan_caster.compiled and sim.cloud_caster.compiled
    fast = sim.scan_exact()
    reference = sim.scan_exact(reference=True)
    assert np.array_equal(fast, reference)
    assert (fast > 0).sum() > 50  # the forest is seen
    origin = sim._sensor_origin(sim._cloud_site)
    dirs = sim._world_dirs(sim._cloud_dirs_body)
    d1, g1 = sim.cloud_caster.cast(sim.data, origin, dirs)
    d2, g2 = sim.cloud_caster.cast(sim.data, origin, dirs, reference=True)
    assert np.array_equal(d1, d2) and np.array_equal(g1, g2)
    assert (g1 == sim.model.geom("floor").id).sum() > 100


@pytest.mark.parametrize("world_name", ["forest", "warehouse", "storeroom"])
def test_compiled_casting_equals_mujoco_for_rays_in_every_direction(world_name: str) -> None:
    """Whole casts of random rays over the sphere (steep up and down, grazing obstacle tops
    and the floor) from random points high and low: the compiled caster, with the azimuths
    taken from the rays or given, returns what one `mj_multiRay` call does."""
    world = load_world(world_name)
    xmin, ymin, xmax, ymax = world.bounds()
    sim = Simulator(world, SimConfig(), start=world.start)
    rng = np.random.default_rng(3)
    caster = sim.cloud_caster  # obstacles and the floor
    for _ in range(12):
        origin = np.array(
            [rng.uniform(xmin, xmax), rng.uniform(ymin, ymax), rng.choice([0.02, 0.3, 1.0, 2.5])]
        )
        dirs = rng.normal(size=(1500, 3))
        dirs[::5, 2] *= 0.01  # nearly level
        dirs /= np.linalg.norm(dirs, axis=1)[:, None]
        ref = caster.cast(sim.data, origin, dirs, reference=True)
        az = np.arctan2(dirs[:, 1], dirs[:, 0]) + 2 * math.pi * rng.integers(-2, 3, len(dirs))
        for got in (
            caster.cast(sim.data, origin, dirs),
            caster.cast(sim.data, origin, dirs, azimuth=az),
        ):
            assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
        assert (ref[1] >= 0).sum() > 300


def test_ray_geom_kernel_gives_mujocos_doubles_for_random_rays() -> None:
    """The compiled box and cylinder tests against `mju_rayGeom`, bit for bit: tilted and
    yawed geoms, level and sloping rays, origins inside and outside."""
    rng = np.random.default_rng(11)
    types = (
        (rays.KIND_BOX, mujoco.mjtGeom.mjGEOM_BOX),
        (rays.KIND_CYLINDER, mujoco.mjtGeom.mjGEOM_CYLINDER),
    )
    for kind, geom_type in types:
        hits = 0
        for i in range(3000):
            pos = rng.uniform(-3, 3, 3)
            size = rng.uniform(0.05, 2.0, 3)
            quat = rng.normal(size=4) if i % 3 == 0 else np.array([1.0, 0, 0, rng.uniform(-1, 1)])
            mat = np.empty(9)
            mujoco.mju_quat2Mat(mat, quat / np.linalg.norm(quat))
            pnt = rng.uniform(-3, 3, 3)
            # Mostly aimed near the geom (grazing its edges too), some anywhere.
            vec = pos + rng.uniform(-1.2, 1.2, 3) * size - pnt if i % 4 else rng.normal(size=3)
            if i % 2:
                vec[2] = 0.0
            vec /= np.linalg.norm(vec)
            ref = mujoco.mju_rayGeom(pos, mat, size, pnt, vec, geom_type)
            assert rays._ray_geom(kind, pos, mat, size, pnt, vec) == ref, (kind, i)
            hits += ref >= 0
        assert hits > 600  # enough of them hit


def test_ray_box_top_face_shortcut_gives_mujocos_doubles() -> None:
    """Unrotated boxes (the floor, desks) under rays from above going down, aimed all over the
    top face and across its edges and corners: the closed-form top-face hit equals
    `mju_rayGeom`, bit for bit, and misses stay misses."""
    rng = np.random.default_rng(12)
    mat = np.eye(3).reshape(-1)
    hits = edge = 0
    for i in range(6000):
        pos = rng.uniform(-3, 3, 3)
        size = rng.choice([rng.uniform(0.01, 0.05, 3), rng.uniform(0.05, 15.0, 3)])
        pnt = pos + rng.uniform(-2, 2, 3) * size
        pnt[2] = pos[2] + size[2] * (1 + rng.choice([1e-12, 1e-3, 0.5, 20.0]))
        # Aim at the top face, its edges (within a relative 1e-6 and beyond) and outside it.
        aim = rng.choice([0.5, 1 - 1e-7, 1 - 1e-6, 1.0, 1 + 1e-9, 1.3])
        target = pos + np.array([*(rng.choice([-1, 1], 2) * rng.uniform(0, aim, 2)), 1.0]) * size
        if i % 3 == 0:  # exactly onto an edge or a corner
            target[:2] = pos[:2] + rng.choice([-1, 1], 2) * size[:2] * [aim, rng.choice([aim, 0.3])]
        vec = target - pnt
        vec /= np.linalg.norm(vec)
        ref = mujoco.mju_rayGeom(pos, mat, size, pnt, vec, mujoco.mjtGeom.mjGEOM_BOX)
        assert rays._ray_geom(rays.KIND_BOX, pos, mat, size, pnt, vec) == ref, i
        hits += ref >= 0
        edge += aim != 0.5
    assert hits > 2000 and edge > 3000


def test_compiled_ray_casting_is_exact_outside_the_world_and_across_the_back_azimuth() -> None:
    """Sensors outside the obstacles' bounds still see the floor (the floor body has no
    bounding volume to skip), and obstacles straddling azimuth ±pi are found."""
    world = load_world("office")
    xmin, ymin, xmax, ymax = world.bounds()
    for x, y, yaw in [(xmax + 2.0, ymin - 1.5, 0.3), (xmin - 3.0, (ymin + ymax) / 2, 0.0)]:
        sim = Simulator(world, SimConfig(), start=(x, y, yaw))
        for caster, site, body in (
            (sim.scan_caster, sim._lidar_site, sim._scan_dirs_body),
            (sim.cloud_caster, sim._cloud_site, sim._cloud_dirs_body),
        ):
            origin = sim._sensor_origin(site)
            dirs = sim._world_dirs(body)
            d1, g1 = caster.cast(sim.data, origin, dirs)
            d2, g2 = caster.cast(sim.data, origin, dirs, reference=True)
            assert np.array_equal(d1, d2) and np.array_equal(g1, g2)
            assert (d1 > 0).sum() > 20
    # From the west, outside, the whole office lies around azimuth 0; from the east around pi.
    sim = Simulator(world, SimConfig(), start=(xmax + 1.0, (ymin + ymax) / 2, 0.0))
    d = sim.scan_exact()
    assert np.array_equal(d, sim.scan_exact(reference=True))
    assert (d[np.abs(sim.scan_angles) > 3.0] > 0).any()  # beams near ±pi hit the east wall


BIG_ROOM = ROOM.replace("4.0", "10.0").replace("-2.0", "-10.0").replace("3.0", "10.0")
# Inner faces: x, y = -9.9 .. 9.9 (far enough for the downward channels to reach the floor).


def _big_room_ranges(x: float, y: float, angles: np.ndarray) -> np.ndarray:
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (9.9 - x) / c, np.where(c < 0, (-9.9 - x) / c, np.inf))
        ty = np.where(s > 0, (9.9 - y) / s, np.where(s < 0, (-9.9 - y) / s, np.inf))
    return np.minimum(tx, ty)


def test_cloud_has_floor_returns_that_a_height_band_removes() -> None:
    cfg = SimConfig(cloud_noise_m=0.01)
    sim = Simulator(parse_world(BIG_ROOM, "big.toml"), cfg, start=(1.0, -2.0, 0.3))
    pts = sim.cloud()
    assert pts.dtype == np.float32 and pts.shape[1] == 3
    x, y, z, yaw = sim.cloud_pose()
    assert z == pytest.approx(cfg.robot.mounts.cloud.z_m)
    z_world = pts[:, 2] + z  # the sensor is level: only a height offset
    floor = np.abs(z_world) < 0.05
    assert floor.sum() > 200  # the downward channels hit the floor
    band = (z_world > 0.1) & (z_world < 2.0)
    assert not (band & floor).any()
    kept = pts[band]
    assert len(kept) > 1000  # the walls stay
    # Kept points lie on the walls: their horizontal distance matches the room geometry.
    az = np.arctan2(kept[:, 1], kept[:, 0]) + yaw
    horiz = np.hypot(kept[:, 0], kept[:, 1])
    assert np.abs(horiz - _big_room_ranges(x, y, az)).max() < 0.06
    # The floor points too: 16 channels over ±15° from 1.45 m reach the floor 5.4 m out.
    assert np.hypot(pts[floor, 0], pts[floor, 1]).min() > 5.0


@WALKERS
def test_same_commands_give_bit_identical_runs(kind: WalkerKind) -> None:
    def trajectory() -> tuple[np.ndarray, np.ndarray, np.ndarray, list[object]]:
        sim = Simulator(load_world("office"), SimConfig(seed=7, walker=kind))
        poses, scans, qpos = [], [], []
        for k in range(120):
            p = sim.step(0.6, 0.1 * math.sin(k / 9), 0.5 * math.cos(k / 13))
            poses.append(p)
            qpos.append(sim.data.qpos.copy())
            if k % 2 == 0:
                scans.append(sim.scan())
        for _ in range(30):  # and a watchdog stop
            sim.step_period()
        return np.array(poses), np.array(scans), np.array(qpos), [*sim.footsteps, sim.contacts()]

    (p1, s1, q1, f1), (p2, s2, q2, f2) = trajectory(), trajectory()
    assert p1.tobytes() == p2.tobytes()
    assert s1.tobytes() == s2.tobytes()
    assert q1.tobytes() == q2.tobytes()
    assert f1 == f2
    if kind == "stepping":
        assert len(f1) > 10


def test_bad_periods_are_rejected() -> None:
    with pytest.raises(SimConfigError, match="whole number"):
        Simulator(open_field(), SimConfig(timestep_s=0.003, control_period_s=0.05))


@WALKERS
def test_goto_walker_reaches_the_target_in_a_straight_line(kind: WalkerKind) -> None:
    sim = Simulator(room(), SimConfig(walker=kind))
    walker = GotoWalker()
    walker.start(GotoTarget("g1", 3.0, 2.0, math.pi, 0.1, 0.1))
    worst_cross = 0.0
    for _ in range(60 * 20):
        cmd = walker.update(sim.pose(), sim.time_ns)
        if cmd is None:
            break
        sim.step(*cmd)
        worst_cross = max(worst_cross, abs(walker.cross_track_m))
    assert walker.state == "reached", walker.message
    p = sim.pose()
    assert math.hypot(p.x - 3.0, p.y - 2.0) <= 0.1 + 0.05
    assert abs(math.remainder(p.yaw - math.pi, 2 * math.pi)) <= 0.1
    assert worst_cross < 0.15  # straight line, give or take the sway


@WALKERS
def test_goto_walker_reports_blocked_at_a_wall(kind: WalkerKind) -> None:
    sim = Simulator(room(), SimConfig(walker=kind))
    walker = GotoWalker()
    walker.start(GotoTarget("g2", 6.0, 0.0, None, 0.2, 0.2))  # beyond the east wall
    for _ in range(60 * 20):
        cmd = walker.update(sim.pose(), sim.time_ns)
        if cmd is None:
            break
        sim.step(*cmd)
    assert walker.state == "blocked"
    # Stopped short of the wall by the body: the cylinder's 0.25 m radius, the biped's
    # shoulders (0.17 m deep) or its feet.
    assert sim.pose().x < 3.9 - (0.2 if kind == "cylinder" else 0.1)


def test_compiled_ray_casting_is_exact_in_a_map_world_of_boxes(shared_data: Path) -> None:
    """A real ROS map: thousands of wall boxes, rays from random free spots."""
    world = load_world(shared_data / "rosmaps" / "nav2_warehouse" / "map.yaml")
    assert world.obstacle_count > 1000
    rng = np.random.default_rng(5)
    xmin, ymin, xmax, ymax = world.bounds()
    pts = rng.uniform([xmin, ymin], [xmax, ymax], size=(400, 2))
    free = pts[world.distance_to_obstacles(pts) > 0.3][:4]
    assert len(free) == 4
    for x, y in free:
        sim = Simulator(world, SimConfig(), start=(float(x), float(y), float(rng.uniform(-3, 3))))
        fast, reference = sim.scan_exact(), sim.scan_exact(reference=True)
        assert np.array_equal(fast, reference)
        assert (fast > 0).sum() > 100


@WALKERS
def test_place_puts_the_robot_at_rest_anywhere(kind: WalkerKind) -> None:
    sim = Simulator(room(), SimConfig(walker=kind))
    run(sim, (0.8, 0.0, 0.5), 2.0)
    sim.place(-1.0, 1.5, 2.0)
    p = sim.pose()
    assert (p.x, p.y, p.yaw) == pytest.approx((-1.0, 1.5, 2.0))
    assert (p.vx, p.vy, p.wz) == (0.0, 0.0, 0.0)
    assert sim.watchdog_tripped
    sim.step_period()
    assert sim.pose().x == pytest.approx(-1.0, abs=1e-9)
    x, y, _, _ = sim.lidar_pose()
    assert (x, y) == pytest.approx((-1.0, 1.5))


LOW_BOX = """
[robot]
x = 0.0
y = 0.0
[[box]]
name = "low_box"
center = [1.6, 0.3]
size = [0.4, 0.6]
height = 0.2
"""


def _camera_to_map(sim: Simulator, pts: np.ndarray) -> np.ndarray:
    """Depth points (camera frame) in the map frame, with the camera pose the sim reports."""
    from services.mapper.occupancy import rotation_rpy

    x, y, z, roll, pitch, yaw = sim.depth_pose()
    return pts.astype(np.float64) @ rotation_rpy(roll, pitch, yaw).T + np.array([x, y, z])


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_depth_camera_points_lie_on_the_true_surfaces(yaw: float) -> None:
    cfg = SimConfig(depth_noise_m=0.0, depth_noise_quad_per_m=0.0)
    world = parse_world(LOW_BOX, "low.toml")
    sim = Simulator(world, cfg, start=(0.0, 0.0, yaw))
    pts = sim.depth()
    assert pts.dtype == np.float32 and pts.shape == (cfg.depth_width_px * cfg.depth_height_px, 3)
    w = _camera_to_map(sim, pts)
    # Every point is on the floor (z = 0) or on the low box's surface (float32 rounding).
    on_floor = np.abs(w[:, 2]) < 1e-5
    box_d = world.distance_to_obstacles(w[:, :2])
    on_box = (np.abs(box_d) < 1e-5) & (w[:, 2] <= 0.2 + 1e-5) | (
        (np.abs(w[:, 2] - 0.2) < 1e-5) & (box_d <= 1e-5)
    )
    assert (on_floor | on_box).all()
    # The camera looks at the ground ahead of the feet: from ~0.3 m to a few metres ahead.
    x, y, *_ = sim.depth_pose()
    ahead = (w[:, 0] - x) * math.cos(yaw) + (w[:, 1] - y) * math.sin(yaw)
    assert 0.2 < ahead.min() < 0.6 and ahead.max() > 3.0
    # Depth (along the optical axis) stays within the camera's range.
    assert pts[:, 0].min() >= cfg.depth_range_min_m and pts[:, 0].max() <= cfg.depth_range_max_m
    if yaw == 0.0:
        # The low box lies 1.6 m ahead, below the 2D lidar's plane: the camera sees its top.
        assert (np.abs(w[:, 2] - 0.2) < 1e-5).sum() > 20


@WALKERS
def test_depth_camera_never_sees_the_robot_and_matches_mujocos_own_cast(kind: WalkerKind) -> None:
    # The camera sits inside the body; its rays must pass through the body (and legs).
    cfg = SimConfig(walker=kind)
    assert (
        math.hypot(cfg.robot.mounts.depth.x_m, cfg.robot.mounts.depth.y_m)
        < cfg.robot.footprint_radius_m
    )
    sim = Simulator(parse_world(LOW_BOX, "low.toml"), cfg, start=(0.2, -0.1, 0.4))
    origin = np.array(sim.data.site_xpos[sim.model.site("depth").id])
    dirs = sim._world_dirs(sim._depth_dirs_body)
    d_fast, g_fast = sim.depth_caster.cast(sim.data, origin, dirs)
    d_ref, g_ref = sim.depth_caster.cast(sim.data, origin, dirs, reference=True)
    assert d_fast.tobytes() == d_ref.tobytes() and g_fast.tobytes() == g_ref.tobytes()
    assert not set(sim.part_geoms) & set(g_fast.tolist())
    assert (g_fast >= 0).all()  # the floor is everywhere below the camera


def test_depth_noise_grows_with_depth_and_repeats_with_the_seed() -> None:
    world = parse_world(LOW_BOX, "low.toml")
    clean = Simulator(world, SimConfig(depth_noise_m=0.0, depth_noise_quad_per_m=0.0)).depth()
    a = Simulator(world, SimConfig(seed=3)).depth()
    b = Simulator(world, SimConfig(seed=3)).depth()
    assert a.tobytes() == b.tobytes()
    assert a.shape == clean.shape  # no pixel is near a range limit in this scene
    err = a[:, 0].astype(np.float64) - clean[:, 0]
    near, far = clean[:, 0] < 1.0, clean[:, 0] > 2.0
    assert np.std(err[far]) > 2 * np.std(err[near]) > 0


# ---------------------------------------------------------------------------------------------
# The stepping walker in MuJoCo


def test_stepping_robot_bodies_follow_the_biped_model() -> None:
    """The pose is the pelvis (CoM) of the model; MuJoCo's soles sit where the model's feet
    are, the stance sole flat on the floor, the swing sole on its arc up to the apex."""
    cfg = STEPPING
    sim = Simulator(open_field(), cfg, start=(0.0, 0.0, 0.4))
    b = sim.biped
    assert b is not None
    apex = 0.0
    for _ in range(300):
        sim.set_command(0.5, 0.0, 0.2)
        sim.advance(sim.step_ns)
        p = sim.pose()
        assert (p.x, p.y, p.yaw) == (b.cx, b.cy, b.yaw)
        pelvis = sim.data.geom_xpos[sim.model.geom("pelvis").id]
        assert pelvis[:2] == pytest.approx([b.cx, b.cy], abs=1e-12)
        assert pelvis[2] == pytest.approx(cfg.gait.com_height_m, abs=1e-12)
        for side, f in sim.feet().items():
            g = sim.data.geom_xpos[sim.model.geom(f"{side}_foot").id]
            assert g == pytest.approx(
                [f.x, f.y, f.z + cfg.robot.envelope.sole_thickness_m / 2], abs=1e-12
            )
        stance = b.stance
        sole = sim.data.geom_xpos[sim.model.geom(f"{stance}_foot").id]
        assert sole[2] - cfg.robot.envelope.sole_thickness_m / 2 == pytest.approx(0.0, abs=1e-12)
        apex = max(apex, sim.feet()[b.swing].z)
        # The legs reach from the hips to the ankles.
        for side in ("left", "right"):
            thigh = sim.data.geom_xpos[sim.model.geom(f"{side}_thigh").id]
            shin = sim.data.geom_xpos[sim.model.geom(f"{side}_shin").id]
            assert thigh[2] > shin[2] > 0.0
    assert apex == pytest.approx(cfg.robot.stepping.swing_apex_m, abs=0.002)
    assert len(sim.footsteps) >= 5
    assert {f.side for f in sim.footsteps} == {"left", "right"}


def _box_world(x: float, y: float, height: float) -> World:
    return parse_world(
        f"""
[robot]
x = 0.0
y = 0.0
[[box]]
name = "low_box"
center = [{x}, {y}]
size = [0.3, 0.3]
height = {height}
""",
        "low.toml",
    )


def _walk_over(world: World, seconds: float) -> tuple[Simulator, list[tuple[Contact, bool]]]:
    """Walk straight ahead at 0.5 m/s; every contact with whether its part was in swing."""
    sim = Simulator(world, STEPPING)
    b = sim.biped
    assert b is not None
    seen: list[tuple[Contact, bool]] = []
    for _ in range(round(seconds / sim.config.timestep_s)):
        sim.set_command(0.5, 0.0, 0.0)
        sim.advance(sim.step_ns)
        for c in sim.contacts():
            swinging = b.mode == "walking" and c.part.startswith(b.swing)
            seen.append((c, swinging))
    return sim, seen


def test_a_sole_landing_on_a_low_box_is_a_contact_event() -> None:
    # Where does the left sole land walking straight at 0.5 m/s? Put a 3 cm slab there.
    sim, _ = _walk_over(open_field(), 4.0)
    step = next(f for f in sim.footsteps if f.side == "left" and f.x > 1.0)
    _, seen = _walk_over(_box_world(step.x, step.y, 0.03), 4.0)
    landed = [c for c, swinging in seen if not swinging and c.part == "left_foot"]
    assert landed, "the planted sole on the slab is not a contact"
    assert all(c.other == "low_box" for c, _ in seen)
    assert {c.part for c, _ in seen} <= {"left_foot", "left_shin"}  # not the body
    assert max(c.depth_m for c in landed) > 0.0


def test_a_sole_swinging_into_a_low_box_is_a_contact_event() -> None:
    # A 15 cm box (above the 10 cm swing apex) in the left foot's path, between landings.
    sim, _ = _walk_over(open_field(), 4.0)
    lefts = [f for f in sim.footsteps if f.side == "left" and f.x > 1.0]
    x_mid = (lefts[0].x + lefts[1].x) / 2
    _, seen = _walk_over(_box_world(x_mid, lefts[0].y, 0.15), 4.0)
    swung = [c for c, swinging in seen if swinging]
    assert swung, "the swing foot hit nothing"
    assert {c.part for c in swung} & {"left_foot", "left_shin"}
    assert all(c.other == "low_box" for c, _ in seen)
    assert not {c.part for c, _ in seen} & {"pelvis", "torso"}  # it passes under the body


def test_stepping_into_a_wall_stops_the_body_and_names_the_parts() -> None:
    sim = Simulator(room(), STEPPING)
    parts: set[str] = set()
    for _ in range(160):  # 8 s towards the east wall, 3.9 m away
        sim.step(0.8, 0.0, 0.0)
        parts |= {c.part for c in sim.contacts() if c.other == "east"}
    assert {"pelvis", "torso"} & parts  # the body met the wall ...
    assert sim.pose().x < 3.9 - 0.1  # ... and was stopped by it, not passed through
    assert sim.clearance() > 0.1


def test_watchdog_makes_a_capture_stop_within_the_predicted_distance() -> None:
    """Commands stop at full speed: the watchdog trips, the walker takes the steps it needs
    (it cannot stop dead) and comes to rest within the distance predicted at the trip."""
    cfg = STEPPING
    sim = Simulator(open_field(), cfg)
    run(sim, (cfg.robot.max_vx_mps, 0.0, 0.0), 4.0)
    assert sim.pose().vx > 0.8 * cfg.robot.max_vx_mps
    n_before = len(sim.footsteps)
    far, trip = 0.0, None
    for _ in range(round(4.0 / cfg.timestep_s)):
        sim.advance(sim.step_ns)
        if sim.watchdog_stop is not None and trip is None:
            trip = sim.pose()
        if trip is not None:
            far = max(far, math.hypot(sim.pose().x - trip.x, sim.pose().y - trip.y))
    assert sim.watchdog_stop is not None and trip is not None
    t_ns, pred = sim.watchdog_stop
    assert t_ns - round(cfg.start_time_s * 1e9) > 0
    p = sim.pose()
    assert (p.vx, p.vy, p.wz) == (0.0, 0.0, 0.0)
    assert sim.walker_state().mode == "standing"
    assert far <= pred.distance_m + 1e-9
    assert (p.x, p.y) == pytest.approx((pred.rest_x, pred.rest_y), abs=1e-9)
    steps_after = len(sim.footsteps) - n_before
    assert 1 <= steps_after <= 12  # walking on through the 0.5 s watchdog delay, then stopping
    # The stop itself: the touchdowns after the trip are the predicted ones, a few at most.
    assert 1 <= pred.steps <= 4
    assert sum(1 for f in sim.footsteps if f.stamp_ns > t_ns) == pred.steps


@WALKERS
def test_walker_state_reports_the_capture_point(kind: WalkerKind) -> None:
    sim = Simulator(open_field(), SimConfig(walker=kind))
    run(sim, (0.6, 0.0, 0.0), 3.0)
    st = sim.walker_state()
    p = sim.pose()
    assert st.walker == kind and st.mode == "walking"
    assert st.capture_x > p.x  # ahead of a walker going forward
    assert 0.1 < st.stop_distance_m < 1.0
    assert st.rest_x > p.x
