#!/usr/bin/env bash
# Segmentation speed on the shared KITTI scans: the Google Benchmark program (steady state on 1
# and 2 threads, first scan of a fresh segmenter, state size, allocations per scan) and the
# two-thread speedup of both modes from its medians, then the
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
results="$(mktemp)"
trap 'rm -f "$results"' EXIT
"$build/bin/bench_segmentation" --benchmark_repetitions=5 --benchmark_report_aggregates_only=true \
  --benchmark_min_time=2 --benchmark_out="$results" --benchmark_out_format=json
echo
# Issue 15's two-thread target (BM_SegmentScan/2/M >= 1.5x faster than /1/M) from the medians
# above: the wall ratio, the CPU of every thread per scan (does the split add work?) and the
# calling thread's share of it (its time is the bound on two free cores).
/usr/bin/python3 - "$results" "$(cut -d' ' -f1-3 /proc/loadavg)" <<'PY'
import json, re, sys
med = {}
for b in json.load(open(sys.argv[1]))["benchmarks"]:
    m = re.match(r"BM_SegmentScan/(\d+)/(\d+)", b["name"])
    if m and b.get("aggregate_name") == "median":
        med[(int(m.group(1)), int(m.group(2)))] = b
print("two threads vs one (medians, BM_SegmentScan/2/M vs /1/M; load %s):" % sys.argv[2])
for mode, name in ((0, "terragrid"), (1, "groundgrid")):
    one, two = med.get((1, mode)), med.get((2, mode))
    if not one or not two:
        print("  %s: not measured" % name)
        continue
    print("  %s: wall %.2f ms (1) / %.2f ms (2) = speedup %.2fx (target 1.5); process CPU per "
          "scan %.2f / %.2f ms; "
          "calling thread %.0f %% of the two threads' CPU"
          % (name, one["real_time"], two["real_time"], one["real_time"] / two["real_time"],
             one["process_cpu_ms"], two["process_cpu_ms"],
             100.0 * two["cpu_time"] / two["process_cpu_ms"]))
PY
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
