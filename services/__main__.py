"""`python -m services` is the `footpath` command."""

from services.cli import entry

entry()
