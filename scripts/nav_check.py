#!/usr/bin/python3
"""The navigation layers against the simulator's ground truth (issue 16, "what it must reach").

For every scene terragrid-sim writes a drive (or --sequence NAME=DIR names one already written),
its scans go with their poses into a real terragrid-server on 127.0.0.1 (--port 0), and then:

- occupancy: GET /api/v1/map/occupancy.pgm + .yaml for the drive's box grown by --radius-occ
  (30 m), against the truth of the scene: a cell is truly occupied when a point of an obstacle
  class (the simulator's own labels: not road, parking, sidewalk, other-ground, lane marking or
  terrain) lies in the band [occupancy.min, occupancy.max] above the *true* ground there
  (terrain_gt.bin), truly free when points fell in it and none did. A cell is observed when a
  point fell in it and its centre is within --radius-occ of a sensor position; agreement is the
  share of observed cells whose served state (decoded from the PGM) equals the truth, an
  unknown cell counting as a disagreement.
- slope: band 2 of GET /api/v1/terrain/dem.tif for the drive's box grown by --radius-slope
  (20 m), against the slope of the true ground computed the same way (the least-squares plane
  over traversability.radius_m, here on terrain_gt.bin sampled at the same offsets): RMSE in
  degrees over the known pixels within --radius-slope of a sensor position.
- curbs (scenes with curbs): a pixel is on a curb when the true step there (the same step,
  traversability.step_radius_m, on the true ground) is at least half the scene's curb height; the curb pixels are split by
  the side of the path they lie on (each side's curb is one curb), and a curb pixel is found when
  band 4 (step) reaches half the curb height within one pixel of it. Recall per curb over its
  observed pixels within --radius-slope.

  scripts/nav_check.py [--build build] [--scenes urban,slope25,hills] [--scans N]
                       [--sequence urban=DIR] [--json] [--check]

--check exits 1 when a figure misses its target (--min-agreement 0.98, --max-slope-rmse 2.0 on
slope25 and hills, --min-curb-recall on every curb); exit 2 for a broken setup. numpy and GDAL's
Python bindings (Debian python3-gdal) under /usr/bin/python3.
"""
import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
import urllib.request

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "scripts"))
import kitti_replay as kr  # noqa: E402  (the sequence's poses)
GROUND_CLASSES = (40, 44, 48, 49, 60, 72)
NOT_SCORED = (0, 1)  # unlabelled, outlier
SLOPE_SCENES = ("slope25", "hills")


def fail(message, code=2):
    print("nav_check: " + message, file=sys.stderr)
    sys.exit(code)


def sensor_poses(sequence):
    """T_world_velo per scan (the map frame of the server: Tr⁻¹ · P · Tr), 4x4, exactly as
    kitti_replay.py computes and sends it."""
    seq = kr.KittiSequence(sequence)
    return [np.vstack([np.array(p), [0.0, 0.0, 0.0, 1.0]]) for p in seq.poses or []]


class TerrainTruth:
    """terrain_gt.bin: the true ground height, bilinear between its samples."""

    def __init__(self, path):
        with open(path, "rb") as f:
            header = json.loads(f.readline())
            data = np.frombuffer(f.read(), dtype="<f4")
        self.x0, self.y0 = header["origin"]
        self.r = header["resolution"]
        self.cols, self.rows = header["cols"], header["rows"]
        self.h = data[: self.cols * self.rows].reshape(self.rows, self.cols).astype(np.float64)

    def at(self, x, y):
        u = (np.asarray(x) - self.x0) / self.r
        v = (np.asarray(y) - self.y0) / self.r
        i = np.clip(np.floor(u).astype(np.int64), 0, self.cols - 2)
        j = np.clip(np.floor(v).astype(np.int64), 0, self.rows - 2)
        fu, fv = np.clip(u - i, 0, 1), np.clip(v - j, 0, 1)
        h = self.h
        return ((1 - fu) * (1 - fv) * h[j, i] + fu * (1 - fv) * h[j, i + 1] +
                (1 - fu) * fv * h[j + 1, i] + fu * fv * h[j + 1, i + 1])


def disc(radius_m, spacing):
    """The analysis neighbourhood of terrain_analysis.cpp: offsets (di, dj) in samples."""
    k = max(1, int(np.floor(radius_m / spacing + 1e-9)))
    r2 = (radius_m / spacing) ** 2 + 1e-9
    return [(di, dj) for dj in range(-k, k + 1) for di in range(-k, k + 1)
            if di * di + dj * dj <= r2 or abs(di) + abs(dj) <= 1]


def line_step(z):
    """terrain_analysis.cpp's step through the centre of lines z[0 … 2K] (axis 0): the jumps less
    their median, summed over the run of same-sign excess that contains a jump next to the
    centre."""
    d = np.diff(z, axis=0)
    e = d - np.median(d, axis=0)
    k = (z.shape[0] - 1) // 2
    best = np.zeros(z.shape[1:])
    for c in (k - 1, k):
        sign = np.sign(e[c])
        total = e[c].copy()
        for seq in (range(c - 1, -1, -1), range(c + 1, d.shape[0])):
            alive = sign != 0
            for i in seq:
                alive &= np.sign(e[i]) == sign
                total += np.where(alive, e[i], 0.0)
        best = np.maximum(best, np.abs(np.where(sign != 0, total, 0.0)))
    return best


def true_slope_and_step(truth, xs, ys, spacing, config):
    """Slope (degrees) and step (m) of the true ground at the points, as terrain_analysis.cpp
    computes them from heights at the same offsets (east = +di, north = −dj)."""
    offsets = disc(config["radius_m"], spacing)
    z = {o: truth.at(xs + o[0] * spacing, ys - o[1] * spacing) for o in offsets}
    # A full symmetric disc: the plane's gradient is Σ dx·z / Σ dx² (and likewise for y).
    dx = np.array([o[0] * spacing for o in offsets])
    dy = np.array([-o[1] * spacing for o in offsets])
    stack = np.stack([z[o] for o in offsets])
    b = np.tensordot(dx, stack, axes=1) / np.sum(dx * dx)
    c = np.tensordot(dy, stack, axes=1) / np.sum(dy * dy)
    slope = np.degrees(np.arctan(np.hypot(b, c)))
    k = max(1, int(np.floor(config["step_radius_m"] / spacing + 1e-9)))
    along_x = np.stack([truth.at(xs + t * spacing, ys) for t in range(-k, k + 1)])
    along_y = np.stack([truth.at(xs, ys - t * spacing) for t in range(-k, k + 1)])
    return slope, np.maximum(line_step(along_x), line_step(along_y))


class Server:
    def __init__(self, binary, config, overrides=()):
        # The store is on by default: this check compares one drive's outputs, so it has none
        # unless an override asks for it.
        if not any("store.enabled" in o for o in overrides):
            overrides = (*overrides, "store.enabled=false")
        sets = [a for o in overrides for a in ("--set", o)]
        self.proc = subprocess.Popen([binary, "--port", "0", "--config", config, *sets],
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        m = re.search(r"http://[\d.]+:\d+", self.proc.stdout.readline())
        if not m:
            self.proc.kill()
            fail("the server printed no URL")
        self.url = m.group(0)

    def get(self, path):
        with urllib.request.urlopen(self.url + path, timeout=120) as r:
            return r.read()

    def post_scan(self, body, pose):
        query = ",".join("%.17g" % v for v in pose.reshape(-1))
        req = urllib.request.Request(self.url + "/api/v1/scans?pose=" + query, data=body,
                                     headers={"Content-Type": "application/octet-stream"})
        with urllib.request.urlopen(req, timeout=120) as r:
            r.read()

    def wait_for_octree(self, scans):
        for _ in range(1200):  # at most 60 s
            s = json.loads(self.get("/api/v1/status"))
            if s["scans_processed"] >= scans and s["octree_lag_scans"] == 0 and s["octree_queue_depth"] == 0:
                return s
            time.sleep(0.05)
        fail("the octree did not catch up within 60 s")

    def stop(self):
        self.proc.terminate()
        self.proc.wait(timeout=60)


def read_pgm(data):
    m = re.match(rb"P5\s+(?:#[^\n]*\n\s*)*(\d+)\s+(\d+)\s+(\d+)\s", data)
    if not m:
        fail("the occupancy map is not a binary PGM", 1)
    w, h = int(m.group(1)), int(m.group(2))
    return np.frombuffer(data[m.end():m.end() + w * h], np.uint8).reshape(h, w)


def read_yaml(text):
    out = {}
    for line in text.decode().splitlines():
        key, _, value = line.partition(":")
        out[key.strip()] = value.strip()
    out["origin"] = [float(v) for v in out["origin"].strip("[]").split(",")]
    out["resolution"] = float(out["resolution"])
    return out


def read_dem(data, path):
    from osgeo import gdal
    with open(path, "wb") as f:
        f.write(data)
    ds = gdal.Open(path)
    t = ds.GetGeoTransform()
    bands = {ds.GetRasterBand(b).GetDescription(): ds.GetRasterBand(b).ReadAsArray()
             for b in range(1, ds.RasterCount + 1)}
    nodata = ds.GetRasterBand(1).GetNoDataValue()
    return t, bands, nodata


def box_query(lo, hi):
    return "min=%.3f,%.3f&max=%.3f,%.3f" % (lo[0], lo[1], hi[0], hi[1])


def near_drive(xs, ys, positions, radius):
    d2 = np.full(xs.shape, np.inf)
    for p in positions:
        d2 = np.minimum(d2, (xs - p[0]) ** 2 + (ys - p[1]) ** 2)
    return d2 <= radius * radius


def check_scene(args, name, sequence, config):
    scene = json.load(open(os.path.join(sequence, "scene.json")))
    sensor = scene["sensor"]["name"]
    fragment = os.path.join(ROOT, "config", sensor + ".json")
    poses = sensor_poses(sequence)
    scans = min(len(poses), len(os.listdir(os.path.join(sequence, "velodyne"))))
    truth = TerrainTruth(os.path.join(sequence, "terrain_gt.bin"))
    occ_lo, occ_hi = config["occupancy"]
    positions = np.array([p[:2, 3] for p in poses[:scans]])

    server = Server(os.path.join(args.build, "bin", "terragrid-server"), fragment, args.set)
    try:
        # Truth occupancy from the scans' own points, gathered while they are sent.
        points = []
        for k in range(scans):
            with open(os.path.join(sequence, "velodyne", "%06d.bin" % k), "rb") as f:
                body = f.read()
            server.post_scan(body, poses[k])
            xyz = np.frombuffer(body, "<f4").reshape(-1, 4)[:, :3].astype(np.float64)
            labels = np.fromfile(os.path.join(sequence, "labels", "%06d.label" % k),
                                 "<u4") & 0xFFFF
            world = (poses[k][:3, :3] @ xyz.T).T + poses[k][:3, 3]
            keep = np.linalg.norm(world[:, :2] - poses[k][:2, 3], axis=1) <= args.radius_occ
            points.append((world[keep], labels[keep]))
        status = server.wait_for_octree(scans)

        lo = positions.min(axis=0) - args.radius_occ
        hi = positions.max(axis=0) + args.radius_occ
        q = box_query(lo, hi)
        pgm = read_pgm(server.get("/api/v1/map/occupancy.pgm?" + q))
        meta = read_yaml(server.get("/api/v1/map/occupancy.yaml?" + q))
        lo_s = positions.min(axis=0) - args.radius_slope
        hi_s = positions.max(axis=0) + args.radius_slope
        with tempfile.TemporaryDirectory() as tmp:
            t, bands, nodata = read_dem(
                server.get("/api/v1/terrain/dem.tif?" + box_query(lo_s, hi_s) +
                           "&min_confidence=%g" % args.min_confidence),
                os.path.join(tmp, "dem.tif"))
    finally:
        server.stop()

    # ---- occupancy ---------------------------------------------------------------------------
    res = meta["resolution"]
    rows, cols = pgm.shape
    west, south = meta["origin"][0], meta["origin"][1]
    north = south + rows * res
    observed = np.zeros(pgm.shape, bool)
    occupied = np.zeros(pgm.shape, bool)
    for world, labels in points:
        i = np.floor((world[:, 0] - west) / res).astype(np.int64)
        j = np.floor((north - world[:, 1]) / res).astype(np.int64)
        inside = (i >= 0) & (j >= 0) & (i < cols) & (j < rows) & ~np.isin(labels, NOT_SCORED)
        i, j, w, lab = i[inside], j[inside], world[inside], labels[inside]
        observed[j, i] = True
        above = w[:, 2] - truth.at(w[:, 0], w[:, 1])
        hit = ~np.isin(lab, GROUND_CLASSES) & (above >= occ_lo) & (above <= occ_hi)
        occupied[j[hit], i[hit]] = True
    jj, ii = np.mgrid[0:rows, 0:cols]
    cx, cy = west + (ii + 0.5) * res, north - (jj + 0.5) * res
    scored = observed & near_drive(cx, cy, positions, args.radius_occ)
    served_occ = pgm == 0
    served_free = pgm == 254
    agree = scored & ((occupied & served_occ) | (~occupied & served_free))
    n = int(scored.sum())
    occupancy = {
        "observed_cells": n,
        "agreement": float(agree.sum()) / n if n else 0.0,
        "true_occupied": int((scored & occupied).sum()),
        "served_occupied_of_true_occupied":
            float((scored & occupied & served_occ).sum()) / max(1, int((scored & occupied).sum())),
        "served_unknown": float((scored & (pgm == 205)).sum()) / n if n else 0.0,
        "false_occupied": int((scored & ~occupied & served_occ).sum()),
        "missed_occupied": int((scored & occupied & ~served_occ).sum()),
    }

    # ---- slope and curbs (band 2 and 4 of dem.tif) ---------------------------------------------
    pixel = t[1]
    slope_band, step_band = bands["slope_deg"], bands["step_m"]
    drows, dcols = slope_band.shape
    jj, ii = np.mgrid[0:drows, 0:dcols]
    px, py = t[0] + (ii + 0.5) * pixel, t[3] - (jj + 0.5) * pixel
    known = (slope_band != nodata) & near_drive(px, py, positions, args.radius_slope)
    true_slope, true_step = true_slope_and_step(truth, px, py, pixel, config["traversability"])
    err = slope_band[known] - true_slope[known]
    slope = {
        "pixels": int(known.sum()),
        "rmse_deg": float(np.sqrt(np.mean(err ** 2))) if err.size else float("nan"),
        "bias_deg": float(np.mean(err)) if err.size else float("nan"),
        "true_mean_deg": float(np.mean(true_slope[known])) if err.size else float("nan"),
    }
    curb_height = float(scene_curb_height(name))
    curbs = []
    if curb_height > 0:
        threshold = 0.5 * curb_height
        on_curb = known & (true_step >= threshold)
        # Our step within one pixel (a 3 × 3 maximum) of each curb pixel.
        ours = np.where(step_band != nodata, step_band, 0.0)
        padded = np.pad(ours, 1)
        near_max = np.max([padded[1 + dj:1 + dj + drows, 1 + di:1 + di + dcols]
                           for dj in (-1, 0, 1) for di in (-1, 0, 1)], axis=0)
        side = side_of_path(px, py, positions)
        for label, sign in (("left", 1), ("right", -1)):
            mine = on_curb & (side == sign)
            m = int(mine.sum())
            if m < args.min_curb_pixels:
                continue
            curbs.append({"curb": label, "pixels": m,
                          "recall": float((mine & (near_max >= threshold)).sum()) / m})
    return {"scene": name, "scans": scans, "octree_scans": status["octree"]["scans_inserted"],
            "occupancy": occupancy, "slope": slope, "curb_height_m": curb_height,
            "curbs": curbs}


def scene_curb_height(name):
    path = os.path.join(ROOT, "config", "scenes", name + ".json")
    if not os.path.exists(path):
        return 0.0
    text = re.sub(r"//[^\n]*", "", open(path).read())
    return float(json.loads(text).get("road", {}).get("curb_height_m", 0.0))


def side_of_path(xs, ys, positions):
    """+1 left of the driving direction at the nearest sensor position, −1 right."""
    best = np.full(xs.shape, np.inf)
    side = np.zeros(xs.shape, np.int64)
    for k in range(len(positions)):
        a = positions[max(0, k - 1)]
        b = positions[min(len(positions) - 1, k + 1)]
        d = b - a
        if np.hypot(*d) < 1e-6:
            continue
        p = positions[k]
        d2 = (xs - p[0]) ** 2 + (ys - p[1]) ** 2
        cross = d[0] * (ys - p[1]) - d[1] * (xs - p[0])
        closer = d2 < best
        best = np.where(closer, d2, best)
        side = np.where(closer, np.where(cross > 0, 1, -1), side)
    return side


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--build", default=os.path.join(ROOT, "build"))
    ap.add_argument("--scenes", default="urban,slope25,hills")
    ap.add_argument("--scans", type=int, default=30, help="scans per simulated drive")
    ap.add_argument("--sequence", action="append", default=[],
                    help="NAME=DIR: a drive already written for scene NAME")
    ap.add_argument("--radius-occ", type=float, default=30.0)
    ap.add_argument("--radius-slope", type=float, default=20.0)
    ap.add_argument("--min-agreement", type=float, default=0.98)
    ap.add_argument("--max-slope-rmse", type=float, default=2.0)
    ap.add_argument("--min-curb-recall", type=float, default=0.6)
    ap.add_argument("--min-curb-pixels", type=int, default=20)
    ap.add_argument("--min-confidence", type=float, default=1e-4,
                    help="dem.tif's min_confidence for the slope and curb figures (default the "
                         "server's tiles.min_confidence); the occupancy uses the server's default")
    ap.add_argument("--set", action="append", default=[],
                    help="KEY=VALUE for the server (e.g. traversability.radius_m=1.0)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--check", action="store_true", help="exit 1 when a target is missed")
    args = ap.parse_args()
    given = dict(s.split("=", 1) for s in args.sequence)
    config = {}
    text = re.sub(r"//[^\n]*", "", open(os.path.join(ROOT, "config", "default.json")).read())
    defaults = json.loads(text)
    config["occupancy"] = (defaults["occupancy"]["min_height_above_ground_m"],
                           defaults["occupancy"]["max_height_above_ground_m"])
    config["traversability"] = defaults["traversability"]
    for o in args.set:
        key, _, value = o.partition("=")
        section, _, name = key.partition(".")
        if section == "traversability":
            config["traversability"][name] = float(value)
        if section == "occupancy":
            lo_hi = list(config["occupancy"])
            lo_hi["max" in name] = float(value)
            config["occupancy"] = tuple(lo_hi)

    results, misses = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for name in [s for s in args.scenes.split(",") if s]:
            sequence = given.get(name)
            if not sequence:
                sequence = os.path.join(tmp, name)
                r = subprocess.run([os.path.join(args.build, "bin", "terragrid-sim"), "--scene",
                                    name, "--sensor", "hdl64e", "--scans", str(args.scans),
                                    "--out", sequence, "--quiet"],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                if r.returncode != 0:
                    fail("terragrid-sim failed for %s: %s" % (name, r.stderr))
            res = check_scene(args, name, sequence, config)
            results.append(res)
            o, s = res["occupancy"], res["slope"]
            if o["agreement"] < args.min_agreement:
                misses.append("%s occupancy agreement %.4f < %.2f" %
                              (name, o["agreement"], args.min_agreement))
            if name in SLOPE_SCENES and not s["rmse_deg"] <= args.max_slope_rmse:
                misses.append("%s slope RMSE %.2f deg > %.1f" %
                              (name, s["rmse_deg"], args.max_slope_rmse))
            if res["curb_height_m"] > 0 and len(res["curbs"]) < 2:
                misses.append("%s: %d curbs observed, expected both sides" %
                              (name, len(res["curbs"])))
            for c in res["curbs"]:
                if c["recall"] < args.min_curb_recall:
                    misses.append("%s %s curb recall %.3f < %.2f" %
                                  (name, c["curb"], c["recall"], args.min_curb_recall))
    if args.json:
        print(json.dumps({"results": results, "misses": misses}, indent=2))
    else:
        print("%-8s %5s | %9s %8s %8s %8s %7s | %7s %9s %8s | %s" %
              ("scene", "scans", "obs cells", "agree", "unknown", "true occ", "occ hit",
               "pixels", "slope RMSE", "bias", "curbs (recall)"))
        for r in results:
            o, s = r["occupancy"], r["slope"]
            curbs = ", ".join("%s %.3f (%d px)" % (c["curb"], c["recall"], c["pixels"])
                              for c in r["curbs"]) or "-"
            print("%-8s %5d | %9d %8.4f %8.4f %8d %7.3f | %7d %9.2f° %7.2f° | %s" %
                  (r["scene"], r["scans"], o["observed_cells"], o["agreement"],
                   o["served_unknown"], o["true_occupied"], o["served_occupied_of_true_occupied"],
                   s["pixels"], s["rmse_deg"], s["bias_deg"], curbs))
        for m in misses:
            print("MISSED: " + m)
    if args.check and misses:
        sys.exit(1)


if __name__ == "__main__":
    main()
