"""Replay: recordings back onto the bus with their original timing, or to Rerun `.rrd`."""
