"""The whole stack: its definition file, supervision, `make up`/`down`, goals and missions."""
