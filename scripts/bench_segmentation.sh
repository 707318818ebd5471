#!/usr/bin/env bash
# Segmentation speed on the shared KITTI scans: the Google Benchmark program (steady state on 1
# and 2 threads, first scan of a fresh segmenter, state size, allocations per scan), then the
# first scan of five fresh terragrid-eval processes (what a new process pays); then, when the
# reference builds are there (../shared/baselines/), the side-by-side ratios against GroundGrid
# and Patchwork++ (../shared/tools/reference_ratio.sh, interleaved rounds), as the last lines.
#   scripts/bench_segmentation.sh [build-dir]      env: ROUNDS, COLD_ROUNDS, STOCK (of the ratio)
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

ratio="$here/../shared/tools/reference_ratio.sh"
baselines="$here/../shared/baselines"
if [ -x "$ratio" ] && [ -x "$baselines/gg_driver" ] && [ -x "$baselines/pwpp_driver" ]; then
  echo
  echo "side by side with the reference builds ($ratio; load: $(cut -d' ' -f1-3 /proc/loadavg)):"
  # Its summary goes last: the ratios are the last lines of this script's output.
  "$ratio" "$build/bin" "$baselines"
else
  echo
  echo "reference builds not found ($ratio, $baselines/gg_driver): no side-by-side ratios"
fi
