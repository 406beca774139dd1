"""`python -m services.recorder`: record the bus to MCAP."""

import sys

from services.recorder.node import main

sys.exit(main())
