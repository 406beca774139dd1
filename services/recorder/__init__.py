"""Recorder: every sample under `footpath/**` into MCAP files (`python -m services.recorder`)."""
