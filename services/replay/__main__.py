"""`python -m services.replay RUN.mcap ...` is `footpath replay RUN.mcap ...`."""

import sys

from services.cli import main

sys.exit(main(["replay", *sys.argv[1:]]))
