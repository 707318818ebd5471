# shellcheck shell=bash
# Sourced by the benchmark scripts that feed real terragrid-servers on loopback ports
# (bench_long_drive.sh, bench_revisit_rss.sh): starting a server and stopping everything at exit.
# The caller sets before sourcing: `work` (the run's folder), `out` (empty: `work` is removed at
# exit) and `bench` (the script's name, for messages). It may set `sampler` to a background pid.
pids=()
sampler=""
servers_cleanup() {
  [ -n "$sampler" ] && kill "$sampler" 2>/dev/null || true
  for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
  for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
  [ -z "$out" ] && rm -rf "$work"
  return 0
}
trap servers_cleanup EXIT

# start_server NAME BINARY CONFIG DATA_DIR [--set ...]: a server niced on a free 127.0.0.1 port
# with its store in DATA_DIR; waits (at most 30 s) for its URL and sets url_NAME and pid_NAME.
start_server() {
  local name="$1" bin="$2" config="$3" data="$4"; shift 4
  mkdir -p "$data"
  nice -n 5 "$bin" --port 0 --config "$config" \
    --set "server.data_dir=\"$data\"" "$@" >"$work/$name.out" 2>"$work/$name.err" &
  local pid=$!
  pids+=("$pid")
  local u=""
  for _ in $(seq 1 300); do
    u="$(grep -o 'http://[^ ]*' "$work/$name.out" | head -1 || true)"
    [ -n "$u" ] && break
    kill -0 "$pid" 2>/dev/null || break
    sleep 0.1
  done
  [ -n "$u" ] || { echo "$bench: server $name did not start" >&2; cat "$work/$name.err" >&2; exit 1; }
  eval "url_$name=\$u; pid_$name=\$pid"
}
