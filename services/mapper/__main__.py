"""`python -m services.mapper` runs the mapper node."""

import sys

from services.mapper.node import main

sys.exit(main())
