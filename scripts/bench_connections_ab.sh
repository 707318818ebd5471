#!/usr/bin/env bash
# Two terragrid-server binaries under the same load, interleaved: rounds of bench_connections
# (--mode readers by default) against a fresh server of each binary in turn (A B, then B A, ...),
# every latency kept (--samples) and pooled per binary, so the machine's noise hits both alike.
# Prints p50/p95/p99/max per series and binary, and the load average of every run.
# Usage: scripts/bench_connections_ab.sh OLD_SERVER NEW_SERVER [--rounds 4] [--build build]
#                                        [bench_connections options: --mode, --seconds, ...]
# A server binary of another tree is started with its own tree's config/default.json when it
# lies in <tree>/build*/bin (otherwise with this tree's).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
. "$here/scripts/lib/start_server.sh"
[ $# -ge 2 ] || { sed -n '2,9p' "$0"; exit 2; }
servers=("$1" "$2")
shift 2
rounds=4
build_dir=build
args=()
while [ $# -gt 0 ]; do
  case "$1" in
    --rounds) rounds="$2"; shift 2 ;;
    --build) build_dir="$2"; shift 2 ;;
    *) args+=("$1"); shift ;;
  esac
done
require_built "$build_dir" bench_connections
bench="$build/bin/bench_connections"
for s in "${servers[@]}"; do [ -x "$s" ] || { echo "$0: $s is not a binary" >&2; exit 1; }; done
configOf() {  # the config of the tree the binary was built in
  local tree
  tree="$(cd "$(dirname "$1")/../.." && pwd)"
  if [ -f "$tree/config/default.json" ]; then echo "$tree/config/default.json"; else
    echo "$here/config/default.json"; fi
}
samples="$(mktemp -d)"
trap 'cleanup_server; rm -rf "$samples"' EXIT
names=(A B)
echo "A = ${servers[0]}"
echo "B = ${servers[1]}"
for r in $(seq 1 "$rounds"); do
  order=(0 1)
  [ $((r % 2)) -eq 0 ] && order=(1 0)
  for i in "${order[@]}"; do
    load="$(cut -d' ' -f1-3 /proc/loadavg)"
    start_server "${servers[$i]}" --config "$(configOf "${servers[$i]}")" --set server.log_level=warn
    out="$("$bench" --url "$url" --samples "$samples/${names[$i]}" "${args[@]}" 2>&1)" || true
    stop_server || true
    echo "round $r ${names[$i]} (load average $load): $(echo "$out" | grep -c . ) lines"
    echo "$out" | grep -E 'failed|octree:' | sed 's/^/    /'
  done
done
echo "== pooled over $rounds rounds (load average now $(cut -d' ' -f1-3 /proc/loadavg))"
for series in $(cut -d' ' -f1 "$samples/A" "$samples/B" 2>/dev/null | sort -u); do
  for n in A B; do
    awk -v s="$series" '$1 == s { print $2 }' "$samples/$n" | sort -g | awk -v s="$series" -v n="$n" '
      { v[NR] = $1 }
      function q(p,  i) { i = int(p * (NR - 1) + 1.5); if (i > NR) i = NR; return v[i] }
      END { if (NR) printf "%-15s %s  n %5d  p50 %7.1f  p95 %7.1f  p99 %7.1f  max %7.1f ms\n",
                           s, n, NR, q(0.5), q(0.95), q(0.99), v[NR] }'
  done
done
