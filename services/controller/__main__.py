"""`python -m services.controller` runs the controller node."""

import sys

from services.controller.node import main

sys.exit(main())
