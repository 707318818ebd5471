#!/usr/bin/env bash
# The connection and locking figures of issue 11, each against a fresh terragrid-server on a free
# loopback port (bench/bench_connections.cpp):
#   readers: 3 posters at 10 Hz + a tile reader + an octree .bt reader → tile and .bt p99;
#   slow:    a 10 Hz poster without and with 256 slow/idle connections (interleaved phases) →
#            POST→labels p99 difference, /healthz under the crowd, then SIGTERM with the crowd
#            open → exit time.
# Usage: scripts/bench_connections.sh [BUILD_DIR] [--seconds S] [--slow N]   (default: build, 10, 256)
# Uses the KITTI scans of ../shared when present, else synthetic scans. Prints the load average
# before and after each part (the figures depend on what else runs on the machine).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
. "$here/scripts/lib/start_server.sh"
require_built "${1:-build}" terragrid-server bench_connections
[ $# -gt 0 ] && shift
server="$build/bin/terragrid-server"
bench="$build/bin/bench_connections"
trap cleanup_server EXIT
echo "== readers: 3 posters at 10 Hz, tiles and .bt (load average $(cut -d' ' -f1-3 /proc/loadavg))"
start_server "$server"
"$bench" --url "$url" --mode readers "$@"
stop_server || true
echo "== slow: 10 Hz poster with and without slow/idle connections, then SIGTERM (load average $(cut -d' ' -f1-3 /proc/loadavg))"
start_server "$server"
"$bench" --url "$url" --mode slow --pid "$pid" "$@"
status=0
wait "$pid" || status=$?
pid=""
echo "server exit status $status (load average $(cut -d' ' -f1-3 /proc/loadavg))"
