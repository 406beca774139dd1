"""`python -m services.monitor` runs the collision monitor node."""

import sys

from services.monitor.node import main

sys.exit(main())
