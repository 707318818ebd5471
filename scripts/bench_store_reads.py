#!/usr/bin/python3
"""Reads far behind the vehicle and restarts on a large map (issue 12), measured in minutes.

A synthetic map of --km km (bench_fill_store: a straight strip along +x from x = 1 km, every cell
known) is written into an SQLite store, and real terragrid-servers (127.0.0.1, --port 0) open it:

1. restart: time from the server's exec to its first tile with known pixels at the far end of
   the map (--restarts rounds; with --baseline the two binaries alternate, each on its own copy);
2. reads under ingest: terragrid-sim streams small_loop (near the origin) into every server
   (--post each, each scan to all in turn) at --rate Hz while this client asks, alternating the
   servers, for native-zoom tiles and /terrain/height at random places at least --behind km
   from the vehicle; it prints p50/p95/p99 per server and kind, and whether the servers' tiles
   are byte-identical and their height answers (every field but the scan count) equal.

With --map FILE the servers open copies of that store instead (e.g. the map.sqlite a
bench_long_drive.sh run left in its --out folder, or that folder's data_on/) and the places
asked for are random cells of its stored chunks at least --min-distance m from the origin, where
the vehicle drives (reads only: --restarts 0).

With --repeats N every place's tile is asked N times in a row (bench_long_drive.sh's probes ask
each place 20 times while the vehicle drives on): the first asks, the later ones and all of them
pooled get percentiles of their own. The far tile on the 21 km drive's map in ~3 minutes, two
servers alternated:
  scripts/bench_store_reads.py build --baseline OTHER --map /tmp/drive21b/data_on --restarts 0 \
      --scans 2400 --repeats 20

Usage: scripts/bench_store_reads.py BUILD_DIR [--baseline OTHER_SERVER_BINARY] [--km 20]
       [--behind 10] [--scans 600] [--rate 20] [--restarts 3] [--vehicles 1] [--out DIR]
       [--map FILE|DIR [--min-distance 1000]] [--repeats 1]
Everything runs niced; every loop is bounded in count and time. Exit 0 when the run completed.
"""
import argparse
import http.client
import json
import os
import random
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
SOURCE = os.path.dirname(HERE)
X0 = 1000.0  # the strip starts here (m); the vehicle drives small_loop around the origin


def percentiles(v):
    if not v:
        return "-"
    s = sorted(v)
    pick = lambda p: s[min(len(s) - 1, int(round(p * (len(s) - 1))))]
    return "p50 %.2f  p95 %.2f  p99 %.2f ms (n=%d)" % (pick(0.5), pick(0.95), pick(0.99), len(s))


class Server:
    def __init__(self, name, binary, data_dir, config, work):
        self.name, self.binary, self.data_dir, self.config = name, binary, data_dir, config
        self.err = open(os.path.join(work, name + ".err"), "ab")
        self.proc = None
        self.port = None

    def start(self):
        t0 = time.monotonic()
        self.proc = subprocess.Popen(
            ["nice", "-n", "5", self.binary, "--port", "0", "--config", self.config,
             "--set", 'server.data_dir="%s"' % self.data_dir, "--set", "store.enabled=true"],
            stdout=subprocess.PIPE, stderr=self.err)
        line = self.proc.stdout.readline().decode()
        if "http://" not in line:
            raise SystemExit("bench_store_reads: %s did not start (see %s.err)" % (self.binary, self.name))
        self.port = int(line.strip().rsplit(":", 1)[1])
        self.conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)
        return t0

    def get(self, path):
        for attempt in range(2):
            try:
                self.conn.request("GET", path)
                r = self.conn.getresponse()
                return r.status, r.read()
            except (http.client.HTTPException, OSError):
                self.conn.close()
                self.conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)
                if attempt:
                    raise
        return 0, b""

    def stop(self):
        if self.proc:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(timeout=120)
            self.proc = None

    @property
    def url(self):
        return "http://127.0.0.1:%d" % self.port


def has_known_pixels(png):
    # The alpha channel of a tile: any non-zero alpha = a known pixel (PIL decodes the PNG).
    from PIL import Image
    import io
    im = Image.open(io.BytesIO(png)).convert("RGBA")
    return im.getextrema()[3][1] > 0


def stored_places(path, min_distance):
    # Every stored chunk at least min_distance from the origin, as two functions from [0, 1) to
    # the chunk's x and y span (map metres), from the store's own layout.
    import math
    import sqlite3
    db = sqlite3.connect("file:%s?mode=ro" % path, uri=True)
    meta = dict(db.execute("SELECT key, value FROM meta"))
    n, res = int(meta["chunk_cells"]), float(meta["resolution_m"])
    x0, y0 = float(meta["lattice_corner_x"]), float(meta["lattice_corner_y"])
    side = n * res
    out = []
    # DISTINCT: schema 2 keeps one row per vehicle and key.
    for cx, cy in db.execute("SELECT DISTINCT cx, cy FROM terrain_chunk ORDER BY cx, cy"):
        wx, sy = x0 + cx * side, y0 + cy * side
        if math.hypot(wx + side / 2, sy + side / 2) < min_distance:
            continue
        out.append(((lambda u, wx=wx: wx + u * side), (lambda u, sy=sy: sy + u * side)))
    db.close()
    if not out:
        raise SystemExit("bench_store_reads: no stored chunk %.0f m from the origin in %s" % (min_distance, path))
    return out


def tile_of(x, y, span):
    import math
    return int(math.floor(x / span)), int(math.floor(-y / span))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("build")
    ap.add_argument("--baseline", help="another terragrid-server binary, measured interleaved")
    ap.add_argument("--km", type=float, default=20.0)
    ap.add_argument("--behind", type=float, default=10.0)
    ap.add_argument("--scans", type=int, default=600)
    ap.add_argument("--rate", type=float, default=20.0)
    ap.add_argument("--restarts", type=int, default=3)
    ap.add_argument("--sensor", default="os1-64")
    ap.add_argument("--vehicles", type=int, default=1,
                    help="rows per chunk key in the map (one per vehicle: every read fuses them)")
    ap.add_argument("--out")
    ap.add_argument("--map", help="an existing SQLite map store to read instead of a synthetic one")
    ap.add_argument("--min-distance", type=float, default=1000.0,
                    help="with --map: the places' least distance from the origin (m)")
    ap.add_argument("--repeats", type=int, default=1,
                    help="asks of each place's tile in a row (the long drive's probes: 20)")
    a = ap.parse_args()
    if a.repeats < 1:
        raise SystemExit("bench_store_reads: --repeats must be at least 1")
    if a.map and os.path.isdir(a.map):
        a.map = os.path.join(a.map, "map.sqlite")
    if a.map and a.restarts:
        raise SystemExit("bench_store_reads: --map measures reads only (--restarts 0): a driven "
                         "map's chunks also hold cells no scan saw, so no place is sure to show data")
    if not a.map and not (a.behind * 1000 + 1000 < X0 + a.km * 1000):
        raise SystemExit("bench_store_reads: --km must exceed --behind by at least 1")
    build = os.path.abspath(a.build)
    config = os.path.join(SOURCE, "config", a.sensor + ".json")
    work = a.out or tempfile.mkdtemp(prefix="bench_store_reads.")
    os.makedirs(work, exist_ok=True)
    binaries = [("new", os.path.join(build, "bin", "terragrid-server"))]
    if a.baseline:
        binaries.append(("baseline", os.path.abspath(a.baseline)))

    # The map, and a copy per server (one SQLite store per server: its lock admits one).
    first = os.path.join(work, binaries[0][0], "map.sqlite")
    os.makedirs(os.path.dirname(first), exist_ok=True)
    t = time.monotonic()
    map_places = None
    if a.map:
        # The places from the copy: even a read-only SQLite open leaves -shm/-wal files beside
        # the database it opens, and the given store stays as it was.
        shutil.copy(a.map, first)
        map_places = stored_places(first, a.min_distance)
        print("bench_store_reads: the map %s (%.0f MiB), %d stored chunks at least %.0f m from the "
              "origin, work %s" % (a.map, os.path.getsize(a.map) / 2**20, len(map_places),
                                   a.min_distance, work))
    else:
        fill = subprocess.run(["nice", "-n", "5", os.path.join(build, "bin", "bench_fill_store"),
                               "--config", config, "--out", first, "--km", str(a.km), "--x0",
                               str(X0), "--vehicles", str(a.vehicles)],
                              check=True, capture_output=True, text=True)
        filled = json.loads(fill.stdout)
        print("bench_store_reads: %.1f km synthetic map, %d chunk rows (%d per key), %d obstacle "
              "regions of %.0f KB, %.0f MiB (written in %.1f s), work %s"
              % (a.km, filled["chunks"], a.vehicles, filled["regions"],
                 filled["region_bytes"] / 1e3, filled["bytes"] / 2**20, time.monotonic() - t,
                 work))
    for name, _ in binaries[1:]:
        os.makedirs(os.path.join(work, name), exist_ok=True)
        shutil.copy(first, os.path.join(work, name, "map.sqlite"))
    with open(os.path.join(work, "loadavg_start"), "w") as f:
        f.write(open("/proc/loadavg").read())
    print("load average at the start: %s" % open("/proc/loadavg").read().strip())

    servers = [Server(n, b, os.path.join(work, n), config, work) for n, b in binaries]
    res = None
    # 1. Restart: exec -> first tile with known pixels at the far end of the map.
    far_x, far_y = X0 + a.km * 1000.0 - 200.0, 0.0
    restart = {s.name: [] for s in servers}
    try:
        for rnd in range(a.restarts):
            order = servers if rnd % 2 == 0 else servers[::-1]
            for s in order:
                t0 = s.start()
                if res is None:
                    st = json.loads(s.get("/api/v1/status")[1])
                    res = st["grid"]["resolution_m"]
                span = 256 * res
                tx, ty = tile_of(far_x, 0.0, span)
                got = None
                deadline = time.monotonic() + 60
                while time.monotonic() < deadline:
                    code, body = s.get("/api/v1/terrain/tiles/20/%d/%d.png" % (tx, ty))
                    if code == 200 and has_known_pixels(body):
                        got = time.monotonic() - t0
                        break
                    time.sleep(0.01)
                restart[s.name].append(got)
                s.stop()
        for s in servers:
            print("restart, %s: first tile with data %s s after exec" % (
                s.name, " ".join("-" if v is None else "%.3f" % v for v in restart[s.name])))

        # 2. Reads under ingest.
        for s in servers:
            s.start()
        if res is None:  # --restarts 0: no restart read it
            res = json.loads(servers[0].get("/api/v1/status")[1])["grid"]["resolution_m"]
        sim = subprocess.Popen(
            ["nice", "-n", "5", os.path.join(build, "bin", "terragrid-sim"), "--scene", "small_loop",
             "--sensor", a.sensor, "--scans", str(a.scans), "--rate", str(a.rate), "--quiet",
             "--summary", os.path.join(work, "sim_summary.json")]
            + sum([["--post", s.url] for s in servers], []),
            stdout=subprocess.DEVNULL, stderr=open(os.path.join(work, "sim.err"), "wb"))
        rng = random.Random(12)
        span = 256 * res
        kinds = ("tile", "tile again", "height") if a.repeats > 1 else ("tile", "height")
        lat = {(s.name, k): [] for s in servers for k in kinds}
        tiles_differ = heights_differ = answered = asked = tile_asks = 0
        lo, hi = X0 + a.behind * 1000.0 + 700.0, X0 + a.km * 1000.0 - 10.0
        deadline = time.monotonic() + 3600
        i = 0
        while sim.poll() is None and time.monotonic() < deadline:
            if map_places:
                px, py = map_places[rng.randrange(len(map_places))]
                x, y = px(rng.random()), py(rng.random())
            else:
                x, y = rng.uniform(lo, hi), rng.uniform(-50.0, 50.0)
            tx, ty = tile_of(x, y, span)
            order = servers if i % 2 == 0 else servers[::-1]
            i += 1
            heights = {}
            for rep in range(a.repeats):
                tiles = {}
                for s in order:
                    t0 = time.perf_counter()
                    code, body = s.get("/api/v1/terrain/tiles/20/%d/%d.png" % (tx, ty))
                    lat[(s.name, "tile" if rep == 0 else "tile again")].append(
                        1000 * (time.perf_counter() - t0))
                    tiles[s.name] = (code, body)
                tile_asks += 1
                if len(set(tiles.values())) > 1:
                    tiles_differ += 1
            for s in order:
                t0 = time.perf_counter()
                code, body = s.get("/api/v1/terrain/height?x=%.3f&y=%.3f" % (x, y))
                lat[(s.name, "height")].append(1000 * (time.perf_counter() - t0))
                asked += 1
                if code == 200 and json.loads(body).get("source") == "store":
                    answered += 1
                # The whole answer (height, navigation fields, occupancy) but the scan count,
                # which differs between servers by timing.
                answer = json.loads(body) if code == 200 else None
                if answer is not None:
                    answer.pop("scans", None)
                heights[s.name] = json.dumps(answer, sort_keys=True)
            if len(set(heights.values())) > 1:
                heights_differ += 1
        sim.wait(timeout=600)
        loads = open("/proc/loadavg").read().strip()
        sim_summary = json.load(open(os.path.join(work, "sim_summary.json")))
        where = ("places of the map at least %.0f m from the origin" % a.min_distance if map_places
                 else "places %.1f-%.1f km behind" % ((lo - 600) / 1000, hi / 1000))
        print("reads under ingest (small_loop at %s Hz asked, %.1f Hz achieved, %d scans), %s; "
              "load average at the end: %s" % (a.rate, sim_summary["achieved_rate_hz"],
                                               sim_summary["scans"], where, loads))
        for s in servers:
            for k in kinds:
                print("  %-8s %-10s %s" % (s.name, k, percentiles(lat[(s.name, k)])))
            if a.repeats > 1:
                print("  %-8s %-10s %s" % (s.name, "tile, all", percentiles(
                    lat[(s.name, "tile")] + lat[(s.name, "tile again")])))
        print("  heights answered from the store: %d of %d" % (answered, asked))
        if len(servers) > 1:
            print("  tiles byte-identical across the servers: %d of %d; height answers (every field but "
                  "scans) equal: %d of %d" % (
                tile_asks - tiles_differ, tile_asks, i - heights_differ, i))
    finally:
        for s in servers:
            try:
                s.stop()
            except Exception:
                s.proc.kill()
        if not a.out:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
