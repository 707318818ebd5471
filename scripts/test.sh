#!/usr/bin/env bash
# Sets up, builds and runs every test (unit, HTTP integration, end-to-end, browser) with ctest.
# The last line says how many tests were skipped and which: without ../shared beside the
# repository only the tests that compare with the KITTI reference skip (the server, end-to-end
# and browser tests run on a simulated drive instead).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
scripts/setup.sh
log="$(mktemp)"
trap 'rm -f "$log"' EXIT
set +e
ctest --test-dir build --output-on-failure -j2 --timeout 900 2>&1 | tee "$log"
status=${PIPESTATUS[0]}
set -e
# ctest lists the tests that did not run as "NN - name (Skipped)".
skipped="$(sed -n 's/^[[:space:]]*[0-9]* - \(.*\) (Skipped)$/\1/p' "$log")"
count=0
[ -z "$skipped" ] || count="$(printf '%s\n' "$skipped" | wc -l)"
if [ "$count" -gt 0 ]; then
  reason="need ../shared KITTI reference"
  [ -d ../shared/data ] && reason="see each test's message above"
  echo "skipped: $count ($reason): $(printf '%s\n' "$skipped" | tr '\n' ' ' | sed 's/ $//')"
else
  echo "skipped: 0"
fi
exit "$status"
