"""`python -m services.export`: see `services.export.cli`."""

import sys

from services.export.cli import main

sys.exit(main())
