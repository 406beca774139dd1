"""footpath's processes: one package per service, plus the shared runtime and the CLI."""
