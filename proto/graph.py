"""The process graph as data: which node publishes, serves and reads which topic.

Topics and their delivery are declared once in `proto.keys`; this module declares the nodes
(one per process, plus the user-facing clients) and what each one reads and writes. Everything
else derives from the two:

- the router's latest-value store keeps every latched topic (`stored_topics`);
- the security profile's publish rules (`deploy/secure/router.json5`) must give each topic's
  `publishers` roles, and only them, the right to publish it (a test compares them);
- the README's key table lists every topic with its type (a test compares them);
- `footpath graph` prints the graph (text, `--json`, `--dot`, `--png`/`--svg`);
- a `Node` of a declared service refuses to publish or subscribe to a topic its declaration
  does not list (`GraphError`), so the declaration cannot drift from the code.

Every node also publishes its `diagnostics` and holds an `alive` token, and reads the
simulator's `Clock` (the stack's time) and lockstep `Step`s: those are implied, not listed.
A node with a `lockstep_timeout_s` is a lockstep participant (`services.runtime.lockstep`):
it answers each step on its own `ack` topic, and the simulator's barrier waits for it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Final

from proto import keys
from proto.keys import Service, Topic


class GraphError(RuntimeError):
    """A node used a topic that its declaration in `proto.graph` does not list."""


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph: its topics out (published), in (read) and services served."""

    name: str
    doc: str
    publishes: tuple[Topic, ...] = ()
    reads: tuple[Topic, ...] = ()  # subscribed to or fetched
    serves: tuple[Service, ...] = ()
    reads_everything: bool = False  # the recorder: every key under footpath/**
    role: str = ""  # security role of its certificate ("" = the node's name)
    # A lockstep participant: the simulator's barrier waits for its acknowledgement of every
    # step, up to this many wall seconds before it names it in the run's failure (0 = not one).
    lockstep_timeout_s: float = 0.0
    # A pipelined participant answers step k before it takes in what k releases, with the
    # outputs it had published by then: its work on period k's samples runs beside the
    # simulator's next period, and what it publishes from them is released at step k+2
    # instead of k+1. Still the same samples at the same steps in every run.
    lockstep_pipelined: bool = False

    def security_role(self) -> str:
        return self.role or self.name


NODES: Final[tuple[NodeSpec, ...]] = (
    NodeSpec(
        "sim",
        "MuJoCo simulator: owns the clock, walks the robot, senses the world",
        publishes=(
            keys.CLOCK,
            keys.POSE,
            keys.SCAN,
            keys.CLOUD,
            keys.DEPTH,
            keys.CONTACT,
            keys.GOTO_STATUS,
            keys.FOOTSTEP,
            keys.WALKER,
            keys.PEOPLE,
            keys.STEP,
            keys.LOCKSTEP,
        ),
        # Commands from the controller, or from the collision monitor where the stack has
        # one (`[sim] command_from`); footstep plans from the controller.
        reads=(keys.CMD_VEL, keys.MONITOR_CMD_VEL, keys.FOOTSTEP_CMD, keys.GOTO),
    ),
    NodeSpec(
        "mapper",
        "map files and sensors -> occupancy, heights, cost grid, circles",
        publishes=(keys.GRID, keys.COSTMAP, keys.CIRCLES, keys.HEIGHT),
        reads=(keys.SCAN, keys.CLOUD, keys.DEPTH, keys.GRID),  # its own last map on restart
        # A step takes a fraction of a second (a depth cloud, a map publish), but a killed
        # mapper's restart (start-up, the map restored from the bus) must fit: then the run
        # goes on as if nothing happened.
        lockstep_timeout_s=20.0,
        # Its ray tracing is the heaviest work of a step; its maps are published every 0.5 s
        # of simulated time, so one period (50 ms) later costs the planner nothing.
        lockstep_pipelined=True,
    ),
    NodeSpec(
        "planner",
        "A* on the cost grid, OMPL planners among the circles, replanning",
        publishes=(keys.PATH, keys.GOAL_STATUS, keys.FOOTSTEP_PLAN),
        reads=(
            keys.POSE,
            keys.COSTMAP,
            keys.CIRCLES,
            keys.HEIGHT,
            keys.GOAL,
            keys.CONTROLLER_STATUS,
            keys.FOOTSTEP,  # the feet it plans footsteps from
        ),
        serves=(keys.PLAN,),
        lockstep_timeout_s=20.0,  # as the mapper's: a restart (compiled planners load) fits
    ),
    NodeSpec(
        "controller",
        "path following behind a safety gate",
        publishes=(keys.CMD_VEL, keys.CONTROLLER_STATUS, keys.FOOTSTEP_CMD),
        reads=(
            keys.POSE,
            keys.PATH,
            keys.GOAL_STATUS,
            keys.COSTMAP,
            keys.GOAL,
            keys.WALKER,
            keys.FOOTSTEP_PLAN,
            keys.FOOTSTEP,
        ),
        lockstep_timeout_s=10.0,  # a restart fits
    ),
    NodeSpec(
        "monitor",
        "collision monitor: the controller's commands gated by the raw scan",
        publishes=(keys.MONITOR_CMD_VEL,),
        reads=(keys.SCAN, keys.WALKER, keys.CMD_VEL),
        # A participant like the others: it takes the controller's command of period k in at
        # step k+1, so in lockstep a command reaches the walker one period later than the
        # controller sent it (in real time it is gated as it arrives).
        lockstep_timeout_s=10.0,
    ),
    NodeSpec("recorder", "every sample under footpath/** -> MCAP", reads_everything=True),
    NodeSpec(
        "viz",
        "live Rerun bridge",
        reads=(
            keys.GRID,
            keys.COSTMAP,
            keys.CIRCLES,
            keys.HEIGHT,
            keys.PATH,
            keys.GOAL_STATUS,
            keys.FOOTSTEP_PLAN,
            keys.GOAL,
            keys.POSE,
            keys.SCAN,
            keys.GOTO,
            keys.CMD_VEL,
            keys.CONTROLLER_STATUS,
            keys.GOTO_STATUS,
            keys.CONTACT,
            keys.FOOTSTEP,
            keys.WALKER,
            keys.PEOPLE,
        ),
    ),
    NodeSpec(
        "cli",
        "the `footpath` command and `make up`: goals, walks, status",
        publishes=(keys.GOAL, keys.GOTO),
        reads=(
            keys.POSE,
            keys.COSTMAP,
            keys.PATH,
            keys.GOAL_STATUS,
            keys.CONTROLLER_STATUS,
            keys.GOTO_STATUS,
        ),
    ),
    NodeSpec(
        "mission",
        "`footpath mission`: sends one goal and watches the mission",
        publishes=(keys.GOAL,),
        reads=(
            keys.POSE,
            keys.COSTMAP,
            keys.PATH,
            keys.GOAL_STATUS,
            keys.CONTROLLER_STATUS,
            keys.CONTACT,
            keys.FOOTSTEP,
            keys.WALKER,
            keys.PEOPLE,
            keys.LOCKSTEP,
        ),
        role="cli",
        # Joins a lockstep run for its start only: its goal is taken in at the first period.
        lockstep_timeout_s=30.0,
    ),
)
BY_NAME: Final[dict[str, NodeSpec]] = {n.name: n for n in NODES}
# Every node follows the stack's clock; a lockstep participant takes the barrier's steps (and
# answers on its own `ack` topic, like its diagnostics).
IMPLIED_READS: Final[tuple[Topic, ...]] = (keys.CLOCK, keys.STEP)
FAMILIES: Final[tuple[str, ...]] = (keys.DIAGNOSTICS_NAME, keys.ACK_NAME)  # one per service


def lockstep_participants() -> tuple[str, ...]:
    """Every node the simulator's lockstep barrier waits for, when it runs."""
    return tuple(n.name for n in NODES if n.lockstep_timeout_s > 0.0)


def lockstep_timeout_s(name: str) -> float:
    """A participant's declared timeout (s of wall time); 0 for a node that is not one."""
    spec = BY_NAME.get(name)
    return spec.lockstep_timeout_s if spec is not None else 0.0


def lockstep_pipelined(name: str) -> bool:
    """Whether participant `name` answers a step before taking in what it releases."""
    spec = BY_NAME.get(name)
    return spec is not None and spec.lockstep_pipelined


def node(name: str) -> NodeSpec | None:
    """The declaration of service `name`, or None for an undeclared one (tools, test probes)."""
    return BY_NAME.get(name)


def check_publish(service: str, topic: Topic) -> None:
    """Raise `GraphError` if declared `service` may not publish `topic`."""
    spec = BY_NAME.get(service)
    if spec is None or topic.name in FAMILIES or topic in spec.publishes:
        return
    raise GraphError(
        f"service {service!r} publishes {topic.pattern()} but proto/graph.py does not declare "
        f"it among {service}'s outputs"
    )


def check_read(service: str, topic: Topic) -> None:
    """Raise `GraphError` if declared `service` may not read `topic`."""
    spec = BY_NAME.get(service)
    if (
        spec is None
        or spec.reads_everything
        or topic.name in FAMILIES
        or topic in spec.reads
        or topic in IMPLIED_READS
    ):
        return
    raise GraphError(
        f"service {service!r} reads {topic.pattern()} but proto/graph.py does not declare it "
        f"among {service}'s inputs"
    )


def check_serve(service: str, queryable: Service) -> None:
    """Raise `GraphError` if declared `service` may not serve `queryable`."""
    spec = BY_NAME.get(service)
    if spec is None or queryable in spec.serves:
        return
    raise GraphError(
        f"service {service!r} serves {keys.ROOT}/*/{queryable.producer}/{queryable.name} but "
        f"proto/graph.py does not declare it"
    )


def stored_topics() -> tuple[Topic, ...]:
    """Topics whose latest sample the router keeps: every latched one."""
    return tuple(t for t in keys.TOPICS if t.latched)


def producers(topic: Topic) -> list[str]:
    return [n.name for n in NODES if topic in n.publishes]


def consumers(topic: Topic) -> list[str]:
    implied = topic in IMPLIED_READS
    return [n.name for n in NODES if implied or n.reads_everything or topic in n.reads]


def describe() -> dict[str, Any]:
    """The whole graph as plain data (for `footpath graph --json`)."""
    return {
        "topics": [
            {
                "key": t.pattern(),
                "type": t.type.__name__,
                "latched": t.latched,
                "delivery": t.delivery,
                "congestion_control": {
                    mode: "drop" if t.drops(mode) else "block"
                    for mode in ("realtime", "speed", "lockstep")
                },
                "priority": t.priority,
                "recorded": t.recorded,
                "publish_roles": list(t.publishers) or ["any member"],
                "published_by": producers(t),
                "read_by": consumers(t),
            }
            for t in keys.TOPICS
        ],
        "services": [
            {
                "key": f"{keys.ROOT}/*/{s.producer}/{s.name}",
                "request": s.request.__name__,
                "reply": s.reply.__name__,
                "served_by": [n.name for n in NODES if s in n.serves],
            }
            for s in keys.SERVICES
        ],
        "nodes": [
            {
                "name": n.name,
                "doc": n.doc,
                "publishes": [t.pattern() for t in n.publishes],
                "reads": ["footpath/**"] if n.reads_everything else [t.pattern() for t in n.reads],
                "serves": [f"{keys.ROOT}/*/{s.producer}/{s.name}" for s in n.serves],
                "security_role": n.security_role(),
                "lockstep_timeout_s": n.lockstep_timeout_s,
                "lockstep_pipelined": n.lockstep_pipelined,
            }
            for n in NODES
        ],
    }


def to_json() -> str:
    return json.dumps(describe(), indent=1)


def to_dot() -> str:
    """The graph in Graphviz's DOT language: nodes as boxes, topics as ellipses (dashed when
    dropped in real time, bold when latched), edges from publishers and to readers."""
    lines = [
        "digraph footpath {",
        "  rankdir=LR;",
        '  node [fontname="Helvetica", fontsize=10];',
    ]
    for n in NODES:
        lines.append(f'  "{n.name}" [shape=box, style="rounded,filled", fillcolor="#dbe9f6"];')
    for t in keys.TOPICS:
        style = ",".join(
            s for s, on in (("bold", t.latched), ("dashed", t.delivery == "sensor")) if on
        )
        label = f"{t.producer}/{t.name}\\n{t.type.__name__}"
        lines.append(f'  "{t.pattern()}" [shape=ellipse, label="{label}", style="{style}"];')
    for s in keys.SERVICES:
        k = f"{keys.ROOT}/*/{s.producer}/{s.name}"
        label = f"{s.producer}/{s.name}\\n{s.request.__name__} -> {s.reply.__name__}"
        lines.append(f'  "{k}" [shape=diamond, label="{label}"];')
    for n in NODES:
        for t in n.publishes:
            lines.append(f'  "{n.name}" -> "{t.pattern()}";')
        for t in n.reads:
            if t not in n.publishes:
                lines.append(f'  "{t.pattern()}" -> "{n.name}";')
        for s in n.serves:
            lines.append(f'  "{n.name}" -> "{keys.ROOT}/*/{s.producer}/{s.name}" [dir=both];')
        if n.reads_everything:
            lines.append(f'  "footpath/**" [shape=plaintext]; "footpath/**" -> "{n.name}";')
    lines.append("}")
    return "\n".join(lines) + "\n"
