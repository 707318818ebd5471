#!/usr/bin/python3
"""Time per tile of the Web-Mercator scheme (map.geo) against the map-frame tiles, interleaved in
one run on one server (the machine's load hits both alike): a real terragrid-server on a free
loopback port, fed a drive, then ROUNDS rounds of the same tiles over keep-alive HTTP.

  /usr/bin/python3 scripts/bench_geo_tiles.py --server build/bin/terragrid-server \\
      --sequence build/test_drive/urban [--rounds 20]

Prints the median and 90th percentile in ms per tile kind.
"""
import argparse
import http.client
import json
import math
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "server"))
from live_server import LiveServer  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--server", required=True)
    p.add_argument("--sequence", required=True)
    p.add_argument("--rounds", type=int, default=20)
    a = p.parse_args()
    with LiveServer(a.server, "--set", "map.geo.mode=origin", "--set", "map.geo.origin.lat_deg=48.137",
                    "--set", "map.geo.origin.lon_deg=11.575", "--set",
                    "map.geo.origin.heading_deg=60") as s:
        s.post_scans(a.sequence, 6)
        tj = json.loads(s.get("/api/v1/terrain/mercator/tiles.json")[0])
        lon, lat = tj["center"][0], tj["center"][1]
        host, port = s.url.replace("http://", "").split(":")
        conn = http.client.HTTPConnection(host, int(port), timeout=60)

        def tile(z):
            n = 2 ** z
            x = int((lon + 180) / 360 * n)
            y = int((1 - math.log(math.tan(math.radians(lat)) + 1 / math.cos(math.radians(lat))) / math.pi) / 2 * n)
            return "/api/v1/terrain/mercator/%d/%d/%d.png" % (z, x, y)

        kinds = {
            "mercator z%d (maxzoom)" % tj["maxzoom"]: tile(tj["maxzoom"]),
            "mercator z%d" % (tj["maxzoom"] - 3): tile(tj["maxzoom"] - 3),
            "map-frame z20 (native)": "/api/v1/terrain/tiles/20/0/0.png",
            "map-frame z17": "/api/v1/terrain/tiles/17/0/0.png",
        }
        times = {k: [] for k in kinds}
        for _ in range(a.rounds):
            for k, path in kinds.items():
                t = time.perf_counter()
                conn.request("GET", path)
                r = conn.getresponse()
                r.read()
                times[k].append((time.perf_counter() - t) * 1000)
                assert r.status == 200, (path, r.status)
        for k, v in times.items():
            v.sort()
            print("%-26s median %6.1f ms   p90 %6.1f ms   (%d tiles)" %
                  (k, statistics.median(v), v[int(0.9 * (len(v) - 1))], len(v)))


if __name__ == "__main__":
    main()
