"""`python -m services.viz`: the live Rerun bridge."""

import sys

from services.viz.node import main

sys.exit(main())
