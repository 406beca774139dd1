"""Exports of footpath recordings to other tools' formats (Foxglove)."""
