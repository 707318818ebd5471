#!/usr/bin/python3
"""Saves native-zoom tiles of random stored places of a map as the server answers them, for
bench_png_encode (encode time and size on real tiles).

Usage: scripts/fetch_far_tiles.py BUILD_DIR MAP(.sqlite or its folder) OUT_DIR [--count 100]
       [--min-distance 1000] [--seed 1]
The server (127.0.0.1, --port 0) opens a copy of the map; the given map stays as it was. Only
tiles with known pixels are saved; at most 20 tries per tile wanted. Exit 0 when done.
"""
import argparse
import os
import random
import shutil
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_store_reads as bsr  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("build")
    ap.add_argument("map")
    ap.add_argument("out")
    ap.add_argument("--count", type=int, default=100)
    ap.add_argument("--min-distance", type=float, default=1000.0)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    path = os.path.join(a.map, "map.sqlite") if os.path.isdir(a.map) else a.map
    work = tempfile.mkdtemp(prefix="fetch_far_tiles.")
    data = os.path.join(work, "data")
    os.makedirs(data)
    shutil.copy(path, os.path.join(data, "map.sqlite"))
    places = bsr.stored_places(os.path.join(data, "map.sqlite"), a.min_distance)
    if not places:
        raise SystemExit("fetch_far_tiles: no stored chunk that far from the origin")
    os.makedirs(a.out, exist_ok=True)
    server = bsr.Server("server", os.path.join(os.path.abspath(a.build), "bin", "terragrid-server"),
                        data, os.path.join(bsr.SOURCE, "config", "os1-64.json"), work)
    server.start()
    import json
    span = 256 * json.loads(server.get("/api/v1/status")[1])["grid"]["resolution_m"]
    rng, saved, seen = random.Random(a.seed), 0, set()
    try:
        for _ in range(20 * a.count):
            if saved == a.count:
                break
            px, py = rng.choice(places)
            tx, ty = bsr.tile_of(px(rng.random()), py(rng.random()), span)
            if (tx, ty) in seen:
                continue
            seen.add((tx, ty))
            code, body = server.get("/api/v1/terrain/tiles/20/%d/%d.png" % (tx, ty))
            if code == 200 and bsr.has_known_pixels(body):
                with open(os.path.join(a.out, "20_%d_%d.png" % (tx, ty)), "wb") as f:
                    f.write(body)
                saved += 1
    finally:
        server.stop()
        shutil.rmtree(work, ignore_errors=True)
    print("fetch_far_tiles: %d tiles in %s" % (saved, a.out))
    return 0 if saved else 1


if __name__ == "__main__":
    sys.exit(main())
