#!/usr/bin/env bash
# Measurements of the PostgreSQL map store (figures for docs/benchmarks.md, "PostgreSQL store").
# Starts a throwaway cluster with fsync on (scripts/pg_cluster.sh --durable) and, one after the
# other:
#   1. writes: terrain chunk writes per second from 4 writers (bench_store_writes, 4 connections,
#      overlapping windows), and SQLite's single writer on the same workload for scale;
#   2. ingest: one simulated vehicle (terragrid-sim --post, as fast as the servers answer) posted
#      to a server with the SQLite store and one with the PostgreSQL store, each scan to both in
#      turn (interleaved, so machine noise hits both alike): POST->labels latency per server and
#      whether the labels are identical;
#   3. outage: a server on PostgreSQL with a vehicle at 20 Hz; the database is stopped for
#      OUTAGE_S seconds (pg_ctl stop) and started again: scans labelled during the outage, the
#      backlog at its peak, seconds until it is written, chunks dropped, and the database's count
#      of chunk writes against the server's (nothing lost).
# Usage: scripts/bench_pg.sh [BUILD_DIR]   (env: SECONDS_WRITES=10 SCANS=300 OUTAGE_S=30;
#   PARTS="1 2 3" runs only the parts named; BASELINE_BENCH=PATH another tree's bench_store_writes,
#   run in turn with this tree's in part 1 (a before/after ratio measured in one run))
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${1:-$here/build}"
writes_s="${SECONDS_WRITES:-10}"
scans="${SCANS:-300}"
outage_s="${OUTAGE_S:-30}"
parts=" ${PARTS:-1 2 3} "
baseline="${BASELINE_BENCH:-}"
server="$build/bin/terragrid-server"
sim="$build/bin/terragrid-sim"
bench="$build/bin/bench_store_writes"
for b in "$server" "$sim" "$bench"; do
  [ -x "$b" ] || {
    echo "bench_pg.sh: $b not built (cmake --build $build --target terragrid-server terragrid-sim bench_store_writes)" >&2
    exit 1
  }
done

work="$(mktemp -d /tmp/terragrid_bench_pg_XXXXXX)"
chmod 0755 "$work"  # the cluster below runs as the postgres user
cluster="$work/pg"
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
  for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
  "$here/scripts/pg_cluster.sh" stop "$cluster" >/dev/null 2>&1 || true
  rm -rf "$work"
}
trap cleanup EXIT
"$here/scripts/pg_cluster.sh" start "$cluster" --durable >/dev/null
base="$("$here/scripts/pg_cluster.sh" url "$cluster")"
psql_() { psql -X -q -t -A "$1" -c "$2"; }
newdb() {
  psql_ "$base" "CREATE DATABASE $1" >/dev/null
  echo "${base/\/terragrid?//$1?}"
}
echo "machine: $(nproc) cores, load $(cut -d' ' -f1-3 /proc/loadavg); $(psql_ "$base" 'SHOW server_version') fsync=$(psql_ "$base" 'SHOW fsync')"

# Starts a server (args...), sets $started_url and $started_pid.
start_server() {
  local log="$work/server_$RANDOM.log"
  "$server" --port 0 "$@" >"$log" 2>"$log.err" &
  started_pid=$!
  pids+=("$started_pid")
  started_url=""
  for _ in $(seq 1 300); do
    started_url="$(grep -o 'http://[^ ]*' "$log" | head -1 || true)"
    [ -n "$started_url" ] && break
    sleep 0.1
  done
  [ -n "$started_url" ] || { echo "bench_pg.sh: server did not start" >&2; cat "$log.err" >&2; exit 1; }
}
status_field() { curl -s "$1/api/v1/status" | /usr/bin/python3 -c "import json,sys; d=json.load(sys.stdin); print(d$2)"; }

if [[ "$parts" == *" 1 "* ]]; then
echo
echo "== 1. chunk writes per second (batches of 144 chunks of 16 KiB, ${writes_s} s)"
for round in 1 2; do
  for b in ${baseline:+"$baseline"} "$bench"; do
    [ "$b" = "$bench" ] && name=this || name=baseline
    echo "-- $name (round $round): $b"
    "$b" --url "$(newdb "writes4_${name}_$round")" --writers 4 --seconds "$writes_s"
    "$b" --url "$(newdb "writes1_${name}_$round")" --writers 1 --seconds "$writes_s"
  done
done
"$bench" --sqlite "$work/writes.sqlite" --seconds "$writes_s"
fi

if [[ "$parts" == *" 2 "* ]]; then
echo
echo "== 2. ingest per vehicle, SQLite vs PostgreSQL (urban, $scans scans, each to both in turn)"
common=(--set store.enabled=true --set store.checkpoint_interval_s=5)
start_server "${common[@]}" --set "store.path=\"$work/ingest.sqlite\""
sqlite_url="$started_url"
start_server "${common[@]}" --set store.backend=postgresql --set "store.url=\"$(newdb ingest)\"" \
  --set store.writer=bench --set "server.data_dir=\"$work/pg_server\""
pg_url="$started_url"
nice -n 0 "$sim" --scene urban --sensor hdl64e --scans "$scans" --post "$sqlite_url" \
  --post "$pg_url" --quiet --summary "$work/ingest.json" >/dev/null
/usr/bin/python3 - "$work/ingest.json" <<'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
a, b = s["servers"]
for name, t in (("sqlite", a), ("postgresql", b)):
    l = t["latency_ms"]
    print(f"{name:10s} POST->labels median {l['median']:.1f} ms  p95 {l['p95']:.1f} ms  max {l['max']:.1f} ms"
          f"  -> {1000.0 / l['median']:.1f} scans/s per vehicle")
print(f"postgresql/sqlite median latency ratio {b['latency_ms']['median'] / a['latency_ms']['median']:.3f}; "
      f"labels identical in {b['scans_equal_to_server_0_first_lap']} of {s['scans']} scans")
EOF
for u in "$sqlite_url" "$pg_url"; do
  echo "$u store: $(status_field "$u" "['store']['chunks_written']") chunk writes, $(status_field "$u" "['store']['checkpoints']") checkpoints, last $(status_field "$u" "['store']['last_checkpoint_ms']") ms"
done
fi

if [[ "$parts" == *" 3 "* ]]; then
echo
echo "== 3. the database away for ${outage_s} s under a 20 Hz vehicle"
outdb="$(newdb outage)"
start_server --set store.enabled=true --set store.checkpoint_interval_s=2 --set store.backend=postgresql \
  --set "store.url=\"$outdb\"" --set store.writer=outage --set "server.data_dir=\"$work/outage_server\""
out_url="$started_url"
out_scans=$(( (outage_s + 30) * 20 ))
nice -n 0 "$sim" --scene small_loop --sensor hdl64e --scans "$out_scans" --rate 20 --post "$out_url" \
  --quiet --summary "$work/outage.json" >/dev/null &
sim_pid=$!
pids+=("$sim_pid")
sleep 10
before="$(status_field "$out_url" "['scans_processed']")"
"$here/scripts/pg_cluster.sh" pause "$cluster"
t0=$(date +%s.%N)
peak=0
while (( $(echo "$(date +%s.%N) - $t0 < $outage_s" | bc) )); do
  b="$(status_field "$out_url" "['store']['backlog_chunks']")"
  (( b > peak )) && peak=$b
  sleep 1
done
during=$(( $(status_field "$out_url" "['scans_processed']") - before ))
ok_during="$(status_field "$out_url" "['store']['ok']")"
errors="$(status_field "$out_url" "['store']['errors']")"
"$here/scripts/pg_cluster.sh" resume "$cluster"
t1=$(date +%s.%N)
drain=-1
for _ in $(seq 1 600); do
  if [ "$(status_field "$out_url" "['store']['ok']")" = "True" ] &&
    [ "$(status_field "$out_url" "['store']['backlog_chunks']")" = "0" ]; then
    drain="$(echo "$(date +%s.%N) - $t1" | bc)"
    break
  fi
  sleep 0.1
done
wait "$sim_pid" || true
curl -s -X POST "$out_url/api/v1/map/checkpoint" >/dev/null
written="$(status_field "$out_url" "['store']['chunks_written']")"
counted="$(psql_ "$outdb" 'SELECT sum(writes) FROM terrain_chunk')"
dropped="$(status_field "$out_url" "['store']['chunks_dropped']")"
echo "scans labelled during the ${outage_s} s outage: $during (20 Hz: $((outage_s * 20)) expected); store.ok during it: $ok_during; errors: $errors"
echo "backlog peak: $peak chunks; written $drain s after the database was back; chunks dropped: $dropped"
echo "chunk writes: server $written, database sum(writes) $counted"
/usr/bin/python3 -c "import json; s=json.load(open('$work/outage.json')); t=s['servers'][0]; print('POST->labels over the run: median %.1f ms p95 %.1f ms max %.1f ms; %d scans, %d late' % (t['latency_ms']['median'], t['latency_ms']['p95'], t['latency_ms']['max'], s['scans'], s['late_scans']))"
fi
