"""Mapper: map files, sensor occupancy, safety layers and the circle C-space."""
