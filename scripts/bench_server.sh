#!/usr/bin/env bash
# Load test of terragrid-server: starts it on a free loopback port, posts the shared KITTI scans
# along a straight 5 km path (1000 scans × 5 m) with bench_server, prints latency, throughput,
# octree insertion and lag, tile latency under load and the server's peak RSS, then stops it.
# Usage: scripts/bench_server.sh [BUILD_DIR] [bench_server args...]   (default BUILD_DIR: build)
#   e.g. scripts/bench_server.sh build --scans 1000            (as fast as the server answers)
#        scripts/bench_server.sh build --scans 300 --rate 20   (paced at 20 scans/s)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
. "$here/scripts/lib/start_server.sh"
require_built "${1:-build}" terragrid-server bench_server
[ $# -gt 0 ] && shift
server="$build/bin/terragrid-server"
bench="$build/bin/bench_server"
trap cleanup_server EXIT
start_server "$server"
echo "server $url (pid $pid)"
"$bench" --url "$url" --pid "$pid" "$@"
