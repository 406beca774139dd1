#!/usr/bin/env bash
# The whole footpath stack over the three hosts of netns.sh.
#
#   deploy/multihost/stack.sh up [--world office] [--map live|static]   hosts + every service
#   deploy/multihost/stack.sh watch [HOST] [--goal X,Y]                 send a goal from HOST
#   deploy/multihost/stack.sh down                                       stop it all, remove hosts
#
# `up` makes the hosts (netns.sh up) and starts the simulator on sim; mapper, planner and
# controller on nav; the recorder on rec, each connected to its own host's router, with the
# per-launch settings `make up` uses (services/stack/multihost.py). Logs and the recording go
# to runs/multihost-<UTC stamp>/. `watch HOST` (default sim) runs a mission client on that host:
# it sends the world's default goal (or --goal) and prints poses, velocity commands, contacts
# and the controller's status as JSON lines until the goal is reached.
# FOOTPATH_NETNS_PREFIX means the same as for netns.sh. Needs root.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
PREFIX="${FOOTPATH_NETNS_PREFIX:-fp}"
PY="${FOOTPATH_PYTHON:-$ROOT/.venv/bin/python}"

cd "$ROOT"
cmd="${1:-}"
shift || true
case "$cmd" in
    up|down) exec "$PY" -m services.stack.multihost "$cmd" "$@" ;;
    watch)
        host=sim
        if [[ $# -gt 0 && "$1" != -* ]]; then host="$1"; shift; fi
        addr="$("$HERE/netns.sh" addr "$host")"
        exec ip netns exec "$PREFIX-$host" "$PY" -m services.stack.multihost watch \
            --connect "tcp/$addr:7447" "$@" ;;
    *) echo "usage: $0 up [--world W] [--map live|static] | watch [HOST] [--goal X,Y] | down" >&2
       exit 2 ;;
esac
