"""Log-odds occupancy from scans and clouds, on synthetic rooms and the Intel Research Lab log."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.mapper.carmen import InvalidLog, build_map, read_flaser
from services.mapper.occupancy import (
    LogOddsGrid,
    LogOddsParams,
    OccupancyParameterError,
    logit,
    rotation_rpy,
)


def room_ranges(n: int, half_w: float, half_h: float, yaw: float = 0.0) -> np.ndarray:
    """Ranges from the centre of an axis-aligned rectangular room to its walls."""
    ang = yaw + np.arange(n) * (2 * math.pi / n)
    with np.errstate(divide="ignore"):
        tx = np.abs(half_w / np.cos(ang))
        ty = np.abs(half_h / np.sin(ang))
    return np.minimum(tx, ty)


def make_grid(**kw) -> LogOddsGrid:
    return LogOddsGrid(200, 200, 0.05, -5.0, -5.0, **kw)


def test_scan_marks_walls_and_clears_the_room():
    g = make_grid()
    r = room_ranges(360, 3.0, 2.0) - 0.01  # returns just inside the wall line
    s = g.insert_scan(r, 0.0, 2 * math.pi / 360, 0.1, 20.0, 0.0, 0.0, 0.0)
    assert (s.hits, s.invalid, s.no_return, s.outside_grid) == (360, 0, 0, 0)
    occ = g.occupancy()
    # A wall cell and the room's inside.
    ix, iy = int((2.97 + 5) / 0.05), int((0 + 5) / 0.05)
    assert occ[iy, ix] == round(100 * 0.7)
    assert occ[100, 100] == round(100 * 0.4)  # the sensor's own cell is crossed by every beam
    assert occ[iy, ix + 10] == -1  # behind the wall: never seen
    inside = occ[70:130, 50:150]
    assert (inside >= 0).all() and (inside < 50).all()


def test_invalid_and_no_return_beams_are_counted_and_cleared_only_to_the_clear_range():
    g = make_grid()
    r = np.array([np.nan, -np.inf, 0.01, np.inf, 30.0, 2.0, 20.0], np.float32)
    angles_inc = math.pi / 2
    s = g.insert_scan(
        r, 0.0, angles_inc, 0.1, 20.0, 0.0, 0.0, 0.0, max_range_m=10.0, no_return_clear_m=1.0
    )
    assert s.invalid == 3  # NaN, -inf, below range_min
    assert s.no_return == 3  # +inf, beyond range_max, == range_max
    assert s.hits == 1
    occ = g.occupancy()
    # Beam 3 (+inf) points at -y: cleared 1 m, not beyond.
    assert occ[100 - 15, 100] < 50 and occ[100 - 25, 100] == -1
    # Beam 5 (2 m at yaw 5·90° = +y): a hit at y = 2.
    assert occ[100 + 40, 100] == 70


def test_hit_wins_over_misses_in_the_same_scan_and_values_clamp():
    g = make_grid()
    # Two beams along +x: one ends at 1 m, the other runs through that cell to 2 m.
    for _ in range(30):
        g.insert_scan(np.array([1.0, 2.0]), 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0)
    l_max, l_min = logit(0.97), logit(0.12)
    hit_cell = g.logodds[100, 120]
    assert hit_cell == pytest.approx(l_max, rel=1e-5)  # never lowered by the longer beam
    assert g.logodds[100, 110] == pytest.approx(l_min, rel=1e-5)
    assert g.insertions == 30


def test_keep_before_hit_spares_cells_next_to_the_return():
    plain, kept = make_grid(), make_grid(keep_before_hit_m=0.1)
    for g in (plain, kept):
        g.insert_scan(np.array([1.0]), 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0)
    assert plain.occupancy()[100, 119] == 40 and kept.occupancy()[100, 119] == -1
    assert kept.occupancy()[100, 116] == 40 and kept.occupancy()[100, 120] == 70


def test_sensor_pose_rotates_and_moves_the_scan():
    g = make_grid()
    g.insert_scan(np.array([1.5]), 0.0, 0.0, 0.0, 20.0, 1.0, -1.0, math.pi / 2)
    ix, iy = int((1.0 + 5) / 0.05), int((0.5 + 5) / 0.05)
    assert g.occupancy()[iy, ix] == 70


def test_rays_leaving_the_grid_are_clipped_and_counted():
    g = make_grid()
    s = g.insert_scan(np.array([8.0]), 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0)
    assert s.outside_grid == 1 and s.hits == 0
    assert (g.occupancy()[100, 101:] == 40).all()
    # A sensor outside the grid still clears the part of the beam inside it.
    g2 = make_grid()
    g2.insert_scan(np.array([6.0]), 0.0, 0.0, 0.0, 20.0, -7.0, 0.0, 0.0)
    assert (g2.occupancy()[100, :80] == 40).all() and g2.occupancy()[100, 80] == 70


def cloud_in_room(
    half: float, sensor_z: float, rings: int = 16, az: int = 900, fov_deg: float = 15.0
) -> np.ndarray:
    el = np.deg2rad(np.linspace(-fov_deg, fov_deg, rings))
    a = np.linspace(-math.pi, math.pi, az, endpoint=False)
    E, A = np.meshgrid(el, a, indexing="ij")
    with np.errstate(divide="ignore"):
        dxy = np.minimum(np.abs(half / np.cos(A)), np.abs(half / np.sin(A)))
    d = dxy / np.cos(E)
    floor = sensor_z + d * np.sin(E) < 0.0
    d = np.where(floor, sensor_z / np.abs(np.sin(E)), d)
    pts = np.stack([d * np.cos(E) * np.cos(A), d * np.cos(E) * np.sin(A), d * np.sin(E)], -1)
    return pts.reshape(-1, 3).astype(np.float32)


def test_cloud_height_band_keeps_floor_and_overhead_points_from_marking():
    g = make_grid()
    pts = cloud_in_room(2.99, 1.0)
    s = g.insert_cloud(pts, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0), 0.1, 1.6, max_range_m=10.0)
    assert s.outside_band > 0 and s.hits > 0 and s.invalid == 0
    occ = g.occupancy()
    wall = occ[100, int((2.99 + 5) / 0.05)]
    assert wall == 70
    marked = np.argwhere(occ >= 50) * 0.05 - 5.0 + 0.025
    # Every marked cell is on the wall square |x| or |y| = 2.99, none on the floor inside.
    assert (np.abs(np.abs(marked).max(axis=1) - 2.99) < 0.08).all()
    assert (occ[80:120, 80:120] == 40).all()  # floor seen, in-band part of its rays clears


def test_cloud_points_below_floor_and_above_robot_never_mark():
    g = make_grid()
    pts = np.array([[2.0, 0.0, -1.5], [2.0, 0.5, 1.5], [2.0, -0.5, 0.0]], np.float32)
    s = g.insert_cloud(pts, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0), 0.1, 1.6)
    assert s.outside_band == 2 and s.hits == 1
    assert (g.occupancy() >= 50).sum() == 1


def test_cloud_invalid_far_and_near_points():
    g = make_grid()
    pts = np.array([[np.nan, 0, 0], [0.1, 0, 0], [30.0, 0.0, 0.0], [0.0, 2.0, 0.0]], np.float32)
    s = g.insert_cloud(pts, (0.0, 0.0, 0.5, 0.0, 0.0, 0.0), 0.1, 1.6, 4.0, min_range_m=0.3)
    assert (s.invalid, s.no_return, s.hits) == (2, 1, 1)
    occ = g.occupancy()
    assert occ[100, 100 + 79] == 40 and occ[100, 100 + 81] == -1  # far: cleared to 4 m


def test_cloud_pose_rotation_matches_rz_ry_rx():
    R = rotation_rpy(0.1, -0.2, 0.3)
    c, s = math.cos, math.sin
    Rx = np.array([[1, 0, 0], [0, c(0.1), -s(0.1)], [0, s(0.1), c(0.1)]])
    Ry = np.array([[c(-0.2), 0, s(-0.2)], [0, 1, 0], [-s(-0.2), 0, c(-0.2)]])
    Rz = np.array([[c(0.3), -s(0.3), 0], [s(0.3), c(0.3), 0], [0, 0, 1]])
    np.testing.assert_allclose(R, Rz @ Ry @ Rx, atol=1e-12)
    g = make_grid()
    g.insert_cloud(np.array([[1.0, 0.0, 0.0]]), (0.0, 0.0, 1.0, 0.0, 0.0, math.pi / 2), 0.1, 1.6)
    assert g.occupancy()[100 + 20, 100] == 70


def test_bad_parameters_raise():
    with pytest.raises(OccupancyParameterError, match="p_miss"):
        LogOddsParams(p_miss=0.6)
    with pytest.raises(OccupancyParameterError, match="size"):
        LogOddsGrid(0, 10, 0.05)
    with pytest.raises(OccupancyParameterError, match="z_min_m"):
        make_grid().insert_cloud(np.zeros((1, 3)), (0, 0, 0, 0, 0, 0), 1.0, 0.5)


INTEL = "lidar/intel-corrected.log.gz"


def test_intel_lab_map_walls_match_scan_endpoints(shared_data):
    recs = list(read_flaser(shared_data / INTEL))
    assert len(recs) == 910 and all(len(r.ranges) == 180 for r in recs)
    max_range = 50.0  # 81.83 is the log's no-return reading
    grid = build_map(shared_data / INTEL, 0.05, max_range_m=max_range, p_miss=0.48)
    assert grid.resolution_m == 0.05
    occ = grid.occupancy
    in_occ, total, crossed_free, crossed = 0, 0, 0, 0
    for r in recs:
        ok = r.ranges < max_range
        ang = r.theta + r.angle_min_rad + np.flatnonzero(ok) * r.angle_increment_rad
        rng = r.ranges[ok]
        ix, iy = grid.world_to_cell(
            np.column_stack([r.x + rng * np.cos(ang), r.y + rng * np.sin(ang)])
        )
        in_occ += int((occ[iy, ix] >= 50).sum())
        total += len(ix)
        # Cells the beams crossed: points at 25 %, 50 % and 75 % of every beam.
        for f in (0.25, 0.5, 0.75):
            mx, my = grid.world_to_cell(
                np.column_stack([r.x + f * rng * np.cos(ang), r.y + f * rng * np.sin(ang)])
            )
            v = occ[my, mx]
            crossed_free += int(((v >= 0) & (v < 50)).sum())
            crossed += len(v)
    assert in_occ / total >= 0.95
    assert crossed_free / crossed >= 0.99
    # The lab is about 38 m x 36 m: the observed area spans that much.
    seen = np.argwhere(occ >= 0)
    span = (seen.max(axis=0) - seen.min(axis=0)) * 0.05
    assert 30.0 < span[0] < 45.0 and 30.0 < span[1] < 45.0


def test_carmen_reader_rejects_malformed_lines(tmp_path):
    p = tmp_path / "bad.log"
    p.write_text("FLASER 3 1.0 2.0\n")
    with pytest.raises(InvalidLog, match=r"bad\.log:1"):
        list(read_flaser(p))


def test_thin_rays_clear_one_cell_per_step_exact_traversal_every_cell_crossed():
    exact, thin = make_grid(), make_grid(thin_rays=True)
    for g in (exact, thin):
        # From a cell centre 10 cells right and 5 up: a shallow diagonal.
        g.insert_scan(
            np.array([math.hypot(0.5, 0.25)]),
            math.atan2(0.25, 0.5),
            0.0,
            0.0,
            20.0,
            0.025,
            0.025,
            0.0,
        )
    n_exact = int((exact.occupancy() == 40).sum())
    n_thin = int((thin.occupancy() == 40).sum())
    assert n_exact == 10 + 5  # |dx| + |dy| cells before the hit
    assert n_thin == 10  # max(|dx|, |dy|) cells before the hit
    assert exact.occupancy()[105, 110] == 70 and thin.occupancy()[105, 110] == 70


def test_restore_takes_up_a_published_map_and_goes_on_like_the_original():
    """A restarted mapper seeded with the last published occupancy continues like the first."""
    scans = [(room_ranges(360, 3.0, 2.0, yaw) - 0.01, x) for yaw, x in ((0.0, 0.0), (0.3, 0.5))]
    first = make_grid()
    for r, x in scans[:1]:
        first.insert_scan(r, 0.0, 2 * math.pi / 360, 0.1, 20.0, x, 0.0, 0.0)
    again = make_grid()
    n = again.restore(first.occupancy())
    assert n == int((first.occupancy() >= 0).sum()) > 1000
    np.testing.assert_array_equal(again.occupancy(), first.occupancy())
    np.testing.assert_array_equal(again.observed(), first.observed())
    # The next scan lands on both the same way (up to the percent rounding of the image).
    for g in (first, again):
        r, x = scans[1]
        g.insert_scan(r, 0.0, 2 * math.pi / 360, 0.1, 20.0, x, 0.0, 0.0)
    assert np.abs(again.occupancy().astype(int) - first.occupancy()).max() <= 1
    np.testing.assert_array_equal(again.observed(), first.observed())
    with pytest.raises(OccupancyParameterError, match="does not fit"):
        again.restore(np.zeros((10, 10), np.int8))
