"""Visualisation in Rerun: the message mapping, the live bridge and the MCAP -> .rrd converter."""
