#!/usr/bin/python3
"""Reads far behind the vehicle and restarts on a large map (issue 12), measured in minutes.

A synthetic map of --km km (bench_fill_store: a straight strip along +x from x = 1 km, every cell
known) is written into an SQLite store, and real terragrid-servers (127.0.0.1, --port 0) open it:

1. restart: time from the server's exec to its first tile with known pixels at the far end of
   the map (--restarts rounds after one untimed start of each; with --baseline the two binaries
   alternate, each on its own copy, the copies made alike and written out);
2. reads under ingest: terragrid-sim streams small_loop (near the origin) into every server
   (--post each, each scan to all in turn) at --rate Hz while this client asks, alternating the
   servers, for native-zoom tiles and /terrain/height at random places at least --behind km
   from the vehicle; it prints p50/p95/p99 per server and kind, and whether the servers' tiles
   are byte-identical (or, when their PNG encoders differ, pixel-identical) and their height
   answers (every field but the scan count) equal.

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

A "cold" ask is the first ask of a tile that server has never been asked for (a place's
first ask is drawn, among a few tries, from tiles not asked yet); "first ask" is the first of a
place's --repeats, cold or not. Every tile answer's Server-Timing (tile_request_timing.hpp: the
handler's read, fill, encode, its thread CPU and wall time) is split out for the cold asks, for
all of them and for the slowest 5 %: the handler's wall minus its CPU is its wait for a core or
a lock, the client's time minus the handler's wall is the request's read, write and the waits
around them. The servers' CPU time per thread (/proc/PID/task/*/stat: ingest, octree-worker,
octree-apply, map-keeper, http, ...) is printed per scan.

With --alone the servers are measured one at a time: the scans go in blocks of --block-scans,
each block to one server alone (a terragrid-sim of its own, small_loop from its start), the
servers taking turns, and each server asks its places only during its own blocks (the same
stream of places for each); without it every scan goes to every server and the asks alternate,
so two ingesting servers share the cores. The issue's target is one server under ingest:
  scripts/bench_store_reads.py build --baseline OTHER --map /tmp/drive21b/data_on --restarts 0 \
      --scans 2400 --repeats 20 --alone --ask-interval 0.2

Usage: scripts/bench_store_reads.py BUILD_DIR [--baseline OTHER_SERVER_BINARY] [--km 20]
       [--behind 10] [--scans 600] [--rate 20] [--restarts 3] [--vehicles 1] [--out DIR]
       [--map FILE|DIR [--min-distance 1000]] [--repeats 1] [--ask-interval 0]
       [--alone [--block-scans 200]] [--set KEY=VALUE ...] [--baseline-set KEY=VALUE ...]
       [--voxels HALF_M]
With --voxels every place is also asked for /octree/voxels.bin of a square around it, then of one
around the vehicle ("voxels car"), as the viewer's 3-D obstacle layer asks (160 m half side
around where it looks; a server before the store's voxels answers its whole live tree).
Everything runs niced; every loop is bounded in count and time. Exit 0 when the run completed.
"""
import argparse
import hashlib
import http.client
import json
import os
import random
import resource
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
    def __init__(self, name, binary, data_dir, config, work, settings=()):
        self.name, self.binary, self.data_dir, self.config = name, binary, data_dir, config
        self.settings = list(settings)
        self.err = open(os.path.join(work, name + ".err"), "ab")
        self.proc = None
        self.port = None

    def start(self):
        t0 = time.monotonic()
        self.proc = subprocess.Popen(
            ["nice", "-n", "5", self.binary, "--port", "0", "--config", self.config,
             "--set", 'server.data_dir="%s"' % self.data_dir, "--set", "store.enabled=true"]
            + sum([["--set", kv] for kv in self.settings], []),
            stdout=subprocess.PIPE, stderr=self.err)
        line = self.proc.stdout.readline().decode()
        if "http://" not in line:
            raise SystemExit("bench_store_reads: %s did not start (see %s.err)" % (self.binary, self.name))
        self.port = int(line.strip().rsplit(":", 1)[1])
        self.conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)
        return t0

    def get(self, path, timing=None):
        for attempt in range(2):
            try:
                self.conn.request("GET", path)
                r = self.conn.getresponse()
                if timing is not None:
                    timing.clear()
                    timing.update(server_timing(r.getheader("Server-Timing", "")))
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


def server_timing(header):
    # "read;dur=0.812, ..., faults;desc=12, runq;dur=0.02, lock;dur=0.5;desc=keeper_cache, ..."
    # -> {"read": 0.812, ..., "faults": 12, "runq": 0.02, "lock": 0.5, "lock_name": "keeper_cache"}
    # (ms; faults a count of the handler thread's page faults; a desc that is not a number is
    # the metric's name + "_name")
    out = {}
    for part in header.split(","):
        fields = part.strip().split(";")
        name = fields[0]
        for field in fields[1:]:
            key, _, value = field.partition("=")
            try:
                v = float(value)
            except ValueError:
                if key == "desc":
                    out[name + "_name"] = value.strip('"')
                continue
            if key == "dur" or (key == "desc" and name not in out):
                out[name] = v
    return out


def thread_cpu(pid):
    # CPU seconds (utime + stime) per thread name of a process, from /proc/PID/task/*/stat.
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    try:
        tasks = os.listdir("/proc/%d/task" % pid)
    except OSError:
        return out
    for t in tasks:
        try:
            stat = open("/proc/%d/task/%s/stat" % (pid, t)).read()
        except OSError:
            continue
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2:].split()
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


BACKGROUND = ("ingest", "octree", "checkpoint", "commit", "trim", "regions", "prefetch")


def stage_lines(asks, label, detail=True):
    # asks: [(client ms, {stage: ms})]; the median of each stage, over all and over the slowest 5 %;
    # where the handler's wait went (runq: a core, sleep: a lock or I/O, lock: the largest named
    # wait) and which of the server's own threads' work ran during the asks (bg_*).
    timed = [(ms, t) for ms, t in asks if "total" in t]
    if not timed:
        return []
    med = lambda xs: statistics.median(xs) if xs else float("nan")
    def summary(group):
        keys = [k for k in ("kept", "read", "fill", "encode", "cpu", "total") if any(k in t for _, t in group)]
        parts = ["%s %.2f" % (k, med([t.get(k, 0.0) for _, t in group])) for k in keys]
        if any("faults" in t for _, t in group):
            parts.append("page faults %.0f" % med([t.get("faults", 0.0) for _, t in group]))
        parts.append("wait in handler %.2f" % med([t["total"] - t["cpu"] for _, t in group]))
        if any("runq" in t for _, t in group):
            parts.append("of it runq %.2f, sleep %.2f, largest lock %.2f" % (
                med([t.get("runq", 0.0) for _, t in group]), med([t.get("sleep", 0.0) for _, t in group]),
                med([t.get("lock", 0.0) for _, t in group])))
        parts.append("outside handler %.2f" % med([ms - t["total"] for ms, t in group]))
        parts.append("client %.2f" % med([ms for ms, _ in group]))
        return ", ".join(parts)
    def beside(group):
        # Of the asks, the share during which each background work ran, and its mean overlap.
        out = []
        for b in BACKGROUND:
            ran = [t.get("bg_" + b, 0.0) for _, t in group]
            hit = [v for v in ran if v > 0]
            if hit:
                out.append("%s %d %% (%.2f ms)" % (b, round(100.0 * len(hit) / len(group)), statistics.mean(hit)))
        return ", ".join(out) or "none"
    timed.sort(key=lambda a: a[0])
    slow = timed[int(0.95 * (len(timed) - 1)):]
    lines = ["    %s, medians (ms): %s" % (label, summary(timed)),
             "    %s, slowest 5 %% (n=%d), medians (ms): %s" % (label, len(slow), summary(slow))]
    waits = sorted({k for _, t in timed for k in t if k.startswith("wait_")})
    if waits:
        # Every named wait (wait_NAME: a lock or a library call's sleep, wait_account.hpp): the
        # share of asks that waited on it, their total and the longest.
        def named(k):
            hit = [t[k] for _, t in timed if t.get(k, 0.0) > 0]
            return "%s %d of %d asks, %.2f ms in all, longest %.2f" % (
                k[5:], len(hit), len(timed), sum(hit), max(hit) if hit else 0.0)
        lines.append("    %s, named waits: %s" % (label, "; ".join(named(k) for k in waits)))
    if any("faults" in t for _, t in timed):
        # Fresh pages and the handler's CPU over all the asks, not only the slowest by time (an
        # allocator's page return shows here first: ~15 us of CPU per fault on this VM).
        q = lambda xs, f: sorted(xs)[min(len(xs) - 1, int(f * len(xs)))]
        faults = [t.get("faults", 0.0) for _, t in timed]
        cpu = [t["cpu"] for _, t in timed]
        lines.append("    %s, page faults p50 / p95 / max %.0f / %.0f / %.0f, asks with > 50 faults %d of %d, "
                     "handler CPU p50 / p95 %.2f / %.2f ms" % (
                         label, q(faults, 0.5), q(faults, 0.95), max(faults), sum(f > 50 for f in faults),
                         len(faults), q(cpu, 0.5), q(cpu, 0.95)))
    if any("runq" in t for _, t in timed):
        lines.append("    %s, the server's own work beside them (share of asks, mean overlap): all: %s; "
                     "slowest 5 %%: %s" % (label, beside(timed), beside(slow)))
        for ms, t in (slow if detail else []):
            bg = " ".join("%s %.1f" % (b, t["bg_" + b]) for b in BACKGROUND if t.get("bg_" + b, 0.0) > 0)
            lines.append("      slow ask %.2f ms: handler %.2f = cpu %.2f + runq %.2f + sleep %.2f "
                         "(largest %s %.2f), faults %.0f; beside: %s" % (
                             ms, t["total"], t["cpu"], t.get("runq", 0.0), t.get("sleep", 0.0),
                             t.get("lock_name", "-"), t.get("lock", 0.0), t.get("faults", 0.0), bg or "-"))
    return lines


def has_known_pixels(png):
    # The alpha channel of a tile: any non-zero alpha = a known pixel (PIL decodes the PNG).
    from PIL import Image
    import io
    im = Image.open(io.BytesIO(png)).convert("RGBA")
    return im.getextrema()[3][1] > 0


def pixel_digest(code, body):
    # A tile answer by its decoded pixels (PIL: mode, size, samples), so that two servers whose
    # PNG encoders write different bytes for the same pixels compare equal; a non-PNG answer by
    # its bytes.
    from PIL import Image
    import io
    try:
        im = Image.open(io.BytesIO(body))
        im.load()
    except Exception:
        return hashlib.sha1(b"raw %d " % code + body).hexdigest()
    return hashlib.sha1(b"%d %s %dx%d " % (code, im.mode.encode(), im.size[0], im.size[1]) +
                        im.tobytes()).hexdigest()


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
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a configuration setting of the new server (repeatable)")
    ap.add_argument("--baseline-set", action="append", default=[], metavar="KEY=VALUE",
                    help="a configuration setting of the baseline server (repeatable); with "
                         "--baseline-set and no --baseline the baseline is the new binary")
    ap.add_argument("--alone", action="store_true",
                    help="one server under ingest at a time, in alternating blocks of scans")
    ap.add_argument("--ask-interval", type=float, default=0.0,
                    help="seconds from one place's first ask to the next place's, on average "
                         "(each drawn from 0.75-1.25 x it, so the asks meet the ingest at every "
                         "phase; 0: back to back)")
    ap.add_argument("--block-scans", type=int, default=200,
                    help="with --alone: scans per block (one server's turn)")
    ap.add_argument("--voxels", type=float, default=0.0, metavar="HALF_M",
                    help="also ask at every place /octree/voxels.bin of the square of this half "
                         "side around it, all heights (the viewer's ask: 160); 0: none")
    a = ap.parse_args()
    if a.alone and a.block_scans < 20:
        raise SystemExit("bench_store_reads: --block-scans must be at least 20")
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
    if a.baseline or a.baseline_set:
        binaries.append(("baseline", os.path.abspath(a.baseline) if a.baseline else binaries[0][1]))

    # The map, and a copy per server (one SQLite store per server: its lock admits one). Every
    # server opens a copy made the same way and written out (fsync: clean pages in the page
    # cache, no writeback left), none the file the fill wrote: "new" opening that file and the
    # baseline a copy started 0.2-0.4 s apart in the fourteenth session's restarts.
    source = os.path.join(work, "source", "map.sqlite")
    os.makedirs(os.path.dirname(source), exist_ok=True)
    t = time.monotonic()
    map_places = None
    if a.map:
        # The places from the source copy: even a read-only SQLite open leaves -shm/-wal files
        # beside the database it opens, and the given store stays as it was.
        shutil.copy(a.map, source)
        map_places = stored_places(source, a.min_distance)
        print("bench_store_reads: the map %s (%.0f MiB), %d stored chunks at least %.0f m from the "
              "origin, work %s" % (a.map, os.path.getsize(a.map) / 2**20, len(map_places),
                                   a.min_distance, work))
    else:
        fill = subprocess.run(["nice", "-n", "5", os.path.join(build, "bin", "bench_fill_store"),
                               "--config", config, "--out", source, "--km", str(a.km), "--x0",
                               str(X0), "--vehicles", str(a.vehicles)],
                              check=True, capture_output=True, text=True)
        filled = json.loads(fill.stdout)
        print("bench_store_reads: %.1f km synthetic map, %d chunk rows (%d per key), %d obstacle "
              "regions of %.0f KB, %.0f MiB (written in %.1f s), work %s"
              % (a.km, filled["chunks"], a.vehicles, filled["regions"],
                 filled["region_bytes"] / 1e3, filled["bytes"] / 2**20, time.monotonic() - t,
                 work))
    for name, _ in binaries:
        copy = os.path.join(work, name, "map.sqlite")
        os.makedirs(os.path.dirname(copy), exist_ok=True)
        shutil.copy(source, copy)
        with open(copy, "rb+") as f:
            os.fsync(f.fileno())
    shutil.rmtree(os.path.dirname(source), ignore_errors=True)
    with open(os.path.join(work, "loadavg_start"), "w") as f:
        f.write(open("/proc/loadavg").read())
    print("load average at the start: %s" % open("/proc/loadavg").read().strip())

    servers = [Server(n, b, os.path.join(work, n), config, work,
                      a.set if n == "new" else a.baseline_set) for n, b in binaries]
    for s in servers:
        print("server %s: %s%s" % (s.name, s.binary, "".join(" --set " + kv for kv in s.settings)))
    res = None
    # 1. Restart: exec -> first tile with known pixels at the far end of the map.
    far_x, far_y = X0 + a.km * 1000.0 - 200.0, 0.0
    restart = {s.name: [] for s in servers}
    try:
        if a.restarts:
            # One start of each, not timed: the first exec of a binary and the first open of a
            # copy load pages the later starts find (the first start was the slowest of each
            # same-binary run); then every timed start finds the same.
            for s in servers:
                s.start()
                s.stop()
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
        for s in servers if a.restarts else []:
            print("restart, %s: first tile with data %s s after exec" % (
                s.name, " ".join("-" if v is None else "%.3f" % v for v in restart[s.name])))

        # 2. Reads under ingest.
        for s in servers:
            s.start()
        if res is None:  # --restarts 0: no restart read it
            res = json.loads(servers[0].get("/api/v1/status")[1])["grid"]["resolution_m"]
        rng = random.Random(12)
        span = 256 * res
        kinds = ("tile", "tile again", "height") if a.repeats > 1 else ("tile", "height")
        if a.voxels > 0:
            kinds += ("voxels", "voxels car")
        voxel_counts = {(s.name, k): [] for s in servers for k in ("voxels", "voxels car")}
        lat = {(s.name, k): [] for s in servers for k in kinds + ("tile cold",)}
        timed = {(s.name, k): [] for s in servers for k in ("tile cold", "tile", "height")}
        lo, hi = X0 + a.behind * 1000.0 + 700.0, X0 + a.km * 1000.0 - 10.0
        stream = []  # the places every server asks, in this order: (x, y, tile)
        asked = {s.name: set() for s in servers}  # tiles each server was asked for
        answers = {}  # (server, place, repeat or "height") -> what it answered
        pixels_of = {}  # a tile answer's digest -> its decoded pixels' digest (pixel_digest)
        store_answers = [0, 0]  # heights answered from the store, asked

        def place(k, tiles_asked):
            # Place k of the stream, drawn when first needed: among 50 tries, one whose tile the
            # server about to ask has not been asked for (every server walks the stream in order,
            # so each has then asked the same tiles).
            while len(stream) <= k:
                for _ in range(50):
                    if map_places:
                        px, py = map_places[rng.randrange(len(map_places))]
                        x, y = px(rng.random()), py(rng.random())
                    else:
                        x, y = rng.uniform(lo, hi), rng.uniform(-50.0, 50.0)
                    if tile_of(x, y, span) not in tiles_asked:
                        break
                stream.append((x, y, tile_of(x, y, span)))
            return stream[k]

        def ask_tile(s, k, rep):
            x, y, (tx, ty) = stream[k]
            cold = rep == 0 and (tx, ty) not in asked[s.name]
            asked[s.name].add((tx, ty))
            timing = {}
            t0 = time.perf_counter()
            code, body = s.get("/api/v1/terrain/tiles/20/%d/%d.png" % (tx, ty), timing)
            ms = 1000 * (time.perf_counter() - t0)
            lat[(s.name, "tile" if rep == 0 else "tile again")].append(ms)
            timed[(s.name, "tile")].append((ms, timing))
            if cold:
                lat[(s.name, "tile cold")].append(ms)
                timed[(s.name, "tile cold")].append((ms, timing))
            digest = hashlib.sha1(b"%d " % code + body).hexdigest()
            answers[(s.name, k, rep)] = digest
            if len(servers) > 1 and digest not in pixels_of:
                pixels_of[digest] = pixel_digest(code, body)

        def ask_height(s, k):
            x, y, _ = stream[k]
            t0 = time.perf_counter()
            timing = {}
            code, body = s.get("/api/v1/terrain/height?x=%.3f&y=%.3f" % (x, y), timing)
            ms = 1000 * (time.perf_counter() - t0)
            lat[(s.name, "height")].append(ms)
            timed[(s.name, "height")].append((ms, timing))
            store_answers[1] += 1
            answer = json.loads(body) if code == 200 else None
            if answer is not None:
                if answer.get("source") == "store":
                    store_answers[0] += 1
                # The whole answer (height, navigation fields, occupancy) but the scan count,
                # which differs between servers by timing.
                answer.pop("scans", None)
            answers[(s.name, k, "height")] = json.dumps(answer, sort_keys=True)

        def ask_voxels(s, k):
            if a.voxels <= 0:
                return
            # The place, then around the vehicle (where the viewer looks by default).
            x, y, _ = stream[k]
            v = json.loads(s.get("/api/v1/status")[1]).get("vehicle") or {"x": 0.0, "y": 0.0}
            for kind, (cx, cy) in (("voxels", (x, y)), ("voxels car", (v["x"], v["y"]))):
                h = a.voxels
                t0 = time.perf_counter()
                code, body = s.get("/api/v1/octree/voxels.bin?min=%.2f,%.2f,-100000&max=%.2f,%.2f,"
                                   "100000&max_voxels=250000" % (cx - h, cy - h, cx + h, cy + h))
                lat[(s.name, kind)].append(1000 * (time.perf_counter() - t0))
                voxel_counts[(s.name, kind)].append(len(body) // 16 if code == 200 else -1)

        sim_cpu = [0.0, None]  # the simulators' CPU seconds; the children's usage at a start

        def children_cpu():
            # Children waited for: only the simulators (the servers run to the end).
            u = resource.getrusage(resource.RUSAGE_CHILDREN)
            return u.ru_utime + u.ru_stime

        def simulate(targets, scans, summary):
            sim_cpu[1] = children_cpu()
            return subprocess.Popen(
                ["nice", "-n", "5", os.path.join(build, "bin", "terragrid-sim"), "--scene",
                 "small_loop", "--sensor", a.sensor, "--scans", str(scans), "--rate", str(a.rate),
                 "--quiet", "--summary", summary] + sum([["--post", s.url] for s in targets], []),
                stdout=subprocess.DEVNULL, stderr=open(os.path.join(work, "sim.err"), "ab"))

        cpu = {s.name: {} for s in servers}  # thread name -> CPU s while that server ingested
        ingested = {s.name: 0 for s in servers}  # scans posted to it
        achieved = []  # (scans, Hz) per simulator run
        deadline = time.monotonic() + 3600
        loads = [open("/proc/loadavg").read().split()[0]]

        def wait_sim(sim):
            sim.wait(timeout=600)
            sim_cpu[0] += children_cpu() - sim_cpu[1]

        def add_cpu(s, before, scans):
            after = thread_cpu(s.proc.pid)
            for name, v in after.items():
                cpu[s.name][name] = cpu[s.name].get(name, 0.0) + v - before.get(name, 0.0)
            ingested[s.name] += scans

        paced = [None]
        pace_rng = random.Random(5)

        def pace(now):
            # --ask-interval: sleeps until the interval since the last place's first ask is over.
            # Each interval is drawn from 0.75-1.25 x the one asked (mean the same): a fixed one
            # that is a whole number of scan periods (0.2 s at 20 Hz) held every ask of a block at
            # one phase of the ingest, so how many cold asks met a segmentation (two threads on
            # the two cores) was a few blocks' draw (3-36 % of them in the fourteenth session's
            # quiet runs, one server against the other).
            if paced[0] is not None and a.ask_interval > 0:
                interval = a.ask_interval * pace_rng.uniform(0.75, 1.25)
                time.sleep(max(0.0, paced[0] + interval - now))
            paced[0] = time.monotonic()

        if a.alone:
            blocks = max(len(servers), int(round(a.scans / a.block_scans)))
            next_place = {s.name: 0 for s in servers}
            for b in range(blocks):
                turn = b // len(servers)
                order = servers if turn % 2 == 0 else servers[::-1]  # A B B A ...
                s = order[b % len(servers)]
                before = thread_cpu(s.proc.pid)
                scans0 = json.loads(s.get("/api/v1/status")[1])["grid"]["scans"]
                summary = os.path.join(work, "sim_summary_%d.json" % b)
                sim = simulate([s], a.block_scans, summary)
                # Asks only once this block's scans arrive (the simulator builds its scene first).
                while sim.poll() is None and time.monotonic() < deadline:
                    if json.loads(s.get("/api/v1/status")[1])["grid"]["scans"] != scans0:
                        break
                    time.sleep(0.02)
                while sim.poll() is None and time.monotonic() < deadline:
                    pace(time.monotonic())
                    k = next_place[s.name]
                    place(k, asked[s.name])
                    for rep in range(a.repeats):
                        ask_tile(s, k, rep)
                    ask_height(s, k)
                    ask_voxels(s, k)
                    next_place[s.name] += 1
                wait_sim(sim)
                done = json.load(open(summary))
                achieved.append((done["scans"], done["achieved_rate_hz"]))
                add_cpu(s, before, done["scans"])
                loads.append(open("/proc/loadavg").read().split()[0])
            places_asked = min(next_place.values())
        else:
            before = {s.name: thread_cpu(s.proc.pid) for s in servers}
            summary = os.path.join(work, "sim_summary.json")
            sim = simulate(servers, a.scans, summary)
            k = 0
            while sim.poll() is None and time.monotonic() < deadline:
                pace(time.monotonic())
                order = servers if k % 2 == 0 else servers[::-1]
                place(k, asked[order[0].name])
                for rep in range(a.repeats):
                    for s in order:
                        ask_tile(s, k, rep)
                for s in order:
                    ask_height(s, k)
                for s in order:
                    ask_voxels(s, k)
                k += 1
            wait_sim(sim)
            done = json.load(open(summary))
            achieved.append((done["scans"], done["achieved_rate_hz"]))
            for s in servers:
                add_cpu(s, before[s.name], done["scans"])
            places_asked = k
            loads.append(open("/proc/loadavg").read().split()[0])
        where = ("places of the map at least %.0f m from the origin" % a.min_distance if map_places
                 else "places %.1f-%.1f km behind" % ((lo - 600) / 1000, hi / 1000))
        scans = sum(n for n, _ in achieved)
        hz = sum(n * r for n, r in achieved) / max(1, scans)
        print("reads under ingest (small_loop at %s Hz asked, %.1f Hz achieved, %d scans%s), %s; "
              "load average (1 min) %s" % (
                  a.rate, hz, scans,
                  ", one server at a time in %d blocks of %d" % (len(achieved), a.block_scans)
                  if a.alone else ", every scan to every server", where, " ".join(loads)))
        print("  the simulator's CPU per scan: %.2f ms (each scan cast once, posted to %s)" % (
            1000 * sim_cpu[0] / max(1, scans), "one server" if a.alone else "every server"))
        for s in servers:
            for k in kinds[:1] + ("tile cold",) + kinds[1:]:
                print("  %-8s %-10s %s" % (s.name, k, percentiles(lat[(s.name, k)])))
            if a.repeats > 1:
                print("  %-8s %-10s %s" % (s.name, "tile, all", percentiles(
                    lat[(s.name, "tile")] + lat[(s.name, "tile again")])))
                # A place's asks after its first are answered from its kept tile unless a commit
                # of one of its chunks (or the live window, or rows pending there) came between;
                # a first ask may be too, when an earlier place asked the same tile.
                asks = [t for _, t in timed[(s.name, "tile")] if "total" in t]
                if asks:
                    print("  %-8s %-10s %d of %d asks answered from a kept tile (%d of them a "
                          "place's first)" % (
                              s.name, "tile, all", sum(1 for t in asks if "kept" in t), len(asks),
                              len(asks) // a.repeats))
            # The cold asks split by whether the ingest (a segmentation) ran during the handler:
            # the two groups' percentiles compare servers whose asks met it in different shares.
            cold = timed[(s.name, "tile cold")]
            met = [ms for ms, t in cold if t.get("bg_ingest", 0.0) > 0]
            if any("total" in t for _, t in cold):
                print("  %-8s %-10s ingest beside %d %%: %s; without: %s" % (
                    s.name, "tile cold", round(100.0 * len(met) / max(1, len(cold))),
                    percentiles(met), percentiles([ms for ms, t in cold if t.get("bg_ingest", 0.0) <= 0])))
            for line in stage_lines(timed[(s.name, "tile cold")], "cold tiles' Server-Timing"):
                print(line)
            for line in stage_lines(timed[(s.name, "tile")], "all asks' Server-Timing", False):
                print(line)
            for line in stage_lines(timed[(s.name, "height")], "far heights' Server-Timing"):
                print(line)
            for kind in ("voxels", "voxels car") if a.voxels > 0 else ():
                v = voxel_counts[(s.name, kind)]
                print("    %s: boxes of %.0f m half side, voxels per answer %s; none %d of %d, "
                      "refused %d" % (kind, a.voxels, percentiles(v).replace(" ms", ""),
                                      sum(1 for c in v if c == 0), len(v),
                                      sum(1 for c in v if c < 0)))
            n = max(1, ingested[s.name])
            print("    CPU per scan ingested (ms, by thread): " + ", ".join(
                "%s %.2f" % (name, 1000 * v / n)
                for name, v in sorted(cpu[s.name].items(), key=lambda kv: -kv[1]) if v > 0))
        print("  places asked of every server: %d (%d distinct tiles); heights answered from the "
              "store: %d of %d" % (places_asked, len({t for _, _, t in stream[:places_asked]}),
                                   store_answers[0], store_answers[1]))
        if len(servers) > 1:
            same_tiles = same_pixels = same_heights = tile_pairs = 0
            for k in range(places_asked):
                for rep in range(a.repeats):
                    got = [answers.get((s.name, k, rep)) for s in servers]
                    if None not in got:
                        tile_pairs += 1
                        same_tiles += len(set(got)) == 1
                        # Bytes differ when the servers' PNG encoders differ: the decoded pixels
                        # (and the answer's code) must still be equal. Equal bytes need no decode.
                        same_pixels += len(set(got)) == 1 or len({pixels_of[d] for d in got}) == 1
                same_heights += len({answers.get((s.name, k, "height")) for s in servers}) == 1
            print("  tiles byte-identical across the servers: %d of %d, pixel-identical: %d of %d; "
                  "height answers (every field but scans) equal: %d of %d"
                  % (same_tiles, tile_pairs, same_pixels, tile_pairs, same_heights, places_asked))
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
