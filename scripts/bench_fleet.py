#!/usr/bin/python3
"""Several vehicles on one server: what each vehicle costs in memory, and the ingest rate of one
vehicle alone against N vehicles interleaved, on a real terragrid-server (127.0.0.1, --port 0).

For N = 1 .. --vehicles: a fresh server, --scans scans per vehicle posted round-robin (the
vehicles drive the same scans, shifted 300 m apart so their windows do not overlap); printed per
N: the server's RSS after the drive (VmRSS), RSS growth per added vehicle, the grids' own memory
(/status vehicles[].memory_bytes), and scans/s over all vehicles and per vehicle. Runs serially
through the one ingest thread, so the total rate is what one server sustains.

  /usr/bin/python3 scripts/bench_fleet.py --server build/bin/terragrid-server \\
      --sequence build/test_drive/urban --vehicles 4 --scans 12

--flood K: fair ingest instead. One vehicle ("steady") posts --scans scans at 10 Hz (or as fast
as its labels come back, if slower), first alone, then while another ("flood0") posts the same
scans as fast as it can on K connections (--flood-vehicles M: the K connections spread over M
flooding vehicles flood0, flood1, ...); rounds alternate (--rounds) so that the machine's load
falls on both alike. Printed per round: the steady vehicle's POST -> labels (median, p90, max, ms),
the most scans it waited for (X-Queue-Wait-Scans), its refusals, and the flooder's answered scans/s
and 429s.
"""

import argparse
import json
import os
import sys
import threading
import time
import urllib.error
import urllib.request

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "server"))
from live_server import LiveServer, matrices  # noqa: E402


def rss_bytes(pid):
    with open("/proc/%d/status" % pid) as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def post(url, pose, body, vehicle):
    """(status, X-Queue-Wait-Scans or -1)."""
    q = "pose=" + ",".join("%.17g" % x for x in pose.reshape(-1)) + "&vehicle=" + vehicle
    req = urllib.request.Request(url + "/api/v1/scans?" + q, data=body,
                                 headers={"Content-Type": "application/octet-stream",
                                          "Accept": "application/octet-stream"})
    try:
        with urllib.request.urlopen(req, timeout=120) as r:
            r.read()
            return r.status, int(r.headers.get("X-Queue-Wait-Scans", -1))
    except urllib.error.HTTPError as e:
        e.read()
        return e.code, -1


def flood_rounds(o, scans):
    """scans: [(pose, body)]. Prints one line per round and mode."""
    print("%-7s %-6s %8s %8s %8s %10s %8s %12s %10s" % (
        "round", "mode", "med ms", "p90 ms", "max ms", "max wait", "refused", "flood scan/s",
        "flood 429"))
    extra = ["--config", o.config] if o.config else []
    with LiveServer(o.server, *extra, "--set", "server.log_level=warn") as s:
        for rnd in range(o.rounds):
            for mode in ("alone", "flood"):
                stop = threading.Event()
                counts = {"ok": 0, "429": 0}
                lock = threading.Lock()

                def flooder(k):
                    i = k
                    deadline = time.monotonic() + 300.0
                    while not stop.is_set() and time.monotonic() < deadline:
                        st, _ = post(s.url, *scans[i % len(scans)],
                                     "flood%d" % (k % o.flood_vehicles))
                        i += 1
                        with lock:
                            counts["ok" if st == 200 else "429"] += 1
                        if st != 200:
                            time.sleep(0.005)

                threads = []
                if mode == "flood":
                    threads = [threading.Thread(target=flooder, args=(k,)) for k in range(o.flood)]
                    for t in threads:
                        t.start()
                    time.sleep(1.0)  # until it holds its share
                flood_start = time.monotonic()
                with lock:
                    ok_before = counts["ok"]
                lat, waits, refused = [], [], 0
                start = time.monotonic()
                for i in range(o.scans):
                    pose, body = scans[i % len(scans)]
                    time.sleep(max(0.0, start + 0.1 * i - time.monotonic()))
                    t0 = time.monotonic()
                    st, w = post(s.url, pose, body, "steady")
                    lat.append(1e3 * (time.monotonic() - t0))
                    if st == 200:
                        waits.append(w)
                    else:
                        refused += 1
                elapsed = time.monotonic() - flood_start
                stop.set()
                for t in threads:
                    t.join()
                lat.sort()
                rate = (counts["ok"] - ok_before) / elapsed if mode == "flood" else 0.0
                print("%-7d %-6s %8.0f %8.0f %8.0f %10d %8d %12.2f %10d" % (
                    rnd, mode, lat[len(lat) // 2], lat[int(0.9 * (len(lat) - 1))], lat[-1],
                    max(waits) if waits else -1, refused, rate, counts["429"]))
                sys.stdout.flush()
    return 0


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--server", required=True)
    p.add_argument("--sequence", required=True)
    p.add_argument("--vehicles", type=int, default=4)
    p.add_argument("--scans", type=int, default=12)
    p.add_argument("--config", default="", help="the server's --config (default: its own)")
    p.add_argument("--flood", type=int, default=0,
                   help="fair ingest: the flooder's connections (0: the memory/rate table)")
    p.add_argument("--rounds", type=int, default=2, help="--flood: alone/flood rounds")
    p.add_argument("--flood-vehicles", type=int, default=1,
                   help="--flood: the flooding connections spread over this many vehicles")
    o = p.parse_args()
    tr = matrices(os.path.join(o.sequence, "calib.txt"), "Tr:")[0]
    poses = matrices(os.path.join(o.sequence, "poses.txt"))
    count = min(o.scans, len(poses))
    bodies = []
    for i in range(count):
        with open(os.path.join(o.sequence, "velodyne", "%06d.bin" % i), "rb") as f:
            bodies.append(f.read())
    if o.flood > 0:
        scans = []
        for i in range(count):
            pose = np.linalg.inv(tr) @ poses[i] @ tr
            scans.append((pose, bodies[i]))
        return flood_rounds(o, scans)
    print("%-9s %10s %14s %14s %10s %14s" % ("vehicles", "RSS MB", "RSS/vehicle MB",
                                            "grid MB each", "scans/s", "scans/s each"))
    base_rss = None
    for n in range(1, o.vehicles + 1):
        extra = ["--config", o.config] if o.config else []
        with LiveServer(o.server, *extra, "--set", "server.log_level=warn",
                        "--set", "fleet.max_vehicles=%d" % max(n, 1)) as s:
            start = time.monotonic()
            for i in range(count):
                for v in range(n):
                    pose = np.linalg.inv(tr) @ poses[i] @ tr
                    pose[0, 3] += 300.0 * v
                    q = "pose=" + ",".join("%.17g" % x for x in pose.reshape(-1))
                    if v > 0:
                        q += "&vehicle=v%d" % v
                    req = urllib.request.Request(
                        s.url + "/api/v1/scans?" + q, data=bodies[i],
                        headers={"Content-Type": "application/octet-stream",
                                 "Accept": "application/octet-stream"})
                    with urllib.request.urlopen(req, timeout=120) as r:
                        r.read()
            seconds = time.monotonic() - start
            status = json.loads(s.get("/api/v1/status")[0])
            rss = rss_bytes(s.proc.pid)
            grid = np.mean([v["memory_bytes"] for v in status["vehicles"][:n]])
            base_rss = rss if base_rss is None else base_rss
            per = (rss - base_rss) / (n - 1) if n > 1 else float("nan")
            total = n * count / seconds
            print("%-9d %10.1f %14.1f %14.1f %10.2f %14.2f" % (n, rss / 1e6, per / 1e6, grid / 1e6,
                                                                total, total / n))
    return 0


if __name__ == "__main__":
    sys.exit(main())
