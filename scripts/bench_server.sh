#!/usr/bin/env bash
# Load test of terragrid-server: starts it on a free loopback port, posts the shared KITTI scans
# along a straight 5 km path (1000 scans × 5 m) with bench_server, prints latency, throughput,
# octree insertion and lag, tile latency under load and the server's peak RSS, then stops it.
# Usage: scripts/bench_server.sh [BUILD_DIR] [bench_server args...]   (default BUILD_DIR: build)
#   e.g. scripts/bench_server.sh build --scans 1000            (as fast as the server answers)
#        scripts/bench_server.sh build --scans 300 --rate 20   (paced at 20 scans/s)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${1:-build}"
[ $# -gt 0 ] && shift
case "$build" in /*) ;; *) build="$here/$build" ;; esac
server="$build/bin/terragrid-server"
bench="$build/bin/bench_server"
for b in "$server" "$bench"; do
  [ -x "$b" ] || { echo "bench_server.sh: $b not built (cmake --build $build --target terragrid-server bench_server)" >&2; exit 1; }
done
out="$(mktemp)"
"$server" --port 0 >"$out" 2>"$out.err" &
pid=$!
trap 'kill -TERM $pid 2>/dev/null || true; wait $pid 2>/dev/null || true; rm -f "$out" "$out.err"' EXIT
url=""
for _ in $(seq 1 300); do
  url="$(grep -o 'http://[^ ]*' "$out" || true)"
  [ -n "$url" ] && break
  sleep 0.1
done
[ -n "$url" ] || { echo "bench_server.sh: server did not start" >&2; cat "$out.err" >&2; exit 1; }
echo "server $url (pid $pid)"
"$bench" --url "$url" --pid "$pid" "$@"
