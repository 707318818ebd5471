#!/usr/bin/env bash
# Installs every Debian package terragrid needs (idempotent), the viewer's npm packages, and
# builds into build/. Usage: scripts/setup.sh [--no-build] [extra cmake args...]
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"

packages=(
  build-essential cmake pkg-config git
  libeigen3-dev nlohmann-json3-dev liboctomap-dev libpcl-dev libcpp-httplib-dev libopencv-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  python3-numpy python3-pil
  libgdal-dev gdal-bin curl
  nodejs npm chromium
  clang libclang-rt-14-dev libfuzzer-14-dev
  libsqlite3-dev sqlite3
  postgresql libpq-dev
  python3-rosbag python3-sensor-msgs python3-nav-msgs python3-tf2-msgs python3-geometry-msgs
  libproj-dev proj-bin
  python3-gdal
  libdeflate-dev zlib1g-dev
  libjemalloc-dev
)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
# nodejs may come from another repository than Debian's, with npm bundled: do not ask for npm then.
if command -v npm >/dev/null 2>&1; then
  missing=("${missing[@]/npm}")
fi
if command -v node >/dev/null 2>&1; then
  missing=("${missing[@]/nodejs}")
fi
filtered=()
for p in "${missing[@]}"; do [ -n "$p" ] && filtered+=("$p"); done
if [ ${#filtered[@]} -gt 0 ]; then
  echo "setup: installing ${filtered[*]}"
  sudo_cmd=""
  [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get update
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y --no-install-recommends "${filtered[@]}"
fi

# The viewer's JavaScript dependencies (Leaflet, three.js, playwright-core), from the lock file.
if [ -f web/package.json ]; then
  if [ -f web/package-lock.json ]; then
    (cd web && npm ci --no-audit --no-fund --loglevel=error)
  else
    (cd web && npm install --no-audit --no-fund --loglevel=error)
  fi
fi

# The ROS 2 .mcap replay client's packages (@mcap/core, @mcap/support, @foxglove/cdr).
if [ -f scripts/package-lock.json ]; then
  (cd scripts && npm ci --no-audit --no-fund --loglevel=error)
fi

if [ "${1:-}" = "--no-build" ]; then exit 0; fi
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release "$@"
cmake --build build -j"$(nproc)"
