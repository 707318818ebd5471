#!/usr/bin/env bash
# Segmentation speed on the shared KITTI scans: the Google Benchmark program (steady state on 1
# and 2 threads, first scan of a fresh segmenter, state size, allocations per scan), then the
# first scan of five fresh terragrid-eval processes (what a new process pays).
#   scripts/bench_segmentation.sh [build-dir]
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${1:-$here/build}"
seq="$here/../shared/data/semantickitti/sequences/00"
if [ ! -d "$seq/velodyne" ]; then
  echo "bench_segmentation: shared KITTI scans not found at $seq" >&2
  exit 1
fi
"$build/bin/bench_segmentation" --benchmark_repetitions=5 --benchmark_report_aggregates_only=true \
  --benchmark_min_time=2
echo
echo "first scan of a new process (terragrid-eval --frames 0, one thread), ms:"
for i in 1 2 3 4 5; do
  "$build/bin/terragrid-eval" --sequence "$seq" --frames 0 --json --set segmentation.thread_count=1 |
    /usr/bin/python3 -c 'import json,sys; print("  %.2f" % json.load(sys.stdin)["timing_ms"]["max"])'
done
