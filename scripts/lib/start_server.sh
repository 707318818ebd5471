# Sourced by the benchmark and check scripts: start_server BIN [args...] starts a terragrid-server
# on a free loopback port (--port 0) in the background and sets $pid and $url (read from the line
# it prints once listening; its stderr goes to $server_err). stop_server sends SIGTERM and waits.
# The caller's EXIT trap should call stop_server.
pid=""
url=""
server_out="$(mktemp)"
server_err="$server_out.err"
start_server() {
  local bin="$1"
  shift
  : >"$server_out"
  # The store is on by default; a benchmark that does not ask for one says so.
  local store=(--set store.enabled=false)
  case " $* " in *store.enabled*) store=() ;; esac
  "$bin" --port 0 "$@" "${store[@]}" >"$server_out" 2>"$server_err" &
  pid=$!
  url=""
  for _ in $(seq 1 600); do
    url="$(grep -o 'http://[^ ]*' "$server_out" || true)"
    [ -n "$url" ] && return 0
    kill -0 "$pid" 2>/dev/null || break
    sleep 0.1
  done
  echo "$(basename "$0"): $bin did not start" >&2
  cat "$server_err" >&2
  return 1
}
# Returns the server's exit status (0 when none was running).
stop_server() {
  local status=0
  if [ -n "$pid" ]; then
    kill -TERM "$pid" 2>/dev/null || true
    wait "$pid" 2>/dev/null || status=$?
  fi
  pid=""
  return $status
}
cleanup_server() {
  stop_server || true
  rm -f "$server_out" "$server_err"
}
# require_built BUILD_DIR TARGET...: sets $build (absolute; relative to the repository otherwise)
# and exits 1 naming the cmake command when a target's binary in $build/bin is missing.
require_built() {
  build="$1"
  shift
  case "$build" in /*) ;; *) build="$here/$build" ;; esac
  local t
  for t in "$@"; do
    [ -x "$build/bin/$t" ] || {
      echo "$(basename "$0"): $build/bin/$t not built (cmake --build $build --target $*)" >&2
      exit 1
    }
  done
}
