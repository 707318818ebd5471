#!/usr/bin/env bash
# Builds the fuzz targets (tests/fuzz/, libFuzzer + ASan + UBSan with clang, into build-fuzz/)
# and runs each for N seconds on its committed corpus (tests/fuzz/corpus/<target>/, which holds
# every reproducer of issue 11) plus what earlier runs found (build-fuzz/corpus/<target>/).
# Prints the executions per target and their sum; exits 1 on any crash, sanitizer report, leak,
# timeout or allocation over the limit (reproducer in build-fuzz/artifacts/<target>/), 77 when
# clang or libFuzzer is not installed (ctest counts that as skipped).
#   scripts/fuzz.sh [--seconds N] [--jobs J] [target...]     (default: 30 s, 1 job, every target)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
all=(raw_scan pcd pose_query pose_json route_params ot_leaf segmenter)
seconds=30
jobs=1
targets=()
while [ $# -gt 0 ]; do
  case "$1" in
    --seconds) seconds="$2"; shift 2 ;;
    --jobs) jobs="$2"; shift 2 ;;
    -h|--help) sed -n '2,9p' "$0"; exit 0 ;;
    *) targets+=("$1"); shift ;;
  esac
done
[ ${#targets[@]} -eq 0 ] && targets=("${all[@]}")
out="${TERRAGRID_FUZZ_BUILD:-$here/build-fuzz}"
mkdir -p "$out" && out="$(cd "$out" && pwd)"  # absolute: the fuzzers run in their own folder
mkdir -p "$out"

if ! command -v clang++ >/dev/null 2>&1; then
  echo "fuzz: skipped (clang++ not installed; scripts/setup.sh installs clang and libfuzzer-14-dev)"
  exit 77
fi
probe="$out/probe.cpp"
echo 'extern "C" int LLVMFuzzerTestOneInput(const unsigned char*, unsigned long) { return 0; }' >"$probe"
if ! clang++ -fsanitize=fuzzer,address,undefined "$probe" -o "$out/probe" >/dev/null 2>&1; then
  echo "fuzz: skipped (clang++ cannot link -fsanitize=fuzzer: libclang-rt-14-dev / libfuzzer-14-dev missing)"
  exit 77
fi

launcher=()
command -v ccache >/dev/null 2>&1 && launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
cmake -S tests/fuzz/project -B "$out" -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_BUILD_TYPE=None \
  "${launcher[@]}" >"$out/cmake.log" 2>&1 || { cat "$out/cmake.log"; exit 1; }
# A target the project did not define (fuzz_segmenter where the compiler lacks the vector builtins) is
# reported as not built, not run.
build_targets=()
runnable=()
for t in "${targets[@]}"; do
  if grep -q "^fuzz_$t:" <(cmake --build "$out" --target help 2>/dev/null | sed 's/^\.\.\. //; s/ .*//; s/$/:/'); then
    build_targets+=("fuzz_$t")
    runnable+=("$t")
  else
    echo "fuzz: fuzz_$t not built here ($(grep -o 'fuzz_segmenter not built.*' "$out/cmake.log" || echo 'no such target'))"
  fi
done
[ ${#runnable[@]} -eq 0 ] && { echo "fuzz: skipped (no target buildable)"; exit 77; }
targets=("${runnable[@]}")
cmake --build "$out" -j2 --target "${build_targets[@]}" >"$out/build.log" 2>&1 ||
  { tail -40 "$out/build.log"; exit 1; }

# Limits (tests/fuzz/fuzz_limits.hpp): inputs up to 64 KiB, decoders given a 1 MiB body limit,
# no single allocation over 16 MiB, 2 GiB resident at most (ASan's shadow included).
failed=0
total=0
printf '%-14s %12s %8s  %s\n' target executions seconds result
for t in "${targets[@]}"; do
  mkdir -p "$out/corpus/$t" "$out/artifacts/$t" "$out/work/$t"
  log="$out/$t.log"
  set +e
  # Run inside build-fuzz/work/<target>: with -jobs libFuzzer writes its workers' fuzz-<n>.log
  # into the working directory, which must not be the source tree.
  (cd "$out/work/$t" && rm -f fuzz-*.log &&
    "$out/fuzz_$t" -max_total_time="$seconds" -max_len=65536 -timeout=10 -rss_limit_mb=2048 \
      -malloc_limit_mb=16 -print_final_stats=1 -jobs="$jobs" -workers="$jobs" \
      -artifact_prefix="$out/artifacts/$t/" "$out/corpus/$t" "$here/tests/fuzz/corpus/$t") >"$log" 2>&1
  rc=$?
  set -e
  # With -jobs the stats are in the workers' fuzz-<n>.log files (libFuzzer also echoes a
  # finished job's log into its own output: counted from the workers' files only, once).
  stats_from="$log"
  ls "$out/work/$t"/fuzz-*.log >/dev/null 2>&1 && stats_from="$out/work/$t/fuzz-*.log"
  cat "$out/work/$t"/fuzz-*.log >>"$log" 2>/dev/null || true
  # shellcheck disable=SC2086
  execs=$(cat $stats_from | grep -o 'stat::number_of_executed_units: *[0-9]*' | awk '{s += $2} END {print s + 0}')
  total=$((total + execs))
  result=ok
  if [ $rc -ne 0 ] || grep -q 'ERROR: \(AddressSanitizer\|libFuzzer\|LeakSanitizer\)\|runtime error:\|==ERROR' "$log"; then
    result="FAILED (rc $rc, see $log)"
    failed=1
    grep -m3 'ERROR\|runtime error\|Test unit written' "$log" || true
  fi
  printf '%-14s %12s %8s  %s\n' "$t" "$execs" "$seconds" "$result"
done
echo "fuzz: $total executions in total"
exit $failed
