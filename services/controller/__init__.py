"""The controller service: the thesis's PD heading controller, a pursuit tracker, goal checks
and a safety gate (pure cores), and the node that wires them to the bus."""
