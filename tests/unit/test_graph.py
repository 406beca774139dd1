"""The declared graph (`proto.keys`, `proto.graph`) and what is derived from it never drift.

The router's store, the security profile's publish rules and the README's key table are
checked against the declaration; a declared service that uses an undeclared topic is refused.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from proto import graph, keys
from services.runtime import router
from services.runtime.config import REPO_ROOT

SECURE_ROUTER = REPO_ROOT / "deploy" / "secure" / "router.json5"
README = REPO_ROOT / "README.md"


def test_the_router_stores_exactly_the_latched_topics() -> None:
    latched = {t.pattern() for t in keys.TOPICS if t.latched}
    assert {t.pattern() for t in router.STORED} == latched
    assert keys.GRID.pattern() in latched and keys.POSE.pattern() not in latched


def _publish_roles(acl: dict, key: str) -> set[str]:
    """Roles (certificate names, or "any member") that the ACL lets put on `key`."""
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s for s in acl["subjects"]}
    roles: set[str] = set()
    ke = zenoh.KeyExpr(key)
    for policy in acl["policies"]:
        for rid in policy["rules"]:
            r = rules[rid]
            if r["permission"] != "allow" or "ingress" not in r["flows"]:
                continue
            if "put" not in r["messages"]:
                continue
            if not any(zenoh.KeyExpr(p).intersects(ke) for p in r["key_exprs"]):
                continue
            for sid in policy["subjects"]:
                names = subjects[sid].get("cert_common_names")
                if sid == "routers":
                    continue  # routers forward what their clients were allowed to publish
                roles |= set(names) if names else {"any member"}
    return roles


def test_the_security_profile_gives_publish_rights_as_declared() -> None:
    tree = json.loads(str(zenoh.Config.from_file(str(SECURE_ROUTER))))
    acl = tree["access_control"]
    assert acl["default_permission"] == "deny"
    for t in keys.TOPICS:
        key = t.key("r1")
        want = set(t.publishers) or {"any member"}
        assert _publish_roles(acl, key) == want, f"{key}: the ACL disagrees with proto.keys"
    # Diagnostics and liveliness of any service are open to every member.
    assert _publish_roles(acl, keys.diagnostics("mapper").key("r1")) == {"any member"}
    assert _publish_roles(acl, keys.ack("planner").key("r1")) == {"any member"}
    # Every declared node's role exists in the profile (a certificate per role).
    for role in {n.security_role() for n in graph.NODES}:
        assert (REPO_ROOT / "deploy" / "secure" / f"client-{role}.json5").exists(), role


def _readme_key_rows() -> list[tuple[set[str], set[str]]]:
    """(keys, type names) of each row of the README's key table."""
    rows = []
    for line in README.read_text().splitlines():
        if not line.startswith("| `footpath/digit/"):
            continue
        cells = line.split("|")
        first: str | None = None
        found: set[str] = set()
        for tok in re.findall(r"`([^`]+)`", cells[1]):
            if tok.startswith("footpath/"):
                first = tok
                found.add(tok)
            elif tok.startswith(".../"):
                assert first is not None
                found.add("/".join(first.split("/")[:2]) + "/" + tok.removeprefix(".../"))
            else:  # a bare topic name: same producer as the row's first key
                assert first is not None
                found.add("/".join(first.split("/")[:3]) + "/" + tok)
        types = set(re.findall(r"`([A-Za-z]+)`", cells[2]))
        rows.append((found, types))
    return rows


def test_the_readme_key_table_lists_every_declared_topic_and_nothing_else() -> None:
    rows = _readme_key_rows()
    assert rows, "no key table in README.md"
    listed = {k for ks, _ in rows for k in ks if "<" not in k}
    declared = {t.key() for t in keys.TOPICS} | {s.key() for s in keys.SERVICES}
    assert declared - listed == set(), "declared but missing from the README's key table"
    assert listed - declared == set(), "in the README's key table but not declared"
    for t in keys.TOPICS:
        types = set().union(*(ty for ks, ty in rows if t.key() in ks))
        assert t.type.__name__ in types, f"{t.key()}: README does not say {t.type.__name__}"


def test_a_declared_service_may_not_use_an_undeclared_topic() -> None:
    with pytest.raises(graph.GraphError, match=r"planner.*cmd_vel"):
        graph.check_publish("planner", keys.CMD_VEL)
    with pytest.raises(graph.GraphError, match=r"sim.*costmap"):
        graph.check_read("sim", keys.COSTMAP)
    with pytest.raises(graph.GraphError, match=r"mapper.*plan"):
        graph.check_serve("mapper", keys.PLAN)
    graph.check_publish("controller", keys.CMD_VEL)
    graph.check_read("planner", keys.CLOCK)  # every node follows the clock
    graph.check_publish("planner", keys.diagnostics("planner"))
    graph.check_read("recorder", keys.CMD_VEL)  # the recorder reads everything
    graph.check_publish("probe", keys.CMD_VEL)  # undeclared tools and test probes are free


def test_a_declared_node_refuses_an_undeclared_publisher(router_endpoint: str) -> None:
    from services.runtime.node import Node
    from tests.support import runtime_for

    with Node("planner", runtime_for(router_endpoint, robot="gr1")) as node:
        with pytest.raises(graph.GraphError):
            node.publisher(keys.CMD_VEL)
        assert node.publisher(keys.PATH).topic.latched  # latched as declared


def test_footpath_graph_prints_text_json_and_a_picture(tmp_path: Path) -> None:
    def cli(*args: str) -> str:
        out = subprocess.run(
            [sys.executable, "-m", "services", "graph", *args],
            capture_output=True,
            text=True,
            check=True,
            timeout=60,
        )
        return out.stdout

    assert "footpath/*/controller/cmd_vel" in cli()
    d = json.loads(cli("--json"))
    cmd = next(t for t in d["topics"] if t["key"] == "footpath/*/controller/cmd_vel")
    assert cmd["published_by"] == ["controller"] and "sim" in cmd["read_by"]
    assert cmd["publish_roles"] == ["controller"]
    pose = next(t for t in d["topics"] if t["key"] == "footpath/*/sim/pose")
    assert pose["congestion_control"] == {"realtime": "drop", "speed": "block", "lockstep": "block"}
    assert {n["name"] for n in d["nodes"]} >= {"sim", "mapper", "planner", "controller"}
    assert "lockstep participants (timeout): mapper (20 s)" in cli()
    assert graph.lockstep_participants() == (
        "mapper",
        "planner",
        "controller",
        "monitor",
        "mission",
    )
    assert cli("--dot").startswith("digraph footpath {")
    if shutil.which("dot") is None:
        pytest.skip("Graphviz's dot is not installed (make setup installs it)")
    png = tmp_path / "graph.png"
    cli("--png", str(png))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
