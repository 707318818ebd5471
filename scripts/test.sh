#!/usr/bin/env bash
# Sets up, builds and runs every test (unit, HTTP integration, end-to-end, browser) with ctest.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
scripts/setup.sh
ctest --test-dir build --output-on-failure -j2 --timeout 900
