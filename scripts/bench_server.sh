#!/usr/bin/env bash
# Load test of terragrid-server: starts it on a free loopback port, posts the shared KITTI scans
# along a straight 5 km path (1000 scans × 5 m) with bench_server, prints latency (and where it
# goes inside the server: the Server-Timing stages), throughput, octree insertion and lag, tile
# latency under load and the server's peak RSS, then stops it.
#
# Right before, it runs bench_segmentation's steady one-thread benchmark (BM_SegmentScan/1/0; with
# REF_TWO=1 also /2/0, two threads, as the server segments) in REF_REPS repetitions of 3 s
# (default 4), and once more right after the server: on this VM a single run lands on a faster or
# slower core or moment (one benchmark has moved 4.7-7.2 ms within minutes), and the ratio with
# it. Its last lines are POST ->
# labels median over (a) the one-thread benchmark right before (the median of its repetitions'
# means: issue 15's figure, <= 1.5 at 20 Hz) and (b) the fastest credible one-thread reference: the
# lowest median scan of any repetition, before or after (the ratio that does not favour us), the
# others shown. SEG_BENCH=0 skips the benchmarks (no ratio lines).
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

# reference WHEN JSON: runs the benchmark(s) REF_REPS times into JSON (a file per moment).
reps="${REF_REPS:-4}"
threads=1 label=1
[ "${REF_TWO:-0}" != 0 ] && threads=12 label="[12]"
reference() {
  echo "bench_segmentation BM_SegmentScan/${label}/0, $reps repetitions, $1 (load $(cut -d' ' -f1-3 /proc/loadavg))"
  "$build/bin/bench_segmentation" --benchmark_filter="^BM_SegmentScan/[$threads]/0/" \
    --benchmark_repetitions="$reps" --benchmark_format=json >"$2" 2>/dev/null
}
# The repetitions' means and median scans, ms; with "ratio P": the two ratio lines for P ms.
summary() {
  /usr/bin/python3 - "$@" <<'PY'
import json, statistics, sys
before, after, mode = sys.argv[1], sys.argv[2], sys.argv[3]
def reps(path):
    out = {1: [], 2: []}
    try:
        bs = json.load(open(path))["benchmarks"]
    except (OSError, ValueError, KeyError):
        return out
    for b in bs:
        if b.get("run_type", "iteration") != "iteration" or "scan_median_ms" not in b:
            continue
        scale = {"ns": 1e-6, "us": 1e-3, "ms": 1.0, "s": 1e3}[b["time_unit"]]
        out[int(b["name"].split("/")[1])].append((b["real_time"] * scale, b["scan_median_ms"]))
    return out
runs = [("before", reps(before))] + ([("after", reps(after))] if mode == "ratio" else [])
if mode != "ratio":
    r = runs[0][1]
    for t in (1, 2):
        if r[t]:
            print("segmentation alone (%s)  mean per rep %s | median scan per rep %s ms (%d thread%s)"
                  % (("one" if t == 1 else "two"), " ".join("%.2f" % m for m, _ in r[t]),
                     " ".join("%.2f" % s for _, s in r[t]), t, "" if t == 1 else "s"))
    if r[1]:
        print("segmentation alone       %.3f ms per scan (one thread, steady state; median of the "
              "repetitions' means)" % statistics.median(m for m, _ in r[1]))
    sys.exit(0)
post = float(sys.argv[4])
r_after = runs[1][1]
for t in (1, 2):
    if r_after[t]:
        print("segmentation alone after mean per rep %s | median scan per rep %s ms (%d thread%s)"
              % (" ".join("%.2f" % m for m, _ in r_after[t]),
                 " ".join("%.2f" % s for _, s in r_after[t]), t, "" if t == 1 else "s"))
one_before = runs[0][1][1]
if not one_before:
    sys.exit(0)
right_before = statistics.median(m for m, _ in one_before)
cands = [(s, when, i + 1) for when, r in runs for i, (_, s) in enumerate(r[1])]
fast, when, rep = min(cands)
others = sorted(s for s, _, _ in cands)
two = [s for _, r in runs for _, s in r[2]]
print("POST->labels median / segmentation alone: %.2f ms / %.2f ms = %.2fx" % (post, right_before,
      post / right_before))
print("POST->labels median / fastest reference: %.2f ms / %.2f ms = %.2fx (lowest median scan of "
      "the %d one-thread repetitions, %s #%d; the others %s ms%s)"
      % (post, fast, post / fast, len(cands), when, rep, " ".join("%.2f" % s for s in others[1:]),
         "; two threads' lowest %.2f ms" % min(two) if two else ""))
PY
}

seg_before="" seg_after=""
if [ "${SEG_BENCH:-1}" != 0 ]; then
  seg_before="$(mktemp)" seg_after="$(mktemp)"
  reference "right before" "$seg_before"
  summary "$seg_before" "" before
fi

out="$(mktemp)"
trap 'cleanup_server; rm -f "$out" $seg_before $seg_after' EXIT
start_server "$server" "$@"
echo "server $url (pid $pid; load $(cut -d' ' -f1-3 /proc/loadavg))"
status=0
"$bench" --url "$url" --pid "$pid" "${bench_args[@]}" | tee "$out" || status=$?
if [ -n "$seg_before" ]; then
  post_ms="$(awk '/^POST->labels/ {print $3; exit}' "$out")"
  cleanup_server  # the server's cores back before the reference after it
  reference "right after the server" "$seg_after"
  if [ -n "$post_ms" ]; then
    echo "load $(cut -d' ' -f1-3 /proc/loadavg)"
    summary "$seg_before" "$seg_after" ratio "$post_ms"
  fi
fi
exit $status
