#!/usr/bin/env bash
# The connection and locking figures of issue 11, each against a fresh terragrid-server on a free
# loopback port (bench/bench_connections.cpp):
#   readers: 3 posters at 10 Hz + a tile reader + an octree .bt reader → tile and .bt p99;
#   slow:    a 10 Hz poster without and with 256 slow/idle connections (interleaved phases) →
#            POST→labels p99 difference, /healthz under the crowd, then SIGTERM with the crowd
#            open → exit time.
# Usage: scripts/bench_connections.sh [BUILD_DIR] [--seconds S] [--slow N]   (default: build, 10, 256)
# Uses the KITTI scans of ../shared when present, else synthetic scans.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${1:-build}"
[ $# -gt 0 ] && shift
case "$build" in /*) ;; *) build="$here/$build" ;; esac
server="$build/bin/terragrid-server"
bench="$build/bin/bench_connections"
for b in "$server" "$bench"; do
  [ -x "$b" ] || { echo "bench_connections.sh: $b not built (cmake --build $build --target terragrid-server bench_connections)" >&2; exit 1; }
done
pid=""
out="$(mktemp)"
trap '[ -n "$pid" ] && kill -TERM "$pid" 2>/dev/null; [ -n "$pid" ] && wait "$pid" 2>/dev/null; rm -f "$out" "$out.err"' EXIT
start_server() {
  : >"$out"
  "$server" --port 0 >"$out" 2>"$out.err" &
  pid=$!
  url=""
  for _ in $(seq 1 300); do
    url="$(grep -o 'http://[^ ]*' "$out" || true)"
    [ -n "$url" ] && break
    sleep 0.1
  done
  [ -n "$url" ] || { echo "bench_connections.sh: server did not start" >&2; cat "$out.err" >&2; exit 1; }
}
echo "== readers: 3 posters at 10 Hz, tiles and .bt"
start_server
"$bench" --url "$url" --mode readers "$@"
kill -TERM "$pid"; wait "$pid" || true; pid=""
echo "== slow: 10 Hz poster with and without slow/idle connections, then SIGTERM"
start_server
"$bench" --url "$url" --mode slow --pid "$pid" "$@"
wait "$pid"; status=$?; pid=""
echo "server exit status $status"
