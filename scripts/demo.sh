#!/usr/bin/env bash
# The main demo: set up and build (scripts/setup.sh), start terragrid-server with the default
# configuration, replay the shared SemanticKITTI sample into it as a vehicle would (without the
# sample: a simulated drive, written by terragrid-sim), print the ground-segmentation metrics and
# the URLs of the viewer, a tile, the heightmap and the octree, and keep the server running until
# Ctrl-C.
#
#   scripts/demo.sh [--port N] [--sequence DIR | --sim SCENE [--sim-scans N]] [--frames LIST]
#                   [--rate R] [--stop] [--no-setup] [--build DIR]
#
#   --port N        port of the server (default 8080; 0: any free port)
#   --sequence DIR  a SemanticKITTI sequence folder (default ../shared/data/semantickitti/sequences/00;
#                   when that default is absent the demo drives a simulated urban street instead)
#   --sim SCENE     drive a simulated scene instead: urban, hills, offroad, … (any scene of
#                   config/scenes/) or a scene file; HDL-64E sensor, written into BUILD/demo/
#   --sim-scans N   scans of the simulated drive (default 100, about 75 m; 10 s at --rate 1)
#   --frames LIST   scans to replay, e.g. 0-2 or 9-3,2-0 (default: all)
#   --rate R        replay speed, a multiple of times.txt (default 1 = real time; 0 = flat out)
#   --stop          stop the server after printing the URLs instead of waiting for Ctrl-C
#   --no-setup      skip scripts/setup.sh (packages installed, already built)
#   --build DIR     build folder holding bin/terragrid-server (default build; with --no-setup)
#
# TERRAGRID_SHARED_DIR in the environment replaces ../shared as the place of the sample.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"

port=8080
shared="${TERRAGRID_SHARED_DIR:-$here/../shared}"
sequence="$shared/data/semantickitti/sequences/00"
sequence_given=0
sim=""
sim_scans=100
frames=""
rate=1
stop=0
setup=1
build="$here/build"

usage() { sed -n '2,25s/^# \{0,1\}//p' "$0"; }
die() { echo "demo: $*" >&2; exit 1; }
need_value() { [ $# -ge 2 ] && [ -n "$2" ] || die "$1 needs a value (see --help)"; }

while [ $# -gt 0 ]; do
  case "$1" in
    --port) need_value "$@"; port="$2"; shift 2 ;;
    --sequence) need_value "$@"; sequence="$2"; sequence_given=1; shift 2 ;;
    --sim) need_value "$@"; sim="$2"; shift 2 ;;
    --sim-scans) need_value "$@"; sim_scans="$2"; shift 2 ;;
    --frames) need_value "$@"; frames="$2"; shift 2 ;;
    --rate) need_value "$@"; rate="$2"; shift 2 ;;
    --build) need_value "$@"; build="$2"; shift 2 ;;
    --stop) stop=1; shift ;;
    --no-setup) setup=0; shift ;;
    -h|--help) usage; exit 0 ;;
    *) die "unknown argument '$1' (see --help)" ;;
  esac
done
[[ "$port" =~ ^[0-9]+$ ]] && [ "$port" -le 65535 ] || die "--port must be a number 0-65535, got '$port'"
[[ "$sim_scans" =~ ^[0-9]+$ ]] && [ "$sim_scans" -ge 1 ] || die "--sim-scans must be a number >= 1, got '$sim_scans'"
[ -z "$sim" ] || [ "$sequence_given" -eq 0 ] || die "--sim and --sequence exclude each other"
case "$sim" in /* | "") ;; */*) sim="$OLDPWD/$sim" ;; esac  # a scene file named from the caller's folder
if [ -n "$sim" ] && [[ "$sim" != */* ]] && [ ! -f "config/scenes/$sim.json" ]; then
  die "--sim: no scene '$sim' (config/scenes/ has: $(cd config/scenes && ls *.json | sed 's/\.json$//' | tr '\n' ' '))"
fi

# The data first: no point installing and building for minutes to find it missing. Without the
# default sample the demo still runs, on a simulated drive (terragrid-sim writes the same format).
if [ -z "$sim" ] && [ "$sequence_given" -eq 0 ] && [ ! -d "$sequence/velodyne" ]; then
  echo "demo: the KITTI sample is not at $sequence:" >&2
  echo "demo: driving a simulated urban street instead (terragrid-sim; --sim SCENE picks another)" >&2
  sim=urban
fi
if [ -z "$sim" ] && [ ! -d "$sequence/velodyne" ]; then
  cat >&2 <<EOF
demo: the KITTI sample sequence is not there:
demo:   $sequence
demo: terragrid's demo replays a SemanticKITTI sequence folder (velodyne/*.bin, labels/,
demo: poses.txt, calib.txt, times.txt). The shared sample lives in ../shared/data/ beside this
demo: repository (CC BY-NC-SA, never copied into it). Put it there or pass --sequence DIR.
EOF
  exit 1
fi
[ -n "$sim" ] || sequence="$(cd "$sequence" && pwd)"

if [ "$setup" -eq 1 ]; then
  echo "demo: scripts/setup.sh (packages, npm, build into build/)"
  scripts/setup.sh
fi
mkdir -p "$build" 2>/dev/null || true
build="$(cd "$build" && pwd)"
server_bin="$build/bin/terragrid-server"
[ -x "$server_bin" ] || die "$server_bin is missing: run scripts/setup.sh (or drop --no-setup)"
python=/usr/bin/python3
[ -x "$python" ] || python="$(command -v python3)" || die "python3 is missing: run scripts/setup.sh"

# The server runs in its own folder (its data_dir "data" is relative to it), logging to a file.
run_dir="$build/demo"
mkdir -p "$run_dir"
log="$run_dir/server.log"
server_pid=""
stop_server() {
  if [ -n "$server_pid" ] && kill -0 "$server_pid" 2>/dev/null; then
    kill "$server_pid" 2>/dev/null || true
    wait "$server_pid" 2>/dev/null || true
    echo "demo: server stopped"
  fi
  server_pid=""
}
trap 'stop_server' EXIT
trap 'echo; stop_server; exit 130' INT TERM

echo "demo: starting $server_bin --port $port (log: $log)"
(cd "$run_dir" && exec "$server_bin" --port "$port") >"$log" 2>&1 &
server_pid=$!

# Wait for the server's "listening on http://..." line (printed once it has bound its port, so a
# different server already on that port is never mistaken for ours), then for /api/v1/healthz.
url=""
candidate=""
for _ in $(seq 1 300); do
  if ! kill -0 "$server_pid" 2>/dev/null; then
    wait "$server_pid" 2>/dev/null || true
    server_pid=""
    echo "demo: the server exited during start-up; its log:" >&2
    sed 's/^/  /' "$log" >&2
    if grep -q "cannot listen" "$log"; then
      echo "demo: port $port is taken; pick another with --port N (0: any free port)" >&2
    fi
    exit 1
  fi
  candidate="$(grep -o 'listening on http://[^ ]*' "$log" | head -n1 | sed 's/^listening on //' || true)"
  if [ -n "$candidate" ] && "$python" - "$candidate/api/v1/healthz" <<'EOF' 2>/dev/null
import sys, urllib.request
with urllib.request.urlopen(sys.argv[1], timeout=1) as r:
    sys.exit(0 if r.status == 200 else 1)
EOF
  then
    url="$candidate"
    break
  fi
  sleep 0.1
done
[ -n "$url" ] || die "the server did not answer ${candidate:-on port $port} within 30 s (log: $log)"
echo "demo: server up at $url"
echo "demo: open the viewer now, it fills as the scans arrive: $url/"

if [ -n "$sim" ]; then
  # The simulated drive, written once per scene and length and kept for the next run.
  sim_bin="$build/bin/terragrid-sim"
  [ -x "$sim_bin" ] || die "$sim_bin is missing: run scripts/setup.sh (or drop --no-setup)"
  sequence="$run_dir/sim-$(basename "$sim" .json)-$sim_scans"
  if [ ! -f "$sequence/scene.json" ]; then
    rm -rf "$sequence"
    echo "demo: simulating $sim_scans scans of the '$sim' scene (HDL-64E) into $sequence"
    "$sim_bin" --scene "$sim" --sensor hdl64e --scans "$sim_scans" --out "$sequence" \
      || die "terragrid-sim failed"
  fi
fi

replay_args=(--url "$url" --sequence "$sequence" --evaluate --rate "$rate")
[ -n "$frames" ] && replay_args+=(--frames "$frames")
echo "demo: replaying ${sim:+the simulated drive }$sequence${frames:+ (frames $frames)}"
set +e
"$python" scripts/kitti_replay.py "${replay_args[@]}"
replay_status=$?
set -e
[ "$replay_status" -eq 0 ] || die "the replay failed (exit $replay_status); server log: $log"

# A tile that has data: of the tiles around the vehicle at the native zoom (TileJSON maxzoom),
# the one with the most known cells.
tile="$("$python" - "$url" <<'EOF'
import json, math, sys, urllib.request
url = sys.argv[1]
def get(path):
    with urllib.request.urlopen(url + path, timeout=10) as r:
        return r.status, r.read()
tj = json.loads(get("/api/v1/terrain/tiles.json")[1])
status = json.loads(get("/api/v1/status")[1])

def position(obj):
    # The grid (vehicle) position in the map frame, wherever /status keeps it.
    if isinstance(obj, dict):
        for key in ("grid_position", "position", "vehicle", "grid", "center", "centre"):
            v = obj.get(key)
            if isinstance(v, list) and len(v) >= 2 and all(isinstance(a, (int, float)) for a in v[:2]):
                return float(v[0]), float(v[1])
            if isinstance(v, dict) and isinstance(v.get("x"), (int, float)) and isinstance(v.get("y"), (int, float)):
                return float(v["x"]), float(v["y"])
        for v in obj.values():
            p = position(v)
            if p:
                return p
    return None

z = int(tj.get("maxzoom", 20))
metres = float(tj.get("metres_per_pixel", 0.33)) * 256.0
p = position(status) or (0.0, 0.0)
candidates = [(math.floor(p[0] / metres), math.floor(-p[1] / metres))]
candidates += [(candidates[0][0] + dx, candidates[0][1] + dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
def known_pixels(png):
    # Opaque pixels (cells with terrain); unknown cells are transparent. Without Pillow every
    # tile that answers counts as one.
    try:
        import io
        from PIL import Image
        img = Image.open(io.BytesIO(png)).convert("RGBA")
        return sum(1 for a in img.getchannel("A").getdata() if a > 0)
    except ImportError:
        return 1
    except Exception:
        return 0

best, best_count = None, 0
for x, y in dict.fromkeys(candidates):
    path = "/api/v1/terrain/tiles/%d/%d/%d.png" % (z, x, y)
    try:
        code, body = get(path)
    except Exception:
        continue
    count = known_pixels(body) if code == 200 else 0
    if count > best_count:
        best, best_count = url + path, count
if best:
    print(best)
EOF
)" || tile=""

cat <<EOF

terragrid is running at $url
  viewer      $url/
  tile        ${tile:-(no tile with data found; see $url/api/v1/terrain/tiles.json)}
  heightmap   $url/api/v1/terrain/heightmap.png
  octree      $url/api/v1/octree.bt
  status      $url/api/v1/status
EOF

if [ "$stop" -eq 1 ]; then
  stop_server
  exit 0
fi
echo "demo: press Ctrl-C to stop the server (pid $server_pid, log $log)"
wait "$server_pid" || true
server_pid=""
echo "demo: the server exited; its log: $log"
