"""footpath's simulator: a Digit-sized walker in MuJoCo with lidars, a clock and lockstep.

`sim.world` (worlds from files and maps), `sim.core` (the pure simulator), `sim.walker` (the
built-in goto walker) and `sim.node` (the `python -m sim` process).
"""
