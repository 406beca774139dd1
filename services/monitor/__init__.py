"""The collision monitor: the last check between the controller's command and the walker.

From the raw points of the current scan (not the map), it stops, slows or scales down the
body-frame command by stop and slowdown zones swept along the command and by the time to
collision, after Nav2's collision monitor (`nav2_collision_monitor`). `core` is the pure check;
`node` wires it to the bus.
"""
