#!/usr/bin/python3
"""Two servers and one PostgreSQL against one server (issue 17, the headline target): does the
fused map of two vehicles, each streamed to its own server on one database, equal the map one
server builds from both streams interleaved by time?

  /usr/bin/python3 scripts/fleet_equality.py --server build/bin/terragrid-server \\
      --sim build/bin/terragrid-sim [--scene urban --scans 200 --offset 40 --rate 20]

1. terragrid-sim writes one drive of scans + offset scans; vehicle A drives scans 0 .. scans-1,
   vehicle B scans offset .. offset+scans-1 (the same road, B ahead by `offset` scans: their
   windows overlap all the way).
2. A throwaway cluster (scripts/pg_cluster.sh) with two databases.
   Two servers: server 1 (writer s1) gets A's stream, server 2 (writer s2) B's, each at --rate
   Hz on its own thread, on database `two` (B's first scan once A's is answered: A's first
   window places the lattice in both setups).
   One server: vehicle=a and vehicle=b on one server (writer s3), the scans interleaved by time
   (A's i-th, then B's i-th), on database `one`.
3. Every server checkpoints; the chunk writes each server counted (/status store.chunks_written)
   are compared with the database's count (sum(writes)): no update lost. The servers stop (their
   last checkpoint).
4. A fresh reader server on each database (no scans, so every answer is the store's fused map)
   is asked /terrain/height at every --step m over the drive's corridor; printed: cells known in
   both, known in only one, max and 99th percentile of |dh| and |dconf|, and the share within
   --max-dh / --max-dconf. Exit 1 with --check when a bound or a count fails.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

here = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(here, "..", "tests", "server"))
from live_server import LiveServer, sequence_scans  # noqa: E402


def psql(url, sql):
    return subprocess.run(["psql", "-X", "-q", "-t", "-A", url, "-c", sql], check=True,
                          capture_output=True, text=True).stdout.strip()


def database(base, name):
    psql(base, "CREATE DATABASE " + name)
    return base.replace("/terragrid?", "/" + name + "?")


def store_args(url, writer, data_dir, interval):
    return ["--set", "store.enabled=true", "--set", "store.backend=postgresql",
            "--set", 'store.url="%s"' % url, "--set", "store.writer=" + writer,
            "--set", 'server.data_dir="%s"' % data_dir,
            "--set", "store.checkpoint_interval_s=%g" % interval,
            "--set", "server.log_level=warn", "--set", "fleet.max_vehicles=4"]


def post(server, pose, body, query=""):
    status, _, data = server.post_scan(pose, body, query)
    if status != 200:
        raise RuntimeError("scan refused: %d %s" % (status, data[:200]))


def stream(server, scans, rate, late, after=None, first=None):
    """Posts `scans` at `rate` Hz (0: as fast as answered); counts the late ones. Waits for
    `after` (an Event) before its first scan and sets `first` once its first scan is answered."""
    if after is not None:
        after.wait(120.0)
    start = time.monotonic()
    for i, (pose, body) in enumerate(scans):
        due = start + i / rate if rate > 0 else 0
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        elif rate > 0 and wait < -1.0 / rate:
            late[0] += 1
        post(server, pose, body)
        if first is not None:
            first.set()


def settled_counts(servers, url):
    """(servers' chunk writes, database's sum(writes)), read until no commit fell in between."""
    for _ in range(100):
        before = sum(s.get_json("/api/v1/status")["store"]["chunks_written"] for s in servers)
        counted = int(psql(url, "SELECT coalesce(sum(writes), 0) FROM terrain_chunk"))
        after = sum(s.get_json("/api/v1/status")["store"]["chunks_written"] for s in servers)
        if before == after:
            return before, counted
        time.sleep(0.1)
    raise RuntimeError("the servers kept committing")


def checkpoint(server, count):
    server.wait_for_octree(count, 300.0)
    status, _, body = server.request("/api/v1/map/checkpoint", b"", method="POST")
    if status != 200:
        raise RuntimeError("checkpoint: %d %s" % (status, body[:200]))


def heights(server, points):
    """{(x, y): (height, confidence)} of the points the store knows."""
    out = {}
    for x, y in points:
        h = server.height_at(x, y)
        if h.get("known", True) and "height" in h:
            out[(x, y)] = (h["height"], h["confidence"])
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--server", required=True)
    p.add_argument("--sim", required=True)
    p.add_argument("--scene", default="urban")
    p.add_argument("--sensor", default="hdl64e")
    p.add_argument("--scans", type=int, default=200, help="scans per vehicle")
    p.add_argument("--offset", type=int, default=40, help="B drives this many scans ahead")
    p.add_argument("--rate", type=float, default=20.0, help="Hz per vehicle (0: as answered)")
    p.add_argument("--interval", type=float, default=1.0, help="store.checkpoint_interval_s")
    p.add_argument("--step", type=float, default=0.99, help="metres between compared points")
    p.add_argument("--corridor", type=float, default=20.0, help="half width compared, metres")
    p.add_argument("--max-dh", type=float, default=0.01)
    p.add_argument("--max-dconf", type=float, default=0.01)
    p.add_argument("--check", action="store_true", help="exit 1 when a bound or count fails")
    o = p.parse_args()

    with tempfile.TemporaryDirectory(prefix="terragrid-fleet-eq-") as work:
        os.chmod(work, 0o755)  # the cluster runs as the postgres user under root
        drive = os.path.join(work, "drive")
        subprocess.run([o.sim, "--scene", o.scene, "--sensor", o.sensor, "--scans",
                        str(o.scans + o.offset), "--out", drive, "--quiet"], check=True)
        scans = sequence_scans(drive, o.scans + o.offset)
        a, b = scans[:o.scans], scans[o.offset:o.offset + o.scans]
        cluster = os.path.join(work, "pg")
        base = subprocess.run([os.path.join(here, "pg_cluster.sh"), "start", cluster],
                              check=True, capture_output=True, text=True).stdout.strip()
        try:
            return compare(o, work, base, a, b)
        finally:
            subprocess.run([os.path.join(here, "pg_cluster.sh"), "stop", cluster],
                           capture_output=True)


def compare(o, work, base, a, b):
    two, one = database(base, "two"), database(base, "one")
    print("machine: %d cores, load %s; %s x2 vehicles, %d scans each, B %d scans ahead, %g Hz, "
          "checkpoints every %g s" % (os.cpu_count(), open("/proc/loadavg").read().split()[:3],
                                      o.scene, o.scans, o.offset, o.rate, o.interval))
    results = {}
    # Two servers, one vehicle each, both streams at once.
    with LiveServer(o.server, *store_args(two, "s1", os.path.join(work, "s1"), o.interval)) as s1, \
            LiveServer(o.server, *store_args(two, "s2", os.path.join(work, "s2"),
                                             o.interval)) as s2:
        late = [0]
        # B's first scan after A's first answer: A's first window places the map's lattice, as
        # in the one-server run (A's scan is posted first there). Otherwise the lattice would be
        # whichever server claimed first, and every cell would lie elsewhere in the two maps.
        a_placed = threading.Event()
        threads = [threading.Thread(target=stream, args=(s1, a, o.rate, late, None, a_placed)),
                   threading.Thread(target=stream, args=(s2, b, o.rate, late, a_placed, None))]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for s in (s1, s2):
            checkpoint(s, o.scans)
        written, counted = settled_counts([s1, s2], two)
        results["two"] = (written, counted, late[0])
        for s in (s1, s2):
            if s.stop()[0] != 0:
                raise RuntimeError("a server did not stop cleanly")
    # One server, both vehicles, the streams interleaved by time.
    with LiveServer(o.server, *store_args(one, "s3", os.path.join(work, "s3"), o.interval)) as s3:
        for (pa, ba), (pb, bb) in zip(a, b):
            post(s3, pa, ba, "&vehicle=a")
            post(s3, pb, bb, "&vehicle=b")
        checkpoint(s3, 0)  # every POST was answered with its labels: only the octree may lag
        written, counted = settled_counts([s3], one)
        results["one"] = (written, counted, 0)
        if s3.stop()[0] != 0:
            raise RuntimeError("the one server did not stop cleanly")
    # The corridor of both drives, read back through fresh servers from each database.
    xy = np.array([pose[:2, 3] for pose, _ in a + b])
    lo, hi = xy.min(axis=0) - o.corridor, xy.max(axis=0) + o.corridor
    points = [(float(x), float(y)) for x in np.arange(lo[0], hi[0], o.step)
              for y in np.arange(lo[1], hi[1], o.step)
              if np.min(np.hypot(xy[:, 0] - x, xy[:, 1] - y)) <= o.corridor]
    maps = {}
    for name, url in (("two", two), ("one", one)):
        with LiveServer(o.server, *store_args(url, "reader-" + name,
                                              os.path.join(work, "r" + name), 60.0)) as r:
            maps[name] = heights(r, points)
    both = sorted(set(maps["two"]) & set(maps["one"]))
    only = len(set(maps["two"]) ^ set(maps["one"]))
    dh = np.array([abs(maps["two"][k][0] - maps["one"][k][0]) for k in both])
    dc = np.array([abs(maps["two"][k][1] - maps["one"][k][1]) for k in both])
    ok = True
    for name, (written, counted, late) in results.items():
        lost = written != counted
        ok &= not lost
        print("%-3s server%s: chunk writes counted by the servers %d, by the database %d%s%s"
              % (name, "s" if name == "two" else "", written, counted,
                 " LOST %d" % (written - counted) if lost else " (none lost)",
                 ", %d scans posted late" % late if late else ""))
    print("points compared %d (of %d asked; known in only one map: %d)"
          % (len(both), len(points), only))
    if len(both):
        within = np.mean((dh <= o.max_dh) & (dc <= o.max_dconf))
        print("|dh| max %.4f m, p99 %.4f m, mean %.5f m; |dconf| max %.4f, p99 %.4f; "
              "within %g m and %g: %.2f %%" % (dh.max(), np.percentile(dh, 99), dh.mean(),
                                               dc.max(), np.percentile(dc, 99), o.max_dh,
                                               o.max_dconf, 100.0 * within))
        ok &= bool(dh.max() <= o.max_dh and dc.max() <= o.max_dconf)
    else:
        ok = False
    print(json.dumps({"compared": len(both), "only_one": only,
                      "max_dh": float(dh.max()) if len(both) else None,
                      "max_dconf": float(dc.max()) if len(both) else None,
                      "updates": {k: v[:2] for k, v in results.items()}}))
    return 0 if ok or not o.check else 1


if __name__ == "__main__":
    sys.exit(main())
