#!/usr/bin/env bash
# A throwaway PostgreSQL cluster for tests and benchmarks: initdb + pg_ctl in DIR, listening only
# on a Unix socket in DIR (no TCP port, so clusters of several checkouts never collide).
#
#   scripts/pg_cluster.sh start DIR [--durable]   creates (if needed) and starts it; prints the URL
#   scripts/pg_cluster.sh stop DIR                stops it (fast shutdown) and removes DIR
#   scripts/pg_cluster.sh fresh DIR               stop, then start: a new empty cluster
#   scripts/pg_cluster.sh pause DIR               stops the server, keeps the data (outage tests)
#   scripts/pg_cluster.sh resume DIR              starts the kept data again
#   scripts/pg_cluster.sh url DIR                 prints the URL (postgresql:///terragrid?host=DIR)
#
# PostgreSQL refuses to run as root: as root the server runs as the `postgres` user (created by
# the Debian package) through runuser; otherwise as the calling user. Tests run with fsync off
# (a throwaway cluster need not survive a power loss); --durable keeps fsync on, for benchmarks
# whose figures must be those of a real deployment.
set -euo pipefail

cmd="${1:-}"
dir="${2:-}"
if [ -z "$cmd" ] || [ -z "$dir" ]; then
  echo "usage: $0 start|stop|fresh|pause|resume|url DIR [--durable]" >&2
  exit 64
fi
durable=0
[ "${3:-}" = "--durable" ] && durable=1

bin="${PG_BIN:-}"
if [ -z "$bin" ]; then
  for candidate in /usr/lib/postgresql/*/bin; do
    [ -x "$candidate/initdb" ] && bin="$candidate"
  done
fi
if [ -z "$bin" ] || [ ! -x "$bin/initdb" ]; then
  echo "pg_cluster: no initdb found (install the Debian package postgresql, or set PG_BIN)" >&2
  exit 69
fi

as_owner() {
  if [ "$(id -u)" -eq 0 ]; then
    runuser -u postgres -- "$@"
  else
    "$@"
  fi
}

owner="$(id -un)"
[ "$(id -u)" -eq 0 ] && owner=postgres
url="postgresql:///terragrid?host=$dir&user=$owner"
data="$dir/data"
log="$dir/server.log"

start_server() {
  # -w: wait until it accepts connections; -t: but not for ever.
  as_owner "$bin/pg_ctl" -D "$data" -l "$log" -w -t 30 -s start >/dev/null
}

case "$cmd" in
  start)
    mkdir -p "$dir"
    if [ ! -f "$data/PG_VERSION" ]; then
      [ "$(id -u)" -eq 0 ] && chown postgres: "$dir"
      chmod 0755 "$dir"
      as_owner "$bin/initdb" -D "$data" -U "$owner" --auth=trust --no-sync -E UTF8 \
        --no-locale >"$dir/initdb.log" 2>&1 || {
        cat "$dir/initdb.log" >&2
        exit 1
      }
      fsync=off
      [ "$durable" -eq 1 ] && fsync=on
      cat >>"$data/postgresql.conf" <<EOF
# pg_cluster.sh: a throwaway cluster on a Unix socket only
listen_addresses = ''
unix_socket_directories = '$dir'
fsync = $fsync
synchronous_commit = $([ "$durable" -eq 1 ] && echo on || echo off)
full_page_writes = $fsync
max_connections = 100
shared_buffers = 64MB
EOF
      start_server
      as_owner "$bin/createdb" -h "$dir" -U "$owner" terragrid
    elif ! as_owner "$bin/pg_ctl" -D "$data" status >/dev/null 2>&1; then
      start_server
    fi
    echo "$url"
    ;;
  stop)
    if [ -f "$data/PG_VERSION" ]; then
      # immediate: the cluster is thrown away, no shutdown checkpoint needed
      as_owner "$bin/pg_ctl" -D "$data" -m immediate -w -t 30 -s stop >/dev/null 2>&1 || true
    fi
    rm -rf "$dir"
    ;;
  fresh)
    "$0" stop "$dir"
    exec "$0" start "$dir" "${3:-}"
    ;;
  pause)
    as_owner "$bin/pg_ctl" -D "$data" -m fast -w -t 30 -s stop >/dev/null
    ;;
  resume)
    start_server
    ;;
  url)
    echo "$url"
    ;;
  *)
    echo "usage: $0 start|stop|fresh|pause|resume|url DIR [--durable]" >&2
    exit 64
    ;;
esac
