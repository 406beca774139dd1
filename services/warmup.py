"""Compile footpath's JIT kernels once, into numba's on-disk cache (`make setup` runs this).

    python -m services.warmup

Every numba kernel here is `cache=True`: compiled on its first call in any process, then
loaded from `__pycache__` beside its source. On a fresh clone that first call costs seconds
in each service (the planner's search kernels and the simulator's ray caster most), so the
first mission after set-up would wait on compilers, and a lockstep mission
would see a planner that answers its first goal late. This calls each kernel once on small
inputs of the types the services use (the office world), so that services, tests and
benchmarks start warm. It changes nothing else and is safe to run again.
"""

from __future__ import annotations

import contextlib
import sys
import time

import numpy as np


def main() -> int:
    t0 = time.perf_counter()
    # Imports inside: `python -m services.warmup --help` must not pay for them.
    from proto.messages import LETHAL_OBSTACLE  # noqa: PLC0415
    from services.mapper import circles, voxels  # noqa: PLC0415
    from services.mapper.occupancy import LogOddsGrid  # noqa: PLC0415
    from services.mapper.products import SafetySettings, build_circles, build_costs  # noqa: PLC0415
    from services.monitor import core as monitor  # noqa: PLC0415
    from services.planner import compiled, footsteps  # noqa: PLC0415
    from services.planner.astar import AStarGrid, AStarOptions  # noqa: PLC0415
    from services.planner.errors import PlanningError  # noqa: PLC0415
    from services.planner.plan import plan_circles  # noqa: PLC0415
    from services.planner.sampling import CircleIndex, SamplingOptions  # noqa: PLC0415
    from sim.core import Simulator  # noqa: PLC0415
    from sim.world import load_world  # noqa: PLC0415

    world = load_world("office")
    sim = Simulator(world)  # the ray casters load (or compile) their kernels when built
    ranges = sim.scan()
    points = sim.cloud()
    grid = world.to_grid(0.05)
    circles.warm_up()
    settings = SafetySettings()
    costs = build_costs(grid, settings)
    build_costs(grid, SafetySettings(cost_method="layers"))
    centers, radii = build_circles(grid, settings, "cover")
    build_circles(grid, settings, "thesis")

    live = LogOddsGrid(grid.width, grid.height, grid.resolution_m, grid.origin_x, grid.origin_y)
    live.insert_scan(ranges, 0.0, 2 * np.pi / len(ranges), 0.1, 20.0, 2.0, 2.0, 0.0)
    live.insert_cloud(points, (2.0, 2.0, 1.2, 0.0, 0.0, 0.0), 0.1, 1.6)
    live.restore(live.occupancy())
    voxels.warm_up()
    sim.depth()
    monitor.warm_up()

    # Grid search: graded costs (A*), uniform costs (JPS+), landmarks, the thesis variant.
    h, w = costs.shape
    start = (int((2.0 - grid.origin_x) / 0.05), int((2.0 - grid.origin_y) / 0.05))
    goal = (w // 2, h // 2)
    uniform = np.where(costs >= LETHAL_OBSTACLE, LETHAL_OBSTACLE, 0).astype(np.uint8)
    for c, options in ((costs, None), (uniform, AStarOptions(weight=0.0))):
        search = AStarGrid(c, options)
        if search.passable(start) and search.passable(goal):
            search.plan(start, goal)
    ranked = AStarGrid(costs)
    ranked.add_landmarks(2)
    ranked.distances_from(start)
    AStarGrid(costs, AStarOptions(variant="thesis"))

    # Sampling among circles (OMPL with the compiled segment checks).
    xmin, ymin, xmax, ymax = world.bounds()
    index = CircleIndex(centers, radii, 0.35, (xmin, ymin, xmax, ymax))
    with contextlib.suppress(PlanningError):  # a failed query still compiled what it ran
        plan_circles(
            index, (2.0, 2.0), (10.5, 7.0), SamplingOptions(time_limit_s=0.2, max_iterations=500)
        )
    compiled.warm_up()  # every compiled sampling planner's kernels
    footsteps.warm_up()  # the footstep checks and the lattice search
    print(f"warm-up: JIT kernels compiled and cached in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
