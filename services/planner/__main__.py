"""`python -m services.planner` runs the planner node."""

import sys

from services.planner.node import main

sys.exit(main())
