"""footpath planner: exact A* on the Nav2 cost grid, OMPL planners among circles, replanning."""
