"""`python -m sim` runs the simulator process (see `sim.node`)."""

import sys

from sim.node import main

sys.exit(main())
