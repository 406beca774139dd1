#!/usr/bin/env bash
# Start footpath services on one of the hosts made by netns.sh, connected to that host's router.
#
#   deploy/multihost/run_stack.sh [--bg] [--secure ROLE] HOST MODULE [ARGS...]
#
#   run_stack.sh sim sim --config deploy/stack.toml                 # simulator on host sim
#   run_stack.sh --bg nav services.planner --config deploy/stack.toml
#   run_stack.sh --bg --secure controller nav services.controller   # TLS client, controller cert
#
# runs `ip netns exec <prefix>-HOST .venv/bin/python -m MODULE --connect <ep> ARGS...` from the
# repository root, where <ep> is tcp/10.77.0.X:7447 (or tls/10.77.0.X:7447 with --secure, which
# also selects deploy/secure/client-ROLE.json5 as the session config). In the foreground the
# service replaces this script; with --bg it runs detached, its output goes to
# <run dir>/<HOST>-<MODULE>.log and its pid is printed. `netns.sh down` stops everything that
# runs on the hosts. FOOTPATH_NETNS_PREFIX and FOOTPATH_RUN_DIR mean the same as for netns.sh.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
PREFIX="${FOOTPATH_NETNS_PREFIX:-fp}"
RUN_DIR="${FOOTPATH_RUN_DIR:-$ROOT/runs/multihost/$PREFIX}"
PY="${FOOTPATH_PYTHON:-$ROOT/.venv/bin/python}"

die() { echo "run_stack.sh: $*" >&2; exit 1; }
usage="usage: $0 [--bg] [--secure ROLE] HOST MODULE [ARGS...]"

bg=0
role=""
while [[ $# -gt 0 ]]; do
    case "$1" in
        --bg) bg=1; shift ;;
        --secure) role="${2:?--secure needs a role}"; shift 2 ;;
        -h|--help) echo "$usage"; exit 0 ;;
        *) break ;;
    esac
done
[[ $# -ge 2 ]] || die "$usage"
host="$1"
module="$2"
shift 2

addr="$("$HERE/netns.sh" addr "$host")"
ns="$PREFIX-$host"
ip netns list | awk '{print $1}' | grep -qx "$ns" || die "host $host ($ns) is not up: run netns.sh up"

args=(-m "$module")
if [[ -n "$role" ]]; then
    session="deploy/secure/client-$role.json5"
    [[ -f "$ROOT/$session" ]] || die "no session config $session for role '$role'"
    args+=(--connect "tls/$addr:7447" --set "runtime.zenoh_config=\"$session\"")
else
    args+=(--connect "tcp/$addr:7447")
fi
args+=("$@")

cd "$ROOT"
if [[ "$bg" == 1 ]]; then
    mkdir -p "$RUN_DIR"
    log="$RUN_DIR/$host-${module//\//_}.log"
    ip netns exec "$ns" setsid "$PY" "${args[@]}" >"$log" 2>&1 </dev/null &
    echo $!
else
    exec ip netns exec "$ns" "$PY" "${args[@]}"
fi
