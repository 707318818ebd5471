#!/usr/bin/env bash
# ASan + UBSan check (issue 11): builds terragrid-server with -DTERRAGRID_SANITIZE=address,undefined
# at -O1 -g1 into build-asan/ (under nice), then runs against that sanitized server
#   1. the bad-input suite: terragrid_bad_input_tests and terragrid_connection_tests of the normal
#      build (their servers: TERRAGRID_TEST_SERVER=build-asan/bin/terragrid-server);
#   2. a mixed load for --seconds (bench_connections --mode mixed: 3 posters at 10 Hz, tile/.bt/
#      status/metrics/height readers, every bad input of issue 11 in turn, --slow slow/idle
#      connections), then SIGTERM (exit status 0 expected);
#   3. then builds and runs the sanitized in-process suites of the octree and the PCD reader.
# Run it as `nice -n 10 scripts/sanitize_check.sh`. On a kernel with autogroup scheduling (one
# group per session) nice weighs a job only against the same session's jobs: anything else run
# at nice 0 from that session takes ~10x the sanitized build's share.
# Every process writes its sanitizer reports to build-asan/sanitizer-logs/ (ASAN_OPTIONS/
# UBSAN_OPTIONS log_path, leak check on); the script prints each step's outcome and the reports,
# and exits 1 on a failed step or any report.
# Usage: scripts/sanitize_check.sh [--build DIR] [--asan DIR] [--seconds 60] [--slow 32]
#                                  [--no-build]
set -uo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
normal=build
asan=build-asan
seconds=60
slow=32
do_build=1
while [ $# -gt 0 ]; do
  case "$1" in
    --build) normal="$2"; shift 2 ;;
    --asan) asan="$2"; shift 2 ;;
    --seconds) seconds="$2"; shift 2 ;;
    --slow) slow="$2"; shift 2 ;;
    --no-build) do_build=0; shift ;;
    -h|--help) sed -n '2,17p' "$0"; exit 0 ;;
    *) echo "sanitize_check.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
case "$normal" in /*) ;; *) normal="$here/$normal" ;; esac
case "$asan" in /*) ;; *) asan="$here/$asan" ;; esac

launcher=()
command -v ccache >/dev/null 2>&1 && launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
if [ $do_build -eq 1 ]; then
  echo "== build: $asan (ASan+UBSan, -O1 -g1) and the clients in $normal"
  : >"$asan.build.log"
  # -O1 -g1 (the sanitizers' own advice): every check stays; at -O2 -g GCC needs more than twice
  # the CPU per file (config.cpp: 33 s at -O1 -g1, over 67 s at -O2 -g), and under nice on a
  # loaded machine the build is what takes the time (docs/benchmarks.md).
  cmake -S . -B "$asan" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -g1 -DNDEBUG" \
    -DTERRAGRID_SANITIZE=address,undefined "${launcher[@]}" >"$asan.cmake.log" 2>&1 ||
    { tail -20 "$asan.cmake.log"; exit 1; }
  # The server now; the in-process suites after the server's checks (their results come first).
  nice -n 10 cmake --build "$asan" -j2 --target terragrid-server >>"$asan.build.log" 2>&1 ||
    { tail -40 "$asan.build.log"; exit 1; }
  nice -n 10 cmake --build "$normal" -j2 --target terragrid_bad_input_tests \
    terragrid_connection_tests bench_connections >"$asan.clients.log" 2>&1 ||
    { tail -40 "$asan.clients.log"; exit 1; }
fi
server="$asan/bin/terragrid-server"
for b in "$server" "$normal/bin/terragrid_bad_input_tests" "$normal/bin/terragrid_connection_tests" \
  "$normal/bin/bench_connections"; do
  [ -x "$b" ] || { echo "sanitize_check.sh: $b not built" >&2; exit 1; }
done
grep -q 'TERRAGRID_SANITIZE:STRING=address,undefined' "$asan/CMakeCache.txt" ||
  { echo "sanitize_check.sh: $asan is not an address,undefined build" >&2; exit 1; }

logs="$asan/sanitizer-logs"
rm -rf "$logs" && mkdir -p "$logs"
export ASAN_OPTIONS="log_path=$logs/asan:detect_leaks=1:halt_on_error=1:strict_string_checks=1"
export UBSAN_OPTIONS="log_path=$logs/ubsan:print_stacktrace=1:halt_on_error=1"
export LSAN_OPTIONS="log_path=$logs/lsan"
export TERRAGRID_TEST_SERVER="$server"

failed=0
step() {  # step NAME COMMAND...: runs it, prints ok/FAILED and the time it took
  local name="$1" t0 rc
  shift
  t0=$(date +%s)
  "$@" >"$logs/$name.out" 2>&1
  rc=$?
  if [ $rc -eq 0 ]; then
    printf '%-26s ok (%ss)\n' "$name" $(($(date +%s) - t0))
  else
    printf '%-26s FAILED (exit %s, %ss; see %s)\n' "$name" $rc $(($(date +%s) - t0)) "$logs/$name.out"
    grep -E '^\[  FAILED|Failure|error' "$logs/$name.out" | head -8
    failed=1
  fi
}
echo "== bad-input suite against $server"
step bad_input_tests "$normal/bin/terragrid_bad_input_tests"
step connection_tests "$normal/bin/terragrid_connection_tests"

echo "== mixed load for ${seconds} s (load average $(cut -d' ' -f1-3 /proc/loadavg))"
. "$here/scripts/lib/start_server.sh"
trap cleanup_server EXIT
if start_server "$server" --set server.log_level=warn; then
  "$normal/bin/bench_connections" --url "$url" --mode mixed --seconds "$seconds" --slow "$slow" \
    | tee "$logs/mixed_load.out"
  [ "${PIPESTATUS[0]}" -eq 0 ] || failed=1
  status=0
  stop_server || status=$?
  echo "server exit status after SIGTERM: $status"
  [ $status -eq 0 ] || failed=1
  cp "$server_err" "$logs/mixed_load_server.err"
else
  failed=1
fi

echo "== the in-process suites of the octree and the PCD reader, sanitized"
if [ $do_build -eq 1 ]; then
  nice -n 10 cmake --build "$asan" -j2 --target terragrid_octree_reader_tests terragrid_pcd_tests \
    >>"$asan.build.log" 2>&1 || { tail -40 "$asan.build.log"; failed=1; }
fi
step octree_reader_tests "$asan/bin/terragrid_octree_reader_tests"
step pcd_reader_tests "$asan/bin/terragrid_pcd_tests"

reports=$(find "$logs" -name 'asan.*' -o -name 'ubsan.*' -o -name 'lsan.*' | sort)
in_stderr=$(grep -l 'runtime error:\|ERROR: AddressSanitizer\|ERROR: LeakSanitizer' "$logs"/*.out "$logs"/*.err 2>/dev/null || true)
if [ -n "$reports" ] || [ -n "$in_stderr" ]; then
  echo "== sanitizer reports:"
  for f in $reports $in_stderr; do
    echo "-- $f"
    grep -m5 'ERROR\|runtime error\|SUMMARY' "$f"
  done
  failed=1
else
  echo "== no sanitizer report (ASan, UBSan, LeakSanitizer) from any process"
fi
[ $failed -eq 0 ] && echo "sanitize_check: ok" || echo "sanitize_check: FAILED"
exit $failed
