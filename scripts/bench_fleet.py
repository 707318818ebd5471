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
"""

import argparse
import json
import os
import sys
import time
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


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--server", required=True)
    p.add_argument("--sequence", required=True)
    p.add_argument("--vehicles", type=int, default=4)
    p.add_argument("--scans", type=int, default=12)
    p.add_argument("--config", default="", help="the server's --config (default: its own)")
    o = p.parse_args()
    tr = matrices(os.path.join(o.sequence, "calib.txt"), "Tr:")[0]
    poses = matrices(os.path.join(o.sequence, "poses.txt"))
    count = min(o.scans, len(poses))
    bodies = []
    for i in range(count):
        with open(os.path.join(o.sequence, "velodyne", "%06d.bin" % i), "rb") as f:
            bodies.append(f.read())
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
