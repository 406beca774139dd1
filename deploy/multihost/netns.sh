#!/usr/bin/env bash
# footpath on several hosts, made with network namespaces on one machine.
#
#   deploy/multihost/netns.sh up [--secure] [--no-routers]   three hosts + a router on each
#   deploy/multihost/netns.sh down                           stop everything in them, delete them
#   deploy/multihost/netns.sh status                         namespaces, addresses, processes
#   deploy/multihost/netns.sh cut HOST | restore HOST        unplug / replug one host's cable
#   deploy/multihost/netns.sh addr HOST                      print the host's address (10.77.0.X)
#
# Hosts: sim (10.77.0.1), nav (10.77.0.2), rec (10.77.0.3), each a namespace `<prefix>-<host>`
# with one interface `eth0` on 10.77.0.0/24. The cables end in a fourth namespace
# `<prefix>-hub` that holds a bridge (no address), so nothing is added to the caller's own
# network namespace and `cut` is a plain `ip link set down` of the host's port on the hub.
# Each host runs a Zenoh router (deploy/multihost/router-<host>.json5, or with --secure a TLS +
# access-control router derived from deploy/secure/router.json5) that listens on its address;
# services on a host connect to their own router (see run_stack.sh).
#
# Environment: FOOTPATH_NETNS_PREFIX (default "fp") names the namespaces, so tests can run beside
# a stack a user brought up; FOOTPATH_RUN_DIR (default runs/multihost/<prefix>) keeps router logs
# and pid files. Needs root (ip netns) and iproute2.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
PREFIX="${FOOTPATH_NETNS_PREFIX:-fp}"
RUN_DIR="${FOOTPATH_RUN_DIR:-$ROOT/runs/multihost/$PREFIX}"
PY="${FOOTPATH_PYTHON:-$ROOT/.venv/bin/python}"
HOSTS=(sim nav rec)
PORT=7447

die() { echo "netns.sh: $*" >&2; exit 1; }

host_addr() {
    case "$1" in
        sim) echo 10.77.0.1 ;;
        nav) echo 10.77.0.2 ;;
        rec) echo 10.77.0.3 ;;
        *) die "unknown host '$1' (hosts: ${HOSTS[*]})" ;;
    esac
}

ns() { echo "$PREFIX-$1"; }

need_root() {
    [[ $(id -u) -eq 0 ]] || die "must run as root (ip netns needs CAP_SYS_ADMIN)"
    command -v ip >/dev/null || die "iproute2 ('ip') is not installed"
}

exists() { ip netns list | awk '{print $1}' | grep -qx "$1"; }

listening() { # host: true once its router's port is open inside the namespace
    ip netns exec "$(ns "$1")" ss -Hltn "sport = :$PORT" 2>/dev/null | grep -q .
}

router_config() { # host, secure(0/1) -> path of the router config to run
    local host="$1" secure="$2"
    if [[ "$secure" == 1 ]]; then
        local out="$RUN_DIR/router-$host.secure.json5"
        "$PY" -m services.runtime.netns secure-router-config --host "$host" --out "$out" >/dev/null
        echo "$out"
    else
        echo "$HERE/router-$host.json5"
    fi
}

start_router() { # host, secure
    local host="$1" cfg
    cfg="$(router_config "$host" "$2")"
    # setsid: the router leaves this script's process group, so ^C here does not kill it;
    # `down` finds it again through `ip netns pids`.
    (cd "$ROOT" && exec ip netns exec "$(ns "$host")" setsid "$PY" -m services.runtime.router \
        --config "$cfg" >"$RUN_DIR/router-$host.log" 2>&1 </dev/null) &
    echo $! >"$RUN_DIR/router-$host.pid"
}

dead_peer_fast() { # namespace: a TCP peer behind a cut cable is given up in ~0.3 s
    # Zenoh's TCP links set SO_LINGER (10 s) and close the socket on the router's receive
    # threads. When a link dies with bytes still unsent (a cable cut under a sensor stream),
    # that close() blocks until the bytes drain or 10 s pass, and the host's router stops
    # routing meanwhile, local traffic included: the simulator's poses stopped reaching a
    # client on its own host for the whole of a 3 s cut. So the kernel, not the linger, ends
    # such a connection: retransmissions start 10 ms after a lost segment (rto_min on the
    # hosts' subnet) and the connection is reset once its oldest unacknowledged byte is
    # 200 ms old (tcp_retries2=0, per namespace). Zenoh's keep-alives (every 125 ms) mean a
    # cut is always noticed this way, before the routers' 0.5 s lease; a close then has
    # nothing to wait for. The caller's own namespace is not touched.
    local n="$1"
    ip netns exec "$n" sysctl -qw net.ipv4.tcp_retries2=0
    ip -n "$n" route change 10.77.0.0/24 dev eth0 rto_min 10ms
}

up() {
    local secure=0 routers=1
    for arg in "$@"; do
        case "$arg" in
            --secure) secure=1 ;;
            --no-routers) routers=0 ;;
            *) die "unknown option '$arg' for up" ;;
        esac
    done
    need_root
    for h in "${HOSTS[@]}" hub; do
        exists "$(ns "$h")" && die "namespace $(ns "$h") already exists: run '$0 down' first"
    done
    mkdir -p "$RUN_DIR"
    local hub
    hub="$(ns hub)"
    ip netns add "$hub"
    ip -n "$hub" link set lo up
    ip -n "$hub" link add br0 type bridge
    ip -n "$hub" link set br0 up
    for h in "${HOSTS[@]}"; do
        local n
        n="$(ns "$h")"
        ip netns add "$n"
        ip -n "$n" link set lo up
        # Both ends are created directly inside the namespaces: the caller's namespace never
        # sees them, so names cannot clash with its interfaces.
        ip link add eth0 netns "$n" type veth peer name "$h" netns "$hub"
        ip -n "$n" addr add "$(host_addr "$h")/24" dev eth0
        ip -n "$n" link set eth0 up
        dead_peer_fast "$n"
        ip -n "$hub" link set "$h" master br0
        ip -n "$hub" link set "$h" up
    done
    if [[ "$routers" == 1 ]]; then
        for h in "${HOSTS[@]}"; do start_router "$h" "$secure"; done
        local deadline=$((SECONDS + 20))
        for h in "${HOSTS[@]}"; do
            until listening "$h"; do
                if ((SECONDS > deadline)); then
                    cat "$RUN_DIR/router-$h.log" >&2 || true
                    die "router on $h ($(host_addr "$h"):$PORT) did not start listening"
                fi
                sleep 0.1
            done
        done
    fi
    echo "hosts up (prefix $PREFIX): sim 10.77.0.1, nav 10.77.0.2, rec 10.77.0.3; logs in $RUN_DIR"
}

stop_ns_processes() { # namespace: TERM everything running in it, KILL what is left after 3 s
    local n="$1" pids
    pids="$(ip netns pids "$n" 2>/dev/null || true)"
    [[ -z "$pids" ]] && return 0
    # shellcheck disable=SC2086
    kill -TERM $pids 2>/dev/null || true
    for _ in $(seq 30); do
        pids="$(ip netns pids "$n" 2>/dev/null || true)"
        [[ -z "$pids" ]] && return 0
        sleep 0.1
    done
    # shellcheck disable=SC2086
    kill -KILL $pids 2>/dev/null || true
}

down() {
    need_root
    for h in "${HOSTS[@]}" hub; do
        local n
        n="$(ns "$h")"
        if exists "$n"; then
            stop_ns_processes "$n"
            ip netns del "$n"
        fi
    done
    rm -f "$RUN_DIR"/*.pid
    echo "hosts down (prefix $PREFIX)"
}

status() {
    for h in "${HOSTS[@]}"; do
        local n
        n="$(ns "$h")"
        if exists "$n"; then
            local link
            link="$(ip -n "$(ns hub)" -br link show "$h" 2>/dev/null | awk '{print $2}')"
            echo "$h: $n $(host_addr "$h") cable ${link:-?} pids: $(ip netns pids "$n" | xargs)"
        else
            echo "$h: absent"
        fi
    done
}

set_cable() { # host, up|down
    need_root
    host_addr "$1" >/dev/null
    exists "$(ns hub)" || die "hosts are not up"
    ip -n "$(ns hub)" link set "$1" "$2"
}

cmd="${1:-}"
shift || true
case "$cmd" in
    up) up "$@" ;;
    down) down ;;
    status) status ;;
    cut) set_cable "${1:?host}" down ;;
    restore) set_cable "${1:?host}" up ;;
    addr) host_addr "${1:?host}" ;;
    *) die "usage: $0 up [--secure] [--no-routers] | down | status | cut HOST | restore HOST | addr HOST" ;;
esac
