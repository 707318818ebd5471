#!/usr/bin/env bash
# The long-drive benchmark of the map store (issue 12): the simulator drives the long_loop scene
# (a 10.5 km ring road, config/scenes/long_loop.json) and streams every scan through HTTP into
# real terragrid-servers on loopback ports while it casts (terragrid-sim --post): one with the
# store off and, when this build has the store (`store.enabled` in config/default.json), one
# with it on. Each scan goes to both in turn (the order alternates), so the two latencies are
# measured interleaved under the same load. Prints:
#   - labels store on vs off where the vehicle has not been before (the first lap): per-scan
#     byte equality and the FNV-1a digest of all of them;
#   - POST -> labels median (and p95) on vs off;
#   - peak RSS of each server (VmHWM) and VmRSS over the drive (sampled every 2 s: at 1 km, at
#     the end, growth per km after the first km), the highest VmRSS of each km after the first and
#     what it is made of (/status memory: heap in use, heap free, of it the free heap kept
#     resident, SQLite's heap; the live octree's model) and how many scans the octree worker
#     was behind then (/status octree_lag_scans; with the km's mean and highest);
#   - store size per km (the data_dir of the store-on server);
#   - /terrain/height and tile latency (median, p95) for places --behind km behind the vehicle,
#     under ingest, and whether they equal what the live grid held when the place left it;
#   - first tile after a restart of the store-on server on the map of the drive;
#   - the revisit figure: per-scan F1 of the first 5 scans of the second lap (on and off)
#     against the steady warm F1 of the first lap (after its first 200 scans).
# Everything runs niced; servers bind 127.0.0.1 on a free port and are stopped at the end.
#
# Usage: scripts/bench_long_drive.sh [BUILD_DIR] [--km K] [--rate HZ] [--sensor NAME]
#                                    [--behind KM] [--store auto|off] [--out DIR] [--quiet]
#   --km      drive length (default 21: two laps); --km 1 is the short mode (~1 min at 20 Hz)
#   --rate    scans per second (default 20; the drive is 1 m per scan at ~20 m/s)
#   --sensor  simulated sensor preset (default os1-64, the fastest preset to cast and label;
#             a real OS1-64 mode is 1024 columns at 20 Hz) with its config/<sensor>.json
#   --scene   default long_loop; small_loop (1.09 km, --km 2.2: two laps) gives the revisit
#             figure in minutes
#   --behind  how far behind the vehicle the probed places are (default 10 km; short mode km/2)
#   --store   auto: on and off when the build has the store (default); off: the off server only
#   --out     keep the per-scan CSV, summaries and RSS samples here (default: a temporary folder)
# TERRAGRID_SIM=PATH takes terragrid-sim from another build (the servers' build may lack it).
# Exit: 0 when the drive completed (figures are printed, not judged), 1 otherwise.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="build"
if [ $# -gt 0 ] && [ "${1#--}" = "$1" ]; then build="$1"; shift; fi
case "$build" in /*) ;; *) build="$here/$build" ;; esac
km=21 rate=20 sensor=os1-64 behind="" store_mode=auto out="" quiet="" scene=long_loop
while [ $# -gt 0 ]; do
  case "$1" in
    --km) km="$2"; shift 2 ;;
    --rate) rate="$2"; shift 2 ;;
    --sensor) sensor="$2"; shift 2 ;;
    --scene) scene="$2"; shift 2 ;;
    --behind) behind="$2"; shift 2 ;;
    --store) store_mode="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --quiet) quiet="--quiet"; shift ;;
    -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
    *) echo "bench_long_drive.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
py=/usr/bin/python3
server="$build/bin/terragrid-server"
sim="${TERRAGRID_SIM:-$build/bin/terragrid-sim}"  # the environment may name another build's
# The server's own source tree (its default.json says whether it has the store).
src="$(sed -n 's/^terragrid_SOURCE_DIR:STATIC=//p' "$build/CMakeCache.txt" 2>/dev/null || true)"
[ -n "$src" ] && [ -d "$src/config" ] || src="$here"
for b in "$server" "$sim"; do
  [ -x "$b" ] || { echo "bench_long_drive.sh: $b not built (cmake --build $build --target terragrid-server terragrid-sim)" >&2; exit 1; }
done
[ -f "$src/config/$sensor.json" ] || { echo "bench_long_drive.sh: no $src/config/$sensor.json" >&2; exit 2; }
case "$store_mode" in auto|off) ;; *) echo "bench_long_drive.sh: --store auto|off" >&2; exit 2 ;; esac
scans=$($py -c "import sys; k=float(sys.argv[1]); assert 0 < k <= 100; print(int(round(k*1000)))" "$km") \
  || { echo "bench_long_drive.sh: --km must be in (0, 100]" >&2; exit 2; }
[ -n "$behind" ] || behind=$($py -c "import sys; k=float(sys.argv[1]); print(10 if k >= 15 else k/2)" "$km")
behind_m=$($py -c "import sys; print(int(float(sys.argv[1])*1000))" "$behind")
probe_every=$($py -c "import sys; k=float(sys.argv[1]); print(1000 if k >= 15 else max(100, int(k*250)))" "$km")

# The store is on main once config/default.json has a "store" block with "enabled".
has_store=0
if [ "$store_mode" = auto ] &&
   sed -n '/"store"[[:space:]]*:/,/}/p' "$src/config/default.json" | grep -q '"enabled"'; then
  has_store=1
fi

work="${out:-$(mktemp -d /tmp/bench_long_drive.XXXXXX)}"
mkdir -p "$work"
bench=bench_long_drive.sh
# shellcheck source=scripts/loopback_servers.sh
. "$here/scripts/loopback_servers.sh"
# start NAME DATA_DIR [--set ...]: this build's server (see loopback_servers.sh).
start() {
  local name="$1" data="$2"; shift 2
  start_server "$name" "$server" "$src/config/$sensor.json" "$data" "$@"
}

start off "$work/data_off" $([ $has_store = 1 ] && echo --set store.enabled=false)
posts=(--post "$url_off")
names="off"
if [ $has_store = 1 ]; then
  start on "$work/data_on" --set store.enabled=true
  posts+=(--post "$url_on")
  names="off on"
fi
echo "bench_long_drive: $scene, $km km ($scans scans) at $rate Hz, sensor $sensor, store: $([ $has_store = 1 ] && echo 'on and off' || echo 'off only (no store.enabled in this build)'), work $work"

# RSS of every server every 2 s (bounded by the drive: the sampler is stopped after it).
(
  t0=$(date +%s.%N)
  while true; do
    for n in $names; do
      eval "p=\$pid_$n; u=\$url_$n"
      # VmRSS then VmHWM, by name (/proc lists VmHWM first: read in file order they were swapped).
      line=$(awk '/^VmRSS:/{r=$2} /^VmHWM:/{h=$2} END{if (r != "") printf "%s,%s,", r, h}' "/proc/$p/status" 2>/dev/null)
      st=$(curl -s --max-time 2 "$u/api/v1/status" || true)
      # scans, then /status memory's heap in use and free, the live octree's model, SQLite's heap
      # and the heap's resident pages (bytes), then the scans the octree worker is behind.
      field() { printf '%s' "$st" | grep -o "$1\":[0-9]*" | head -1 | cut -d: -f2 || true; }
      s=$(field '"scans_processed')
      parts="$(field '"heap_in_use_bytes'),$(field '"heap_free_bytes'),$(printf '%s' "$st" | grep -o '"octree":{[^}]*' | grep -o '"memory_bytes":[0-9]*' | cut -d: -f2 || true),$(field '"sqlite_bytes'),$(field '"heap_resident_bytes'),$(field '"octree_lag_scans')"
      echo "$(date +%s.%N),$t0,$n,${line}${s:-},${parts}" >>"$work/rss.csv"
    done
    sleep 2
  done
) &
sampler=$!

set +e
nice -n 5 "$sim" --scene "$scene" --sensor "$sensor" --scans "$scans" --rate "$rate" "${posts[@]}" \
  --per-scan "$work/scans.csv" --summary "$work/summary.json" \
  --probe-every "$probe_every" --probe-behind "$behind_m" --probe-repeats 20 $quiet >/dev/null
sim_rc=$?
set -e
kill "$sampler" 2>/dev/null || true
wait "$sampler" 2>/dev/null || true
sampler=""
[ -f "$work/summary.json" ] || { echo "bench_long_drive.sh: the drive produced no summary (exit $sim_rc)" >&2; exit 1; }

# Restart of the store-on server on the map it wrote: SIGTERM (it flushes), start again, time
# to the first tile with known pixels under the last vehicle position.
restart_s=""
if [ $has_store = 1 ]; then
  res=$(curl -s --max-time 5 "$url_on/api/v1/status" | $py -c "import json,sys; print(json.load(sys.stdin)['grid']['resolution_m'])")
  kill -TERM "$pid_on"; wait "$pid_on" 2>/dev/null || true
  du -sb "$work/data_on" | cut -f1 >"$work/store_bytes"
  read -r tx ty < <($py - "$work/scans.csv" "$res" <<'EOF'
import csv, math, sys
rows = list(csv.DictReader(open(sys.argv[1])))
x, y = float(rows[-1]["x"]), float(rows[-1]["y"])
span = 256 * float(sys.argv[2])
print(int(math.floor(x / span)), int(math.floor(-y / span)))
EOF
)
  t_start=$(date +%s.%N)
  start on2 "$work/data_on" --set store.enabled=true
  got=""
  for _ in $(seq 1 200); do
    code=$(curl -s -o "$work/restart_tile.png" -w '%{http_code}' --max-time 2 "$url_on2/api/v1/terrain/tiles/20/$tx/$ty.png" || true)
    if [ "$code" = 200 ] && $py -c "
import sys
from PIL import Image
im = Image.open(sys.argv[1]).convert('RGBA')
sys.exit(0 if im.getextrema()[3][1] > 0 else 1)" "$work/restart_tile.png" 2>/dev/null; then
      got=$(date +%s.%N); break
    fi
    sleep 0.01
  done
  [ -n "$got" ] && restart_s=$($py -c "import sys; print('%.3f' % (float(sys.argv[2]) - float(sys.argv[1])))" "$t_start" "$got")
fi

$py - "$work" "$km" "$has_store" "${restart_s:-}" "$sensor" "$rate" <<'EOF'
import csv, json, os, sys
work, km, has_store, restart_s, sensor, rate = sys.argv[1:7]
km = float(km)
s = json.load(open(os.path.join(work, "summary.json")))
servers = s["servers"]
names = ["off", "on"][: len(servers)]
drive_km = s["drive_length_m"] / 1000.0
print()
print("%s %.2f km (%d scans, lap %.0f m), sensor %s, %s Hz asked, %.1f Hz achieved, %d late scans, "
      "ray casting %.1f ms/scan" % (s["scene"], drive_km, s["scans"], s["lap_length_m"], sensor, rate,
                                   s["achieved_rate_hz"], s["late_scans"], s["ray_cast_ms_per_scan"]))
first_lap_scans = s["first_later_lap_scan"] if s["first_later_lap_scan"] >= 0 else s["scans"]
def fmt(v, spec="%.3f"):
    return "-" if v is None else spec % v
rows = []
for n, srv in zip(names, servers):
    lat = srv["latency_ms"]
    rows.append((n, srv))
    print("store %-3s POST->labels median %s ms, p95 %s ms, p99 %s ms; segmentation median %s ms; "
          "F1 pooled %.4f, first lap warm %.4f, later laps %.4f" % (
              n, fmt(lat["median"]), fmt(lat["p95"]), fmt(lat["p99"]),
              fmt(srv["segmentation_ms"]["median"]), srv["pooled"]["f1"],
              srv["first_lap_warm"]["f1"], srv["later_laps"]["f1"]))
if len(servers) == 2:
    off, on = servers
    eq = on["scans_equal_to_server_0_new_ground"]
    print("new ground (never seen before: the first lap up to %.0f m, %d scans): %d byte-identical on vs off; "
          "digest off %s, on %s: %s" % (s["new_ground_until_m"], s["new_ground_scans"], eq,
                                        off["labels_fnv64_new_ground"], on["labels_fnv64_new_ground"],
                                        "EQUAL" if off["labels_fnv64_new_ground"] == on["labels_fnv64_new_ground"] else "DIFFERENT"))
    print("whole first lap: %d of %d scans identical (its end reaches back to the start's map)"
          % (on["scans_equal_to_server_0_first_lap"], first_lap_scans))
    print("later laps: %d scans' labels identical on vs off (the store may change them: warm start)"
          % on["scans_equal_to_server_0_later_laps"])
    r = on["latency_ms"]["median"] / off["latency_ms"]["median"]
    print("POST->labels median on/off: %.3f (%+.1f %%; target within 10 %%)" % (r, 100 * (r - 1)))
# RSS over the drive.
samples = {}
for line in open(os.path.join(work, "rss.csv")):
    p = line.strip().split(",")
    if len(p) < 6 or not p[3] or not p[4]:
        continue
    scans = int(p[5]) if len(p) > 5 and p[5] else None
    # /status memory (heap in use, heap free), the octree model, SQLite's heap and the heap's
    # resident pages, MiB (None from an older server).
    parts = tuple(int(x) / 2**20 if x else None for x in (p[6:11] + [""] * 5)[:5])
    # The scans segmented but not yet in the octree (None from an older server).
    lag = int(p[11]) if len(p) > 11 and p[11] else None
    samples.setdefault(p[2], []).append((float(p[0]) - float(p[1]), int(p[3]), int(p[4]), scans) + parts + (lag,))
# "After the first km" (1000 scans of 1 m); in a drive shorter than 2 km: after its first half.
ref_scans = min(1000, s["scans"] // 2)
ref_text = "%.1f km" % (ref_scans / 1000.0)
for n in names:
    v = samples.get(n, [])
    if not v:
        continue
    hwm = max(x[2] for x in v) / 1024.0
    after = [x for x in v if x[3] is not None and x[3] >= ref_scans]
    rss1 = after[0][1] / 1024.0 if after else None
    last = v[-1][1] / 1024.0
    peak_after = max(x[1] for x in after) / 1024.0 if after else None
    # Least squares over every sample after the first km: VmRSS goes up and down with the
    # keeper's release of freed memory after each checkpoint, so two end points say little.
    slope = None
    if len(after) >= 3 and after[-1][3] > after[0][3]:
        xs = [x[3] / 1000.0 for x in after]
        ys = [x[1] / 1024.0 for x in after]
        mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
        den = sum((a - mx) ** 2 for a in xs)
        slope = sum((a - mx) * (b - my) for a, b in zip(xs, ys)) / den if den > 0 else None
    print("store %-3s peak RSS (VmHWM) %.0f MiB; VmRSS at %s %s MiB, at the end %.0f MiB, highest after %s %s MiB, "
          "growth after %s %s MiB/km (least squares)" % (n, hwm, ref_text, fmt(rss1, "%.0f"), last, ref_text,
                                         fmt(peak_after, "%.0f"), ref_text, fmt(slope, "%+.1f")))
    # "Flat" read from the per-km peaks: the highest sample of each km (1000 scans) after the
    # first. The least squares above follow the checkpoints' release swings and the revisit's
    # step alike; a peak per km that does not rise (its slope about 0, the last laps' highest no
    # higher than the first lap's) is what bounded memory looks like.
    km_peak = {}
    km_at = {}  # the sample of each km's highest VmRSS
    for x in after:
        k = x[3] // 1000
        if x[1] / 1024.0 > km_peak.get(k, 0):
            km_peak[k] = x[1] / 1024.0
            km_at[k] = x
    ks = sorted(km_peak)
    if len(ks) >= 3:
        mx = sum(ks) / len(ks)
        my = sum(km_peak[k] for k in ks) / len(ks)
        den = sum((k - mx) ** 2 for k in ks)
        pslope = sum((k - mx) * (km_peak[k] - my) for k in ks) / den
        lap_km = s["lap_length_m"] / 1000.0
        lap1 = [km_peak[k] for k in ks if k + 1 <= lap_km]
        later = [km_peak[k] for k in ks if k >= lap_km]
        print("store %-3s highest VmRSS per km after %s: %s MiB; slope %+.1f MiB/km (least squares over "
              "the per-km peaks)%s" % (n, ref_text, " ".join("%.0f" % km_peak[k] for k in ks), pslope,
                                       "; highest in lap 1 %.0f, after it %.0f MiB" % (max(lap1), max(later))
                                       if lap1 and later else ""))
    if ks and all(km_at[k][4] is not None for k in ks):
        # What each km's peak is made of (/status memory): the heap handed out, the heap held
        # free (resident, or given back to the kernel), of it the part kept resident (the heap's
        # resident pages minus in use), and the live octree's node model.
        print("store %-3s at each km's highest VmRSS, heap in use / free / free resident / octree model / SQLite MiB: %s" % (
            n, " ".join("%.0f/%.0f/%s/%.0f/%.1f" % (km_at[k][4], km_at[k][5],
                                                   "-" if km_at[k][8] is None else "%.0f" % (km_at[k][8] - km_at[k][4]),
                                                   km_at[k][6] or 0, km_at[k][7] or 0)
                        for k in ks)))
    if ks and all(km_at[k][9] is not None for k in ks):
        # How far behind the octree worker was: its queued and in-flight scans hold their points,
        # so a worker behind at a km's peak is part of that peak.
        lags = {}
        for x in after:
            lags.setdefault(x[3] // 1000, []).append(x[9])
        print("store %-3s octree worker behind, scans, at each km's highest VmRSS (the km's mean / highest): %s" % (
            n, " ".join("%d (%.0f/%d)" % (km_at[k][9], sum(lags[k]) / len(lags[k]), max(lags[k])) for k in ks)))
store_bytes = None
if os.path.exists(os.path.join(work, "store_bytes")):
    store_bytes = int(open(os.path.join(work, "store_bytes")).read())
    print("store size: %.1f MiB for %.2f km = %.2f MiB/km" % (store_bytes / 2**20, drive_km,
                                                             store_bytes / 2**20 / drive_km))
for n, srv in zip(names, servers):
    b = srv.get("behind")
    if not b:
        continue
    h, t = b["height_ms"], b["tile_ms"]
    print("store %-3s places %.1f km behind (%d probes checked): /terrain/height answered %d/%d, "
          "equal to the live grid %d, median %s p95 %s ms; tile answered %d/%d, pixel equal %d, "
          "median %s p95 %s ms" % (n, b["distance_m"] / 1000.0, b["probes_checked"], b["height_answered"],
                                   b["height_queries"], b["height_equal_to_live"],
                                   fmt(h and h["median"]), fmt(h and h["p95"]), b["tile_answered"],
                                   b["tile_queries"], b["tile_pixel_equal_to_live"],
                                   fmt(t and t["median"]), fmt(t and t["p95"])))
if restart_s:
    print("restart on the %.2f km map: first tile with data %s s after start" % (drive_km, restart_s))
elif has_store == "1":
    print("restart: no tile with data within 2 s of polling")
for n, srv in zip(names, servers):
    re = srv["reentry"]
    if re["scans"]:
        print("store %-3s revisit: F1 of the first %d scans of lap 2: %s (min %.4f) vs first-lap warm F1 %.4f"
              % (n, re["scans"], " ".join("%.4f" % f for f in re["per_scan_f1"]), re["min_f1"],
                 srv["first_lap_warm"]["f1"]))
    else:
        print("store %-3s revisit: the drive did not reach lap 2 (the lap is %.0f m)" % (n, s["lap_length_m"]))
print("complete: %s" % s["complete"])
sys.exit(0 if s["complete"] else 1)
EOF
