#!/usr/bin/env bash
# Issue 15's two-thread speedup (BM_SegmentScan/2/M against /1/M, both modes) on a machine that is
# not quiet: bench_segmentation runs under SCHED_FIFO priority 1 (root and chrt needed; otherwise
# it runs as it is and says so), so its two threads run ahead of the other processes' load, as on
# two free cores. With a second build directory the two builds alternate round by round. Prints
# per round, build and mode the wall medians on 1 and 2 threads, their ratio (target >= 1.5), the
# process CPU and the calling thread's CPU per scan, and the stage minima on two threads.
#   scripts/bench_two_threads.sh BUILD [BASELINE_BUILD]     env: ROUNDS (2), REPS (3), MIN_TIME (1)
# Each run holds both cores for about 4 x REPS x MIN_TIME seconds at real-time priority: the
# other processes wait that long. The host's own load (steal time) is not held off: compare
# builds within a round, and quote the load average printed with it.
set -euo pipefail
build="${1:?usage: bench_two_threads.sh BUILD [BASELINE_BUILD]}"
baseline="${2:-}"
rounds="${ROUNDS:-2}"
reps="${REPS:-3}"
min_time="${MIN_TIME:-1}"
fifo=(chrt -f 1)
if [ "$(id -u)" != 0 ] || ! command -v chrt >/dev/null; then
  echo "bench_two_threads: not root or no chrt: running at normal priority (wall times then" \
    "follow the machine's load)" >&2
  fifo=()
fi
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
run() {  # run BUILD FILE
  cut -d' ' -f1-3 /proc/loadavg >"$2.load"
  "${fifo[@]}" "$1/bin/bench_segmentation" --benchmark_filter='^BM_SegmentScan/[12]/[01]/' \
    --benchmark_min_time="$min_time" --benchmark_repetitions="$reps" \
    --benchmark_enable_random_interleaving=true --benchmark_out="$2" \
    --benchmark_out_format=json >/dev/null 2>"$2.err" || { cat "$2.err" >&2; exit 1; }
}
files=()
for r in $(seq 1 "$rounds"); do
  run "$build" "$out/r${r}_build.json"
  files+=("$out/r${r}_build.json")
  if [ -n "$baseline" ]; then
    run "$baseline" "$out/r${r}_baseline.json"
    files+=("$out/r${r}_baseline.json")
  fi
done
/usr/bin/python3 - "${#fifo[@]}" "${files[@]}" <<'PY'
import json, os, re, statistics, sys
fifo = sys.argv[1] != "0"
print("two threads vs one (BM_SegmentScan/2/M vs /1/M, medians of the repetitions%s):"
      % (", SCHED_FIFO 1" if fifo else ", normal priority"))
for f in sys.argv[2:]:
    runs = {}
    for b in json.load(open(f))["benchmarks"]:
        m = re.match(r"BM_SegmentScan/(\d)/(\d)/", b["name"])
        if m and b.get("run_type") == "iteration":
            runs.setdefault((int(m[1]), int(m[2])), []).append(b)
    name = re.sub(r"\.json$", "", os.path.basename(f)).replace("_", " ")
    print("%s (load before %s)" % (name, open(f + ".load").read().strip()))
    for mode, label in ((0, "terragrid"), (1, "groundgrid")):
        one, two = runs.get((1, mode)), runs.get((2, mode))
        if not one or not two:
            print("  %s: not measured" % label)
            continue
        med = lambda rs, key: statistics.median(x[key] for x in rs)
        least = lambda rs, key: min(x[key] for x in rs)
        print("  %-10s wall %.2f / %.2f ms = %.2fx; process CPU %.2f / %.2f ms, calling thread on 2: "
              "%.2f ms; 2-thread stage minima: rasterize %.2f, patches %.2f, interpolate %.2f, "
              "classify %.2f, scan %.2f ms"
              % (label, med(one, "real_time"), med(two, "real_time"),
                 med(one, "real_time") / med(two, "real_time"), med(one, "process_cpu_ms"),
                 med(two, "process_cpu_ms"), med(two, "cpu_time"), least(two, "rasterize_min_ms"),
                 least(two, "patches_min_ms"), least(two, "interpolate_min_ms"),
                 least(two, "classify_min_ms"), least(two, "scan_min_ms")))
PY
