#!/usr/bin/env bash
# The revisit's memory step in minutes (issue 12, "peak RSS flat after the first km"): the
# simulator drives small_loop (a 1.09 km loop) for --laps laps and streams every scan through
# HTTP into real terragrid-servers on loopback ports (terragrid-sim --post, each scan to all in
# turn, the order rotating): this build with the store on and with it off, and, with --baseline,
# another build with the store on, so before and after are measured in one run under the same
# load. Every 2 s it samples each server's VmRSS and /status octree.memory_bytes (OctoMap's node
# model of the live tree). Prints, per half lap, the mean and highest VmRSS and live octree of
# each server, its VmHWM, and each server's regions written per checkpoint; then, after the
# drive, whether the store-on servers serve the same obstacle map: the whole .ot, the .bt and
# .ot of a box, and the occupancy PGM of a box compared byte for byte (they are equal only when
# both octree workers applied every scan one by one: the script prints scans_dropped and updates).
#
# Usage: scripts/bench_revisit_rss.sh [BUILD_DIR] [--baseline BUILD_DIR] [--laps N] [--rate HZ]
#                                     [--sensor NAME] [--set KEY=VALUE] [--no-off] [--out DIR]
#   --baseline  another build's terragrid-server, store on (the "before")
#   --set       a configuration override for this build's servers (repeatable), e.g. to give them
#               the baseline's thread priorities (store.keeper_nice, octree.worker_nice)
#   --no-off    no store-off server (fewer servers to feed: a faster run)
#   --laps      laps of small_loop (default 2: the first pass and the revisit)
#   --rate      scans per second (default 10; 1 m per scan)
#   --sensor    simulated sensor preset (default os1-64) with its config/<sensor>.json
#   --out       keep the samples and answers here (default: a temporary folder)
# Everything runs niced; servers bind 127.0.0.1 on a free port and are stopped at the end.
# Exit: 0 when the drive completed (figures are printed, not judged), 1 otherwise.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="build"
if [ $# -gt 0 ] && [ "${1#--}" = "$1" ]; then build="$1"; shift; fi
baseline="" laps=2 rate=10 sensor=os1-64 out="" no_off=""
sets=()
while [ $# -gt 0 ]; do
  case "$1" in
    --baseline) baseline="$2"; shift 2 ;;
    --laps) laps="$2"; shift 2 ;;
    --rate) rate="$2"; shift 2 ;;
    --sensor) sensor="$2"; shift 2 ;;
    --set) sets+=(--set "$2"); shift 2 ;;
    --no-off) no_off=1; shift ;;
    --out) out="$2"; shift 2 ;;
    -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
    *) echo "bench_revisit_rss.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
abs() { case "$1" in /*) echo "$1" ;; *) echo "$here/$1" ;; esac; }
build="$(abs "$build")"
[ -z "$baseline" ] || baseline="$(abs "$baseline")"
py=/usr/bin/python3
sim="$build/bin/terragrid-sim"
for b in "$build/bin/terragrid-server" "$sim" ${baseline:+"$baseline/bin/terragrid-server"}; do
  [ -x "$b" ] || { echo "bench_revisit_rss.sh: $b not built" >&2; exit 1; }
done
[ -f "$here/config/$sensor.json" ] || { echo "bench_revisit_rss.sh: no config/$sensor.json" >&2; exit 2; }
scans=$($py -c "import sys; n=float(sys.argv[1]); assert 0 < n <= 20; print(int(round(n*1090)))" "$laps") \
  || { echo "bench_revisit_rss.sh: --laps must be in (0, 20]" >&2; exit 2; }

work="${out:-$(mktemp -d /tmp/bench_revisit_rss.XXXXXX)}"
mkdir -p "$work"
rm -f "$work/samples.csv"
bench=bench_revisit_rss.sh
# shellcheck source=scripts/loopback_servers.sh
. "$here/scripts/loopback_servers.sh"
# start NAME BUILD [--set ...]: BUILD's server on a fresh store in $work/data_NAME.
start() {
  local name="$1"; shift
  rm -rf "$work/data_$name"
  start_server "$name" "$1/bin/terragrid-server" "$here/config/$sensor.json" "$work/data_$name" "${@:2}"
}

names="on"
start on "$build" --set store.enabled=true "${sets[@]}"
posts=(--post "$url_on")
if [ -z "$no_off" ]; then
  start off "$build" --set store.enabled=false "${sets[@]}"
  posts+=(--post "$url_off")
  names="on off"
fi
if [ -n "$baseline" ]; then
  start base "$baseline" --set store.enabled=true
  posts+=(--post "$url_base")
  names="$names base"
fi
echo "bench_revisit_rss: small_loop, $laps laps ($scans scans) at $rate Hz, sensor $sensor; servers: on = $build store on${sets[*]:+ (${sets[*]})}$([ -n "$no_off" ] || echo ", off = store off")${baseline:+, base = $baseline store on}; load average $(cut -d' ' -f1-3 /proc/loadavg); work $work"

(
  while true; do
    for n in $names; do
      eval "p=\$pid_$n; u=\$url_$n"
      rss=$(awk '/^VmRSS:/{r=$2} /^VmHWM:/{h=$2} END{if (r != "") printf "%s,%s", r, h}' "/proc/$p/status" 2>/dev/null)
      st=$(curl -s --max-time 2 "$u/api/v1/status" || true)
      echo "$(date +%s.%N),$n,$rss,$(cut -d' ' -f1 /proc/loadavg),$(printf '%s' "$st" | base64 -w0)" >>"$work/samples.csv"
    done
    sleep 2
  done
) &
sampler=$!

set +e
nice -n 5 "$sim" --scene small_loop --sensor "$sensor" --scans "$scans" --rate "$rate" "${posts[@]}" \
  --per-scan "$work/scans.csv" --summary "$work/summary.json" --quiet >/dev/null
sim_rc=$?
set -e
# The octree workers catch up (bounded), then one checkpoint each, then the last samples.
for n in $names; do
  eval "u=\$url_$n"
  for _ in $(seq 1 300); do
    lag=$(curl -s --max-time 2 "$u/api/v1/status" | $py -c "import json,sys; print(json.load(sys.stdin).get('octree_lag_scans', 0))" 2>/dev/null || echo 1)
    [ "$lag" = 0 ] && break
    sleep 0.2
  done
done
sleep 4
kill "$sampler" 2>/dev/null || true
wait "$sampler" 2>/dev/null || true
sampler=""
[ -f "$work/summary.json" ] || { echo "bench_revisit_rss.sh: the drive produced no summary (exit $sim_rc)" >&2; exit 1; }

# The obstacle map each store-on server serves (the store-off server's rolling window differs).
box_min="-150,-120,-5" box_max="150,120,10"
for n in $names; do
  [ "$n" = off ] && continue
  eval "u=\$url_$n"
  curl -s --max-time 120 -o "$work/$n.whole.ot" "$u/api/v1/octree.ot"
  curl -s --max-time 120 -o "$work/$n.box.ot" "$u/api/v1/octree.ot?min=$box_min&max=$box_max"
  curl -s --max-time 120 -o "$work/$n.box.bt" "$u/api/v1/octree.bt?min=$box_min&max=$box_max"
  curl -s --max-time 120 -o "$work/$n.occupancy.pgm" "$u/api/v1/map/occupancy.pgm?min=-150,-120&max=150,120"
  curl -s --max-time 5 -o "$work/$n.status.json" "$u/api/v1/status"
done

$py - "$work" "$names" <<'EOF'
import base64, csv, hashlib, json, os, sys
work, names = sys.argv[1], sys.argv[2].split()
s = json.load(open(os.path.join(work, "summary.json")))
lap = s["lap_length_m"]
print("\n%s %.2f km (%d scans, lap %.0f m), %.1f Hz achieved" % (s["scene"], s["drive_length_m"] / 1000.0,
      s["scans"], lap, s["achieved_rate_hz"]))
# Samples: time, server, VmRSS kB, VmHWM kB, load, status JSON (base64).
per = {n: [] for n in names}
loads = []
for row in open(os.path.join(work, "samples.csv")):
    p = row.rstrip("\n").split(",")
    if len(p) < 6 or not p[2]:
        continue
    try:
        st = json.loads(base64.b64decode(p[5])) if p[5] else {}
    except ValueError:
        st = {}
    if not st:
        continue
    loads.append(float(p[4]))
    octree = st.get("octree", {})
    store = st.get("store") or {}
    mem = st.get("memory") or {}
    arenas = mem.get("arenas") or []
    per[p[1]].append({"rss": int(p[2]) / 1024.0, "hwm": int(p[3]) / 1024.0,
                      "scans": st.get("scans_processed", 0), "octree": octree.get("memory_bytes", 0) / 2**20,
                      "checkpoints": store.get("checkpoints"), "regions_written": store.get("regions_written"),
                      "in_use": mem.get("heap_in_use_bytes", 0) / 2**20, "free": mem.get("heap_free_bytes", 0) / 2**20,
                      "mmapped": mem.get("heap_mmapped_bytes", 0) / 2**20, "sqlite": mem.get("sqlite_bytes", 0) / 2**20,
                      "resident_free": (mem["heap_resident_bytes"] - mem.get("heap_in_use_bytes", 0)) / 2**20
                      if "heap_resident_bytes" in mem else None,
                      "heap_resident": mem["heap_resident_bytes"] / 2**20 if "heap_resident_bytes" in mem else None,
                      "dirty": mem["heap_dirty_bytes"] / 2**20 if "heap_dirty_bytes" in mem else None,
                      "allocator": mem.get("allocator", "glibc"),
                      "arenas": len(arenas) if arenas else mem.get("heap_arenas", 0),
                      "arena_free": [a["free_bytes"] / 2**20 for a in arenas],
                      "arena_system": [a["system_bytes"] / 2**20 for a in arenas], "has_memory": bool(mem)})
if loads:
    print("load average (1 min) during the drive: %.1f-%.1f" % (min(loads), max(loads)))
halves = int(2 * s["scans"] / lap + 0.999)
print("\nper half lap (VmRSS mean / highest, live octree mean / highest, MiB):")
print("| server | " + " | ".join("lap %d %s" % (h // 2 + 1, "ab"[h % 2]) for h in range(halves)) + " | VmHWM |")
print("|---" * (halves + 2) + "|")
for n in names:
    v = per[n]
    cells = []
    for h in range(halves):
        lo, hi = h * lap / 2, (h + 1) * lap / 2
        x = [a for a in v if lo <= a["scans"] < hi]
        if not x:
            cells.append("-")
            continue
        cells.append("%.0f / %.0f, %.1f / %.1f" % (sum(a["rss"] for a in x) / len(x), max(a["rss"] for a in x),
                                                   sum(a["octree"] for a in x) / len(x), max(a["octree"] for a in x)))
    print("| %s | %s | %.0f |" % (n, " | ".join(cells), max((a["hwm"] for a in v), default=0)))
# The parts at each half lap's highest VmRSS (servers that report /status "memory").
if any(a["has_memory"] for n in names for a in per[n]):
    print("\nat each half lap's highest VmRSS (MiB): VmRSS = the heap's resident pages (glibc: its mappings' Rss"
          " in smaps; jemalloc: stats.resident) + the rest (code, stacks, the segmenter's own mappings, glibc's"
          " mmapped blocks); the heap's resident = in use + the free heap kept resident (jemalloc: of it dirty,"
          " freed pages waiting for their decay time); octree model, SQLite's heap (inside in use), arenas"
          " (glibc: system / free per arena):")
    for n in names:
        v = [a for a in per[n] if a["has_memory"]]
        for h in range(halves):
            lo, hi = h * lap / 2, (h + 1) * lap / 2
            x = [a for a in v if lo <= a["scans"] < hi]
            if not x:
                continue
            a = max(x, key=lambda a: a["rss"])
            heap = a["heap_resident"]
            print("  %-4s lap %d %s (%s): %.0f = %s + %s; in use %.0f, free kept resident %s%s; octree %.1f, sqlite %.1f; %d arenas %s" % (
                n, h // 2 + 1, "ab"[h % 2], a["allocator"], a["rss"],
                "-" if heap is None else "%.0f" % heap, "-" if heap is None else "%.0f" % (a["rss"] - heap),
                a["in_use"], "-" if a["resident_free"] is None else "%.0f" % a["resident_free"],
                "" if a["dirty"] is None else " (dirty %.0f)" % a["dirty"], a["octree"], a["sqlite"], a["arenas"],
                " ".join("%.0f/%.0f" % (s_, f_) for s_, f_ in zip(a["arena_system"], a["arena_free"]))))
for n in names:
    v = [a for a in per[n] if a["checkpoints"] is not None]
    if len(v) >= 2 and v[-1]["checkpoints"] > v[0]["checkpoints"]:
        print("store %-4s regions written per checkpoint: %.1f (%d regions in %d checkpoints)" % (
            n, (v[-1]["regions_written"] - v[0]["regions_written"]) / (v[-1]["checkpoints"] - v[0]["checkpoints"]),
            v[-1]["regions_written"] - v[0]["regions_written"], v[-1]["checkpoints"] - v[0]["checkpoints"]))
ons = [n for n in names if n != "off"]
for n in ons:
    st = json.load(open(os.path.join(work, n + ".status.json")))
    o = st["octree"]
    print("store %-4s octree: scans_inserted %d, updates %d, scans_dropped %d" % (
        n, o["scans_inserted"], o["updates"], o["scans_dropped"]))
if len(ons) > 1:
    for f in ("whole.ot", "box.ot", "box.bt", "occupancy.pgm"):
        d = {n: hashlib.sha256(open(os.path.join(work, "%s.%s" % (n, f)), "rb").read()).hexdigest()[:16] for n in ons}
        sizes = {n: os.path.getsize(os.path.join(work, "%s.%s" % (n, f))) for n in ons}
        print("%-14s %s: %s" % (f, "identical" if len(set(d.values())) == 1 else "DIFFERENT",
                                 ", ".join("%s %d bytes %s" % (n, sizes[n], d[n]) for n in ons)))
print("complete: %s" % s["complete"])
sys.exit(0 if s["complete"] else 1)
EOF
