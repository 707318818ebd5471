#!/usr/bin/env bash
# Two builds' bench_segmentation alternated round by round on the shared KITTI scans (so the load of
# other jobs hits both alike): per round, binary and benchmark the median process CPU per scan over
# the repetitions and each stage's shortest time over the scans (the *_min_ms counters, the minimum
# over the repetitions), which move little with the load.
#   scripts/bench_segmentation_ab.sh BIN_DIR_A BIN_DIR_B
#   env: ROUNDS (3), REPS (4), FILTER ('^BM_SegmentScan/1/'), FILTER_A (FILTER; for an older A)
set -euo pipefail
a="${1:?usage: bench_segmentation_ab.sh BIN_DIR_A BIN_DIR_B}"
b="${2:?usage: bench_segmentation_ab.sh BIN_DIR_A BIN_DIR_B}"
rounds="${ROUNDS:-3}"
reps="${REPS:-4}"
filter="${FILTER:-^BM_SegmentScan/1/}"
out="$(mktemp)"
trap 'rm -f "$out"' EXIT
for round in $(seq "$rounds"); do
  for side in A B; do
    if [ "$side" = A ]; then bin="$a"; f="${FILTER_A:-$filter}"; else bin="$b"; f="$filter"; fi
    "$bin/bench_segmentation" --benchmark_filter="$f" --benchmark_repetitions="$reps" \
      --benchmark_enable_random_interleaving=true --benchmark_min_time=1 \
      --benchmark_format=json >"$out" 2>/dev/null
    /usr/bin/python3 - "$out" "$side" "$round" <<'PY'
import collections, json, statistics, sys
runs = collections.defaultdict(list)
for b in json.load(open(sys.argv[1]))["benchmarks"]:
    if b.get("run_type") == "iteration":
        runs[b["run_name"].split("/min_time")[0]].append(b)
for name in sorted(runs):
    v = runs[name]
    least = lambda key: min(b.get(key, float("nan")) for b in v)
    # process_cpu_ms where the benchmark reports it, else the calling thread's CPU time.
    cpu = statistics.median(b.get("process_cpu_ms") or b["cpu_time"] for b in v)
    print("%s round %s %s: CPU median %.3f ms | minima: scan %.3f, rasterize %.3f, patches %.3f, "
          "spiral %.3f, classify %.3f ms" % (sys.argv[2], sys.argv[3], name, cpu, least("scan_min_ms"),
          least("rasterize_min_ms"), least("patches_min_ms"), least("interpolate_min_ms"),
          least("classify_min_ms")))
PY
  done
  echo "load after round $round: $(cut -d' ' -f1-3 /proc/loadavg)"
done
