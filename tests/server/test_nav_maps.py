#!/usr/bin/python3
"""The navigation outputs of a real terragrid-server (issue 16), decoded by real readers:
occupancy.pgm with PIL (as map_server's image loader reads it) and its .yaml, the navigation tile
layers as gray16 PNGs (PIL), dem.tif bands with GDAL; the same pixels agree across the routes;
a scan without obstacles does not erase the occupied cells (the octree accumulates); with a store
the occupancy of the driven box comes back after a restart; bad queries are 400s that change
nothing. Runs on the simulated test drive (or the shared KITTI scans).

  test_nav_maps.py --server BIN --sequence DIR [--fallback-sequence DIR]
"""
import io
import json
import math
import os
import sys
import tempfile
import unittest

import numpy as np
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from live_server import LiveServer, TestOptions, run_tests, sequence_scans  # noqa: E402

ARGS = TestOptions()
SCANS = 8
CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                      "config", "hdl64e.json")
BOX = (-15.0, -15.0, 25.0, 15.0)  # map metres around the drive's start


def box_query(box=BOX):
    return "min=%g,%g&max=%g,%g" % box


def read_yaml(text):
    out = {}
    for line in text.decode().splitlines():
        key, _, value = line.partition(":")
        out[key.strip()] = value.strip()
    return out


def pgm_states(server, query):
    data, headers = server.get("/api/v1/map/occupancy.pgm?" + query)
    img = Image.open(io.BytesIO(data))
    return img, np.array(img), headers


class NavMaps(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.server = LiveServer(ARGS.server, "--config", CONFIG).__enter__()
        cls.server.post_scans(ARGS.sequence, SCANS)
        cls.server.wait_for_octree(SCANS)

    @classmethod
    def tearDownClass(cls):
        cls.server.__exit__(None, None, None)

    def test_pgm_and_yaml_are_the_map_server_format_for_the_box(self):
        img, states, headers = pgm_states(self.server, box_query())
        self.assertEqual(img.format, "PPM")  # PIL's reader of binary PGM (P5)
        self.assertEqual(img.mode, "L")
        self.assertEqual(headers["Content-Type"], "image/x-portable-graymap")
        self.assertTrue(set(np.unique(states)) <= {0, 205, 254}, np.unique(states))
        counts = {v: int((states == v).sum()) for v in (0, 205, 254)}
        self.assertGreater(counts[0], 20, counts)  # the drive passes parked cars and walls
        self.assertGreater(counts[254], 2000, counts)
        yaml, _ = self.server.get("/api/v1/map/occupancy.yaml?" + box_query())
        y = read_yaml(yaml)
        self.assertEqual(y["image"], "occupancy.pgm")
        self.assertEqual(y["mode"], "trinary")
        self.assertEqual(y["negate"], "0")
        self.assertEqual(float(y["occupied_thresh"]), 0.65)
        self.assertEqual(float(y["free_thresh"]), 0.196)
        res = float(y["resolution"])
        status = json.loads(self.server.get("/api/v1/status")[0])
        self.assertAlmostEqual(res, status["grid"]["resolution_m"], places=6)
        origin = [float(v) for v in y["origin"].strip("[]").split(",")]
        # Whole cells of the map frame's grid: the box's lower-left corner rounded down.
        self.assertAlmostEqual(origin[0], math.floor(BOX[0] / res) * res, places=6)
        self.assertAlmostEqual(origin[1], math.floor(BOX[1] / res) * res, places=6)
        self.assertEqual(origin[2], 0.0)
        self.assertEqual(img.size[0], math.ceil(BOX[2] / res) - math.floor(BOX[0] / res))
        self.assertEqual(img.size[1], math.ceil(BOX[3] / res) - math.floor(BOX[1] / res))
        # Without a box: the live window, one pixel per cell.
        whole, _, _ = pgm_states(self.server, "")
        self.assertEqual(whole.size, (status["grid"]["cells"], status["grid"]["cells"]))

    def test_tiles_height_answers_and_dem_bands_agree_with_the_pgm(self):
        status = json.loads(self.server.get("/api/v1/status")[0])
        res = status["grid"]["resolution_m"]
        tj = json.loads(self.server.get("/api/v1/terrain/tiles.json")[0])
        z = tj["maxzoom"]
        span = 256 * res
        # Tile (0, -1) at the native zoom covers x in [0, span), y in [0, span): its pixels lie on
        # the same lattice (multiples of res) as the PGM's.
        data, headers = self.server.get(
            "/api/v1/terrain/tiles/%d/0/-1.png?layer=occupancy&encoding=gray16" % z)
        tile = np.array(Image.open(io.BytesIO(data)))
        self.assertEqual(tile.shape, (256, 256))
        self.assertEqual(headers["X-Height-Scale"], "1")
        self.assertEqual(headers["X-Height-Offset"], "-1")
        box = (0.0, 0.0, span, span)
        _, states, _ = pgm_states(self.server, box_query(box))
        self.assertEqual(states.shape, (256, 256))
        as_pgm = np.choose(tile.astype(np.int64), [205, 254, 0])  # 0 unknown, 1 free, 2 occupied
        self.assertEqual(int((as_pgm != states).sum()), 0)
        self.assertGreater(int((tile == 2).sum()), 5)

        # Slope: the gray16 tile and band 2 of dem.tif for the same box, pixel for pixel.
        data, _ = self.server.get(
            "/api/v1/terrain/tiles/%d/0/-1.png?layer=slope&encoding=gray16" % z)
        stored = np.array(Image.open(io.BytesIO(data))).astype(np.float64)
        from osgeo import gdal
        dem, _ = self.server.get("/api/v1/terrain/dem.tif?" + box_query(box))
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "dem.tif")
            with open(path, "wb") as f:
                f.write(dem)
            ds = gdal.Open(path)
            self.assertEqual(ds.RasterCount, 5)
            self.assertEqual(ds.GetRasterBand(2).GetDescription(), "slope_deg")
            band = ds.GetRasterBand(2).ReadAsArray().astype(np.float64)
            ds = None
        known = stored > 0
        self.assertGreater(int(known.sum()), 2000)
        self.assertTrue(np.array_equal(known, band != -9999.0))
        decoded = stored * 0.01 - 0.01
        self.assertLess(float(np.max(np.abs(decoded[known] - band[known]))), 0.0051)

        # /terrain/height names the same state as the PGM for a few cells of each kind.
        seen = {0: 0, 254: 0}
        for j in range(0, 256, 3):
            for i in range(0, 256, 3):
                v = int(states[j, i])
                if v == 205 or seen[v] >= 4:
                    continue
                x, y = (i + 0.5) * res, span - (j + 0.5) * res
                h = json.loads(self.server.get("/api/v1/terrain/height?x=%r&y=%r" % (x, y))[0])
                self.assertEqual(h["occupancy"], "occupied" if v == 0 else "free", (x, y, h))
                seen[v] += 1
        self.assertEqual(seen, {0: 4, 254: 4})

    def test_color_tiles_of_every_navigation_layer_decode(self):
        tj = json.loads(self.server.get("/api/v1/terrain/tiles.json?layer=step&encoding=color")[0])
        self.assertEqual(tj["layer"], "step")
        self.assertEqual(tj["color_range"], [0.0, 0.2])  # traversability.max_step_m
        self.assertIn("layer=step", tj["tiles"][0])
        for layer in ("occupancy", "slope", "roughness", "step", "traversability"):
            data, headers = self.server.get(
                "/api/v1/terrain/tiles/%d/0/-1.png?layer=%s&encoding=color" % (tj["maxzoom"], layer))
            img = Image.open(io.BytesIO(data))
            self.assertEqual((img.mode, img.size), ("RGBA", (256, 256)), layer)
            alpha = np.array(img)[:, :, 3]
            self.assertGreater(int((alpha > 0).sum()), 1000, layer)
        data, headers = self.server.get("/api/v1/terrain/heightmap.png?layer=traversability&encoding=gray16")
        img = np.array(Image.open(io.BytesIO(data)))
        status = json.loads(self.server.get("/api/v1/status")[0])
        self.assertEqual(img.shape, (status["grid"]["cells"],) * 2)
        values = img[img > 0] * 1e-4 - 1e-4
        self.assertGreater(values.size, 2000)
        self.assertTrue(np.all((values >= -1e-9) & (values <= 1 + 1e-9)))
        self.assertGreater(float(np.median(values)), 0.7)  # a street is mostly traversable

    def test_bad_queries_are_400_and_change_nothing(self):
        before = json.loads(self.server.get("/api/v1/status")[0])["grid"]
        for route in ("map/occupancy.pgm", "map/occupancy.yaml"):
            for q in ("min=0,0", "max=1,1", "min=a,b&max=1,1", "min=5,0&max=1,1",
                      "min=0,0&max=nan,1", "min=0,0&max=5000,5000", "min_confidence=2",
                      "min=0,0&max=1,1&min_confidence=x"):
                code, _, body = self.server.request("/api/v1/%s?%s" % (route, q))
                self.assertEqual(code, 400, (route, q, body))
                self.assertIn(b"bad_query", body, (route, q))
        for q in ("layer=slopes", "layer=occupancy&encoding=jpeg", "layer=step&min=1"):
            code, _, _ = self.server.request("/api/v1/terrain/tiles/20/0/0.png?" + q)
            self.assertEqual(code, 400, q)
        self.assertEqual(json.loads(self.server.get("/api/v1/status")[0])["grid"], before)
        self.assertEqual(json.loads(self.server.get("/api/v1/healthz")[0])["status"], "ok")


class Accumulation(unittest.TestCase):
    def test_a_scan_without_obstacles_does_not_erase_them(self):
        # The complaint: the last scan's obstacle counts forget an occluded car. The
        # occupancy comes from the octree: after a scan of the last pose's ground points alone
        # (GT labels), the occupied cells stay.
        with LiveServer(ARGS.server, "--config", CONFIG) as s:
            s.post_scans(ARGS.sequence, SCANS)
            s.wait_for_octree(SCANS)
            _, before, _ = pgm_states(s, box_query())
            seq = ARGS.sequence
            pose, _ = sequence_scans(seq, SCANS)[SCANS - 1]
            pts = np.fromfile(os.path.join(seq, "velodyne", "%06d.bin" % (SCANS - 1)), "<f4")
            pts = pts.reshape(-1, 4)
            label_file = os.path.join(seq, "labels", "%06d.label" % (SCANS - 1))
            labels = np.fromfile(label_file, "<u4") & 0xFFFF
            ground = pts[np.isin(labels, (40, 44, 48, 49, 60, 72))]
            status, _, data = s.post_scan(pose, ground.astype("<f4").tobytes())
            self.assertEqual(status, 200, data)
            s.wait_for_octree(SCANS + 1)
            _, after, _ = pgm_states(s, box_query())
            occupied = before == 0
            self.assertGreater(int(occupied.sum()), 20)
            kept = float((after[occupied] == 0).mean())
            self.assertGreater(kept, 0.95, kept)


class WholeMap(unittest.TestCase):
    def test_the_stored_map_answers_after_a_restart(self):
        with tempfile.TemporaryDirectory() as tmp:
            store = ["--set", "store.enabled=true", "--set",
                     "store.path=" + os.path.join(tmp, "map.sqlite")]
            with LiveServer(ARGS.server, "--config", CONFIG, *store) as s:
                s.post_scans(ARGS.sequence, SCANS)
                s.wait_for_octree(SCANS)
                _, before, _ = pgm_states(s, box_query())
                status, _, _ = s.stop()
                self.assertEqual(status, 0)
            with LiveServer(ARGS.server, "--config", CONFIG, *store) as s:
                # No scan in this process: terrain and obstacles come from the store.
                _, after, _ = pgm_states(s, box_query())
        self.assertGreater(int((before == 0).sum()), 20)
        same = float((after == before).mean())
        occupied_back = float((after[before == 0] == 0).mean())
        self.assertGreater(same, 0.98, same)
        self.assertGreater(occupied_back, 0.95, occupied_back)


def labels_missing(options):
    if not os.path.exists(os.path.join(options.sequence, "labels")):
        return "skipped: no scans with labels (neither the KITTI sequence nor the test drive)"
    return None


if __name__ == "__main__":
    sys.exit(run_tests(ARGS, require=labels_missing))
