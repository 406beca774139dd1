"""The supervisord configuration of the default stack: three groups, stopped in order.

supervisord stops one group at a time (at least one second of its loop each), so the stack
has three: every service in one group (stopped together), then the recorder (it takes in
the services' last samples), then the router.
"""

from __future__ import annotations

import configparser
from pathlib import Path

from services.stack.stackfile import DEFAULT_STACK, load_stack
from services.stack.supervise import render_supervisord


def test_services_stop_together_before_the_recorder_and_the_router(tmp_path: Path) -> None:
    stack = load_stack(DEFAULT_STACK)
    conf = configparser.ConfigParser(interpolation=None)
    conf.read_string(render_supervisord(stack, tmp_path, {}))
    groups = {
        name.split(":", 1)[1]: (int(conf[name]["priority"]), conf[name]["programs"].split(","))
        for name in conf.sections()
        if name.startswith("group:")
    }
    enabled = {p.name for p in stack.processes if p.enabled}
    programs = {name.split(":", 1)[1] for name in conf.sections() if name.startswith("program:")}
    assert programs == enabled
    assert sorted(n for _, names in groups.values() for n in names) == sorted(enabled)
    # Lower priority starts first and stops last.
    order = [names for _, names in sorted(groups.values())]
    assert order[0] == ["router"] and order[1] == ["recorder"]
    assert set(order[2]) == enabled - {"router", "recorder"} and {"sim", "controller"} <= set(
        order[2]
    )
