#!/usr/bin/python3
"""A geo-anchored map (map.geo) against real terragrid-servers on free loopback ports, fed the
simulated drive (or KITTI): the Web-Mercator TileJSON's WGS84 bounds and centre, tiles decoded with
PIL and compared with /terrain/height (+ the anchor's altitude) at the map position of each
pixel, 404 off the map and 400 for bad z/x/y; gdalinfo on dem.tif reporting the CRS and the WGS84
corners; the same for an EPSG (UTM) anchor; without an anchor the Web-Mercator routes are 404.

The expected WGS84 positions come from closed formulas, not from PROJ: a local ellipsoidal
approximation around the origin (error ~ d²·tan(lat)/2R, below 2 mm here), and for UTM the
equator at the central meridian.

  /usr/bin/python3 tests/server/test_geo_server.py --server build/bin/terragrid-server \\
      --sequence ../shared/data/semantickitti/sequences/00 --fallback-sequence build/test_drive/urban

Exit 0 all passed, 1 a failure, 77 skipped (no sequence at all).
"""

import io
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import unittest

import numpy as np
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from live_server import LiveServer, TestOptions, run_tests, sequence_scans  # noqa: E402

OPTS = TestOptions()
A, F = 6378137.0, 1 / 298.257223563
E2 = F * (2 - F)
WORLD = 2 * math.pi * A
LAT, LON, ALT, HEADING = 48.137, 11.575, 520.0, 60.0
SCANS = 5


def radii(lat):
    w = math.sqrt(1 - E2 * math.sin(math.radians(lat)) ** 2)
    return A * (1 - E2) / w ** 3, A / w  # meridian, prime vertical


def map_to_lonlat(x, y):
    h = math.radians(HEADING)
    east, north = x * math.sin(h) - y * math.cos(h), x * math.cos(h) + y * math.sin(h)
    m, n = radii(LAT)
    return LON + math.degrees(east / (n * math.cos(math.radians(LAT)))), LAT + math.degrees(north / m)


def lonlat_to_map(lon, lat):
    m, n = radii(LAT)
    east = math.radians(lon - LON) * n * math.cos(math.radians(LAT))
    north = math.radians(lat - LAT) * m
    h = math.radians(HEADING)
    return east * math.sin(h) + north * math.cos(h), -east * math.cos(h) + north * math.sin(h)


def tile_of(lon, lat, z):
    n = 2 ** z
    wx = math.radians(lon) * A
    wy = A * math.log(math.tan(math.pi / 4 + math.radians(lat) / 2))
    return int((wx + WORLD / 2) / WORLD * n), int((WORLD / 2 - wy) / WORLD * n)


def pixel_lonlat(z, x, y, i, j):
    span = WORLD / 2 ** z
    wx = -WORLD / 2 + (x + (i + 0.5) / 256) * span
    wy = WORLD / 2 - (y + (j + 0.5) / 256) * span
    return math.degrees(wx / A), math.degrees(2 * math.atan(math.exp(wy / A)) - math.pi / 2)


def decode(rgba, encoding):
    rgb = rgba[..., 0].astype(np.float64) * 65536 + rgba[..., 1] * 256.0 + rgba[..., 2]
    return rgb / 256.0 - 32768.0 if encoding == "terrarium" else -10000.0 + rgb * 0.1


def gdalinfo(path):
    out = subprocess.run(["gdalinfo", "-json", path], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def dem_value(path, col, row):
    # Band 1 is the height; bands 2-5 are the terrain analysis (slope, roughness, step,
    # traversability).
    out = subprocess.run(["gdallocationinfo", "-valonly", "-b", "1", path, str(col), str(row)],
                         capture_output=True, text=True, timeout=60)
    return float(out.stdout.strip())


class OriginAnchorTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.server = LiveServer(OPTS.server, "--set", "map.geo.mode=origin",
                                "--set", "map.geo.origin.lat_deg=%r" % LAT,
                                "--set", "map.geo.origin.lon_deg=%r" % LON,
                                "--set", "map.geo.origin.alt_m=%r" % ALT,
                                "--set", "map.geo.origin.heading_deg=%r" % HEADING).__enter__()
        cls.server.post_scans(OPTS.sequence, SCANS)
        cls.tj = json.loads(cls.server.get("/api/v1/terrain/mercator/tiles.json")[0])

    @classmethod
    def tearDownClass(cls):
        cls.server.__exit__(None, None, None)

    def test_tilejson_is_what_maplibre_reads(self):
        tj = self.tj
        self.assertEqual(tj["tilejson"], "3.0.0")
        self.assertEqual(tj["scheme"], "xyz")
        self.assertEqual(tj["encoding"], "terrarium")
        self.assertIn("/api/v1/terrain/mercator/{z}/{x}/{y}.png", tj["tiles"][0])
        self.assertEqual(tj["maxzoom"], 19)  # 0.33 m cells at 48°: 0.199 m pixels at z 19
        self.assertLess(tj["minzoom"], tj["maxzoom"])
        self.assertEqual(tj["height_offset_m"], ALT)
        w, s, e, n = tj["extent_m"]
        corners = [map_to_lonlat(x, y) for x in (w, e) for y in (s, n)]
        expect = [min(c[0] for c in corners), min(c[1] for c in corners),
                  max(c[0] for c in corners), max(c[1] for c in corners)]
        for got, want in zip(tj["bounds"], expect):
            self.assertAlmostEqual(got, want, delta=2e-8)  # 2 mm
        lon, lat = map_to_lonlat((w + e) / 2, (s + n) / 2)
        self.assertAlmostEqual(tj["center"][0], lon, delta=2e-8)
        self.assertAlmostEqual(tj["center"][1], lat, delta=2e-8)
        self.assertTrue(tj["minzoom"] <= tj["center"][2] <= tj["maxzoom"])
        metric = json.loads(self.server.get("/api/v1/terrain/tiles.json")[0])
        self.assertNotIn("bounds", metric, "the map-frame TileJSON has no WGS84 bounds")
        self.assertTrue(metric["webmercator_tilejson"].endswith("/api/v1/terrain/mercator/tiles.json"))
        mapbox = json.loads(self.server.get("/api/v1/terrain/mercator/tiles.json?encoding=mapbox")[0])
        self.assertIn("encoding=mapbox", mapbox["tiles"][0])

    def check_tile(self, encoding):
        z = self.tj["maxzoom"]
        lon, lat = map_to_lonlat(*self.tj["center_m"])  # the window's centre: the vehicle
        x, y = tile_of(lon, lat, z)
        data, headers = self.server.get(
            "/api/v1/terrain/mercator/%d/%d/%d.png?encoding=%s" % (z, x, y, encoding))
        img = Image.open(io.BytesIO(data))
        self.assertEqual(img.mode, "RGBA")
        self.assertEqual(img.size, (256, 256))
        rgba = np.array(img)
        values = decode(rgba, encoding)
        tolerance = 1 / 256 if encoding == "terrarium" else 0.05
        known = agree = unknown = 0
        for j in range(2, 256, 9):
            for i in range(3, 256, 9):
                mx, my = lonlat_to_map(*pixel_lonlat(z, x, y, i, j))
                h = self.server.height_at(mx, my)
                if rgba[j, i, 3] == 0:
                    unknown += 1
                    # An unknown pixel: nothing known there (or a cell edge within the 2 mm the
                    # formulas allow; counted with the disagreements below).
                    agree += 0 if h["known"] else 1
                    continue
                known += 1
                if h["known"] and abs(values[j, i] - (h["height"] + ALT)) <= tolerance + 1e-6:
                    agree += 1
        self.assertGreater(known, 100, "pixels with terrain")
        self.assertGreaterEqual(agree, 0.98 * (known + unknown), "pixels = /terrain/height + alt")
        return known, unknown

    def test_terrarium_tile_heights(self):
        self.check_tile("terrarium")

    def test_mapbox_tile_heights(self):
        self.check_tile("mapbox")

    def test_off_map_and_bad_tiles(self):
        z = self.tj["maxzoom"]
        x, y = tile_of(self.tj["center"][0], self.tj["center"][1], z)
        code, body = self.server.error("/api/v1/terrain/mercator/%d/%d/%d.png" % (z, x + 40, y))
        self.assertEqual((code, body["error"]["code"]), (404, "outside_map"))
        code, _ = self.server.error("/api/v1/terrain/mercator/%d/%d/%d.png" % (z, x, y + 40))
        self.assertEqual(code, 404)
        for path in ("/api/v1/terrain/mercator/3/8/0.png", "/api/v1/terrain/mercator/3/0/8.png",
                     "/api/v1/terrain/mercator/40/0/0.png",
                     "/api/v1/terrain/mercator/5/-1/0.png",
                     "/api/v1/terrain/mercator/%d/%d/%d.png?encoding=gray16" % (z, x, y),
                     "/api/v1/terrain/mercator/%d/%d/%d.png?layer=slopes" % (z, x, y),
                     "/api/v1/terrain/mercator/%d/%d/%d.png?min_confidence=2" % (z, x, y),
                     "/api/v1/terrain/mercator/tiles.json?encoding=gray16"):
            code, body = self.server.error(path)
            self.assertEqual(code, 400, path)
            self.assertEqual(body["error"]["code"], "bad_query", path)
        # The server goes on answering.
        self.assertEqual(self.server.get("/api/v1/healthz")[0], b'{"status":"ok"}')

    @unittest.skipUnless(shutil.which("gdalinfo"), "gdalinfo not installed")
    def test_gdalinfo_crs_and_wgs84_corners(self):
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "dem.tif")
            with open(path, "wb") as f:
                f.write(self.server.get("/api/v1/terrain/dem.tif?min=-30,-20&max=30,25")[0])
            info = gdalinfo(path)
            wkt = info["coordinateSystem"]["wkt"]
            self.assertIn("Transverse Mercator", wkt)
            self.assertIn("terragrid map frame", wkt)
            self.assertIn('"Latitude of natural origin",%r' % LAT, wkt)
            self.assertIn('"Longitude of natural origin",%r' % LON, wkt)
            # The pixel grid of the box (edges at multiples of 0.33 m), its map corners → WGS84.
            pixel = 0.33
            west, east = math.floor(-30 / pixel) * pixel, math.ceil(30 / pixel) * pixel
            south, north = math.floor(-20 / pixel) * pixel, math.ceil(25 / pixel) * pixel
            self.assertEqual(info["size"], [round((east - west) / pixel),
                                            round((north - south) / pixel)])
            ring = info["wgs84Extent"]["coordinates"][0]
            # GDAL's order: upper left, lower left, lower right, upper right.
            expect = [map_to_lonlat(west, north), map_to_lonlat(west, south),
                      map_to_lonlat(east, south), map_to_lonlat(east, north)]
            for got, want in zip(ring[:4], expect):
                self.assertAlmostEqual(got[0], want[0], delta=1e-7)  # gdalinfo: 7 decimals
                self.assertAlmostEqual(got[1], want[1], delta=1e-7)  # gdalinfo: 7 decimals
            # Heights in the anchor's datum: the cell under a known pixel's centre + alt.
            checked = 0
            for col, row in ((90, 70), (100, 60), (80, 80), (95, 75), (110, 65), (70, 72)):
                v = dem_value(path, col, row)
                h = self.server.height_at(west + (col + 0.5) * pixel, north - (row + 0.5) * pixel)
                if not h["known"]:
                    self.assertEqual(v, -9999)
                    continue
                self.assertAlmostEqual(v, h["height"] + ALT, delta=1e-3)
                checked += 1
            self.assertGreater(checked, 2)


class EpsgAnchorTest(unittest.TestCase):
    # UTM 32N with the offset at the equator on the central meridian (9°E, 0°): the map origin.
    UP = 35.0

    @classmethod
    def setUpClass(cls):
        cls.server = LiveServer(OPTS.server, "--set", "map.geo.mode=epsg",
                                "--set", "map.geo.epsg=32632",
                                "--set", "map.geo.offset.easting_m=500000",
                                "--set", "map.geo.offset.northing_m=0",
                                "--set", "map.geo.offset.up_m=%r" % cls.UP).__enter__()
        cls.server.post_scans(OPTS.sequence, 2)

    @classmethod
    def tearDownClass(cls):
        cls.server.__exit__(None, None, None)

    def test_tilejson_names_the_crs(self):
        tj = json.loads(self.server.get("/api/v1/terrain/mercator/tiles.json")[0])
        self.assertEqual(tj["map_crs"]["definition"], "EPSG:32632")
        self.assertIn("UTM zone 32N", tj["map_crs"]["name"])
        self.assertEqual(tj["height_offset_m"], self.UP)
        self.assertAlmostEqual((tj["bounds"][0] + tj["bounds"][2]) / 2, 9.0, delta=0.01)
        self.assertAlmostEqual((tj["bounds"][1] + tj["bounds"][3]) / 2, 0.0, delta=0.01)

    @unittest.skipUnless(shutil.which("gdalinfo"), "gdalinfo not installed")
    def test_gdalinfo_epsg_and_corners(self):
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "dem.tif")
            with open(path, "wb") as f:
                f.write(self.server.get("/api/v1/terrain/dem.tif?min=-33,-33&max=33,33")[0])
            info = gdalinfo(path)
            self.assertIn('ID["EPSG",32632]', info["coordinateSystem"]["wkt"])
            self.assertIn("UTM zone 32N", info["coordinateSystem"]["wkt"])
            # Easting/northing = map + offset, exactly.
            self.assertAlmostEqual(info["cornerCoordinates"]["upperLeft"][0], 500000 - 33, delta=1e-6)
            self.assertAlmostEqual(info["cornerCoordinates"]["upperLeft"][1], 33, delta=1e-6)
            # WGS84 (gdalinfo prints 7 decimals): on the equator 1 m east is 1/(k0·a) rad, 1 m
            # north 1/(k0·a·(1−e²)) rad.
            k0 = 0.9996
            ul = info["wgs84Extent"]["coordinates"][0][0]
            self.assertAlmostEqual(ul[0], 9.0 - math.degrees(33 / (k0 * A)), delta=1e-7)
            self.assertAlmostEqual(ul[1], math.degrees(33 / (k0 * A * (1 - E2))), delta=1e-7)


class StoredMapTest(unittest.TestCase):
    """With store.enabled the Web-Mercator tiles cover the whole map: after the vehicle has
    jumped 400 m away, the tile of where it was comes from the store, and the TileJSON bounds
    span both places."""

    def post_scan(self, server, sequence, i, shift_x=0.0):
        pose, body = sequence_scans(sequence, i + 1, (shift_x, 0.0))[i]
        status, _, data = server.post_scan(pose, body)
        self.assertEqual(status, 200, data)

    def tile(self, server, z, x, y):
        rgba = np.array(Image.open(io.BytesIO(
            server.get("/api/v1/terrain/mercator/%d/%d/%d.png" % (z, x, y))[0])))
        return decode(rgba, "terrarium"), rgba[..., 3] == 255

    def test_tiles_from_the_store(self):
        with tempfile.TemporaryDirectory() as tmp, LiveServer(
                OPTS.server, "--set", "store.enabled=true",
                "--set", "store.path=%s" % os.path.join(tmp, "map.sqlite"),
                "--set", "map.geo.mode=origin", "--set", "map.geo.origin.lat_deg=%r" % LAT,
                "--set", "map.geo.origin.lon_deg=%r" % LON) as server:
            for i in range(3):
                self.post_scan(server, OPTS.sequence, i)
            server.wait_for_scans(3)
            tj = json.loads(server.get("/api/v1/terrain/mercator/tiles.json")[0])
            z = tj["maxzoom"]
            x, y = tile_of(tj["center"][0], tj["center"][1], z)
            before, known_before = self.tile(server, z, x, y)
            self.post_scan(server, OPTS.sequence, 3, shift_x=400.0)
            server.wait_for_scans(4)
            status, _, data = server.request("/api/v1/map/checkpoint", b"", method="POST")
            self.assertEqual(status, 200, data)
            tj2 = json.loads(server.get("/api/v1/terrain/mercator/tiles.json")[0])
            _, n = radii(LAT)
            span = math.radians(tj2["bounds"][2] - tj2["bounds"][0]) * n * math.cos(math.radians(LAT))
            self.assertGreater(span, 400.0, "the bounds span the old and the new place")
            after, known_after = self.tile(server, z, x, y)
            both = known_before & known_after
            self.assertGreater(both.sum(), 0.8 * known_before.sum(), "the old place is still known")
            close = np.abs(after[both] - before[both]) <= 0.05
            self.assertGreater(close.mean(), 0.9, "the same heights, from the store")


class NoAnchorTest(unittest.TestCase):
    def test_mercator_routes_need_an_anchor(self):
        with LiveServer(OPTS.server) as server:
            for path in ("/api/v1/terrain/mercator/tiles.json", "/api/v1/terrain/mercator/3/1/1.png"):
                code, body = server.error(path)
                self.assertEqual((code, body["error"]["code"]), (404, "not_anchored"), path)
            metric = json.loads(server.get("/api/v1/terrain/tiles.json")[0])
            self.assertNotIn("webmercator_tilejson", metric)

    def test_a_crs_proj_cannot_use_stops_the_start(self):
        out = subprocess.run([OPTS.server, "--port", "0", "--set", "map.geo.mode=epsg",
                              "--set", "map.geo.epsg=4326"], capture_output=True, text=True,
                             timeout=60)
        self.assertEqual(out.returncode, 2)
        self.assertIn("not a projected CRS", out.stderr)


if __name__ == "__main__":
    sys.exit(run_tests(OPTS))
