#!/usr/bin/env bash
# Load test of terragrid-server: starts it on a free loopback port, posts the shared KITTI scans
# along a straight 5 km path (1000 scans × 5 m) with bench_server, prints latency (and where it
# goes inside the server: the Server-Timing stages), throughput, octree insertion and lag, tile
# latency under load and the server's peak RSS, then stops it.
#
# Right before, it runs bench_segmentation's steady one-thread benchmark (BM_SegmentScan/1/0) on
# the same machine, and its last line is POST → labels median over that time (issue 15: ≤ 1.5 at
# 20 Hz). SEG_BENCH=0 skips it (no ratio line).
#
# Usage: scripts/bench_server.sh [BUILD_DIR] [bench_server args...] [-- terragrid-server args...]
#   (default BUILD_DIR: build)
#   e.g. scripts/bench_server.sh build --scans 1000            (as fast as the server answers)
#        scripts/bench_server.sh build --scans 300 --rate 20 --step 0.86   (paced at 20 scans/s)
#        scripts/bench_server.sh build --scans 300 --rate 20 -- --set octree.enabled=false
#   SERVER=path/to/terragrid-server runs another server binary against this build's client
#   (interleaved comparisons of two builds).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
. "$here/scripts/lib/start_server.sh"
require_built "${1:-build}" terragrid-server bench_server bench_segmentation
[ $# -gt 0 ] && shift
bench_args=()
while [ $# -gt 0 ] && [ "$1" != "--" ]; do
  bench_args+=("$1")
  shift
done
[ $# -gt 0 ] && shift  # the "--"
server="${SERVER:-$build/bin/terragrid-server}"
bench="$build/bin/bench_server"

seg_ms=""
if [ "${SEG_BENCH:-1}" != 0 ]; then
  seg_json="$(mktemp)"
  echo "bench_segmentation BM_SegmentScan/1/0 (load $(cut -d' ' -f1-3 /proc/loadavg))"
  "$build/bin/bench_segmentation" --benchmark_filter='^BM_SegmentScan/1/0/' \
    --benchmark_format=json >"$seg_json" 2>/dev/null
  seg_ms="$(/usr/bin/python3 -c '
import json, sys
b = json.load(open(sys.argv[1]))["benchmarks"][0]
scale = {"ns": 1e-6, "us": 1e-3, "ms": 1.0, "s": 1e3}[b["time_unit"]]
print("%.3f" % (b["real_time"] * scale))' "$seg_json")"
  rm -f "$seg_json"
  echo "segmentation alone       $seg_ms ms per scan (one thread, steady state)"
fi

out="$(mktemp)"
trap 'cleanup_server; rm -f "$out"' EXIT
start_server "$server" "$@"
echo "server $url (pid $pid; load $(cut -d' ' -f1-3 /proc/loadavg))"
status=0
"$bench" --url "$url" --pid "$pid" "${bench_args[@]}" | tee "$out" || status=$?
if [ -n "$seg_ms" ]; then
  post_ms="$(awk '/^POST->labels/ {print $3; exit}' "$out")"
  if [ -n "$post_ms" ]; then
    echo "load $(cut -d' ' -f1-3 /proc/loadavg)"
    awk -v p="$post_ms" -v s="$seg_ms" \
      'BEGIN {printf "POST->labels median / segmentation alone: %.2f ms / %.2f ms = %.2fx\n", p, s, p / s}'
  fi
fi
exit $status
