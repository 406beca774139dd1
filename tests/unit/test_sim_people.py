"""People in the simulator: routes in time, world files, seen by the sensors, touched."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from sim.core import SimConfig, Simulator
from sim.people import YIELD_GAP_M, Person
from sim.world import InvalidWorld, parse_world

CORRIDOR = """
name = "people"
bounds = [-1.0, -3.0, 9.0, 3.0]
[robot]
x = 0.0
y = 0.0
[goal]
x = 7.0
y = 0.0
[[box]]
name = "wall_south"
center = [4.0, -2.6]
size = [10.0, 0.2]
height = 2.0
[[person]]
name = "alice"
route = [[4.0, -2.0], [4.0, 2.0]]
speed_mps = 1.0
pause_s = 0.5
[[person]]
name = "bob"
route = [[6.0, 2.0], [6.0, -2.0], [8.0, -2.0]]
mode = "loop"
speed_mps = 0.8
start_s = 1.5
"""


def test_a_person_walks_their_route_at_their_speed_and_pauses_at_the_ends() -> None:
    p = Person("a", ((0.0, 0.0), (4.0, 0.0)), 2.0, pause_s=1.0)
    # 1 s standing at the first waypoint, 2 s out, 1 s standing, 2 s back: 6 s.
    assert p.period_s == pytest.approx(6.0)
    assert p.at(0.5)[:2] == (0.0, 0.0)
    assert p.at(2.0)[:2] == pytest.approx((2.0, 0.0))
    assert p.at(3.5)[:2] == pytest.approx((4.0, 0.0))
    assert p.at(5.0)[:2] == pytest.approx((2.0, 0.0))
    assert p.at(5.0)[2] == pytest.approx(math.pi)  # heading back
    assert p.at(8.0)[:2] == pytest.approx(p.at(2.0)[:2])  # periodic
    shifted = Person("b", p.route, 2.0, pause_s=1.0, start_s=1.0)
    assert shifted.at(1.0)[:2] == pytest.approx(p.at(2.0)[:2])


def test_a_loop_goes_back_to_its_first_waypoint() -> None:
    p = Person("a", ((0.0, 0.0), (3.0, 0.0), (3.0, 4.0)), 1.0, mode="loop")
    assert p.period_s == pytest.approx(12.0)  # 3 + 4 + 5 m at 1 m/s
    assert p.at(9.5)[:2] == pytest.approx((1.5, 2.0))  # half way down the diagonal
    # Constant speed everywhere: 0.01 s apart, never more than 1 cm apart.
    xy = np.array([p.at(t)[:2] for t in np.arange(0.0, 12.0, 0.01)])
    assert np.hypot(*np.diff(xy, axis=0).T).max() <= 0.01 + 1e-9


def test_bad_people_in_a_world_file_are_named_with_their_line() -> None:
    with pytest.raises(InvalidWorld, match=r"people.toml:\d+: .*two waypoints"):
        parse_world(CORRIDOR.replace("[[4.0, -2.0], [4.0, 2.0]]", "[[4.0, -2.0]]"), "people.toml")
    with pytest.raises(InvalidWorld, match=r"name 'wall_south' is taken"):
        parse_world(CORRIDOR.replace('"alice"', '"wall_south"'), "people.toml")
    with pytest.raises(
        InvalidWorld, match=r"alice would walk into wall_south at \(4.00, -2\.\d\d\)"
    ):
        parse_world(
            CORRIDOR.replace("[[4.0, -2.0], [4.0, 2.0]]", "[[4.0, -2.5], [4.0, 2.0]]"), "p.toml"
        )
    with pytest.raises(InvalidWorld, match=r"speed_mps"):
        parse_world(CORRIDOR.replace("speed_mps = 1.0", "speed_mps = -1.0"), "people.toml")


@pytest.mark.parametrize("walker", ["stepping", "cylinder"])
def test_the_sensors_see_people_where_they_are_exactly_as_mujoco_does(walker: str) -> None:
    world = parse_world(CORRIDOR, "people.toml")
    sim = Simulator(world, msgspec.structs.replace(SimConfig(), walker=walker))
    alice = world.people[0]
    for _ in range(6):
        sim.advance(sim.step_ns * 37)
        t = sim.time_ns / 1e9
        x, y, _ = alice.at(t)
        body = sim.data.mocap_pos[0]
        assert (body[0], body[1]) == pytest.approx((x, y))
        fast = sim.scan_exact()
        assert np.array_equal(fast, sim.scan_exact(reference=True))
        # The beam towards alice ends on her surface (the lidar is on the robot, at its
        # centre in the plane).
        lx, ly, _, _ = sim.lidar_pose()
        bearing = math.atan2(y - ly, x - lx)
        beam = int(np.argmin(np.abs(np.angle(np.exp(1j * (sim.scan_angles - bearing))))))
        assert fast[beam] == pytest.approx(math.hypot(x - lx, y - ly) - alice.radius_m, abs=0.02)
        origin = sim._sensor_origin(sim._cloud_site)
        dirs = sim._world_dirs(sim._cloud_dirs_body)
        d1, g1 = sim.cloud_caster.cast(sim.data, origin, dirs)
        d2, g2 = sim.cloud_caster.cast(sim.data, origin, dirs, reference=True)
        assert np.array_equal(d1, d2) and np.array_equal(g1, g2)
        assert (g1 == sim.model.geom("alice").id).any()


@pytest.mark.parametrize("walker", ["stepping", "cylinder"])
def test_a_person_walking_into_a_standing_robot_is_a_contact_naming_them(walker: str) -> None:
    blind = CORRIDOR.replace('name = "alice"', 'name = "alice"\nsees_robot = false')
    world = parse_world(blind, "people.toml")
    # The robot stands on alice's route, half way along it.
    sim = Simulator(
        world, msgspec.structs.replace(SimConfig(), walker=walker), start=(4.0, 0.0, 0.0)
    )
    seen = set()
    for _ in range(300):  # 3 s: she reaches the middle after 0.5 + 2 s
        sim.advance(sim.step_ns)
        seen |= {c.other for c in sim.contacts()}
    assert "alice" in seen


@pytest.mark.parametrize("walker", ["stepping", "cylinder"])
def test_a_person_who_sees_the_robot_stops_in_its_way_and_walks_on_once_it_is_gone(
    walker: str,
) -> None:
    world = parse_world(CORRIDOR, "people.toml")
    alice = world.people[0]
    # The robot stands on alice's route, half way along it, facing west (bob walks east of it).
    sim = Simulator(
        world, msgspec.structs.replace(SimConfig(), walker=walker), start=(4.0, 0.0, math.pi)
    )
    r = sim.config.robot.footprint_radius_m
    near = math.inf
    for _ in range(400):  # 4 s: without the robot she would have passed it by now
        sim.advance(sim.step_ns)
        assert not sim.contacts()
        _, x, y, _, _ = sim.people()[0]
        assert (float(sim.data.mocap_pos[0, 0]), float(sim.data.mocap_pos[0, 1])) == (x, y)
        near = min(near, math.hypot(x - 4.0, y) - r - alice.radius_m)
    # She stopped within a step (1 cm) of the gap she keeps, and stands there.
    assert YIELD_GAP_M - 0.011 <= near <= YIELD_GAP_M
    assert sim.people()[0][2] == pytest.approx(-(YIELD_GAP_M + r + alice.radius_m), abs=0.011)
    # The robot walks off west; once it is out of her way she goes on up the corridor.
    for _ in range(120):
        sim.step(0.5, 0.0, 0.0)
        assert not sim.contacts()
    assert sim.people()[0][2] > 0.5


def test_runs_with_people_repeat_to_the_bit() -> None:
    world = parse_world(CORRIDOR, "people.toml")

    def run(start: tuple[float, float, float] | None = None, periods: int = 40) -> list[bytes]:
        sim = Simulator(world, SimConfig(seed=4), start=start)
        out = []
        for k in range(periods):
            sim.step(0.4, 0.0, 0.1 * math.sin(k / 5))
            people = np.array([p[1:4] for p in sim.people()])
            out.append(sim.scan().tobytes() + sim.cloud().tobytes() + people.tobytes())
        return out

    assert run() == run()
    # Also where people give way: the robot walks down alice's route towards her, and she
    # stands for the last second and more of the run.
    towards = (4.0, 1.2, -math.pi / 2)
    assert run(towards, 70) == run(towards, 70)
