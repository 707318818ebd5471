#!/usr/bin/python3
"""The terrain as GIS tools read it, against a real terragrid-server on a free loopback port:
PIL reads a gray16 tile and the gray16 heightmap as one 16-bit gray band whose decoded heights
equal /terrain/height, 0 unknown; gdalinfo (where installed) sees one UInt16 band with NoData 0,
the scale and offset, and places the heightmap by its world file (.pgw).

  /usr/bin/python3 tests/server/test_gis_readers.py --server build/bin/terragrid-server \\
      --sequence ../shared/data/semantickitti/sequences/00 --fallback-sequence build/test_drive/urban

Exit 0 all passed, 1 a failure, 77 skipped (no sequence at all).
"""

import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import unittest

import numpy as np
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from live_server import LiveServer, TestOptions, run_tests  # noqa: E402

OPTS = TestOptions()


def png_header(data):
    # IHDR: bit depth at byte 24, colour type at 25.
    return data[24], data[25]


class GisReadersTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.server = LiveServer(OPTS.server).__enter__()
        cls.status = cls.server.post_scans(OPTS.sequence, 5)
        cls.tiles = json.loads(cls.server.get("/api/v1/terrain/tiles.json?encoding=gray16")[0])

    @classmethod
    def tearDownClass(cls):
        cls.server.__exit__(None, None, None)

    def check_band(self, data, headers):
        self.assertEqual(png_header(data), (16, 0), "16-bit grayscale, colour type 0")
        img = Image.open(io.BytesIO(data))
        self.assertEqual(len(img.getbands()), 1)
        self.assertIn(img.mode, ("I;16", "I;16B", "I"))
        self.assertEqual(img.info.get("transparency"), 0, "0 is unknown (tRNS)")
        self.assertEqual(float(img.info["scale"]), float(headers["X-Height-Scale"]))
        self.assertEqual(float(img.info["offset"]), float(headers["X-Height-Offset"]))
        stored = np.array(img, dtype=np.int64)
        self.assertLessEqual(stored.max(), 65535)
        self.assertGreater(stored.max(), 255, "values beyond 8 bits: read as 16-bit")
        return stored

    def compare_with_terrain_height(self, stored, west, north, pixel):
        scale, offset = self.tiles["gray16"]["scale"], self.tiles["gray16"]["offset"]
        known = checked = 0
        rows, cols = stored.shape
        for j in range(3, rows, max(1, rows // 24)):
            for i in range(5, cols, max(1, cols // 24)):
                h = self.server.height_at(west + (i + 0.5) * pixel, north - (j + 0.5) * pixel)
                checked += 1
                self.assertEqual(stored[j, i] != 0, h["known"], "pixel %d,%d" % (i, j))
                if stored[j, i]:
                    self.assertAlmostEqual(stored[j, i] * scale + offset, h["height"],
                                           delta=scale / 2 + 1e-4)
                    known += 1
        self.assertGreater(known, 20, "too few known pixels among %d" % checked)

    def test_pil_reads_a_gray16_tile_as_one_16_bit_band_of_heights(self):
        pixel = self.tiles["metres_per_pixel"]
        z = self.tiles["maxzoom"]
        span = 256 * pixel
        vx, vy = self.status["vehicle"]["x"], self.status["vehicle"]["y"]
        tx, ty = int(np.floor(vx / span)), int(np.floor(-vy / span))
        data, headers = self.server.get("/api/v1/terrain/tiles/%d/%d/%d.png?encoding=gray16" %
                                        (z, tx, ty))
        stored = self.check_band(data, headers)
        self.assertEqual(stored.shape, (256, 256))
        self.compare_with_terrain_height(stored, tx * span, -ty * span, pixel)

    def test_pil_reads_the_gray16_heightmap_and_its_world_file_places_it(self):
        data, headers = self.server.get("/api/v1/terrain/heightmap.png?encoding=gray16")
        stored = self.check_band(data, headers)
        pgw = [float(v) for v in self.server.get("/api/v1/terrain/heightmap.pgw")[0].split()]
        pixel, west, north = pgw[0], pgw[4] - pgw[0] / 2, pgw[5] - pgw[3] / 2
        self.assertAlmostEqual(west, float(headers["X-Map-West"]), places=5)
        self.assertAlmostEqual(north, float(headers["X-Map-North"]), places=5)
        self.compare_with_terrain_height(stored, west, north, pixel)

    @unittest.skipUnless(shutil.which("gdalinfo"), "gdalinfo is not installed")
    def test_gdalinfo_sees_one_band_with_nodata_scale_offset_and_the_world_file(self):
        data, _ = self.server.get("/api/v1/terrain/heightmap.png?encoding=gray16")
        pgw, _ = self.server.get("/api/v1/terrain/heightmap.pgw")
        with tempfile.TemporaryDirectory() as tmp:
            with open(os.path.join(tmp, "heightmap.png"), "wb") as f:
                f.write(data)
            with open(os.path.join(tmp, "heightmap.pgw"), "wb") as f:
                f.write(pgw)
            out = subprocess.run(["gdalinfo", "-json", os.path.join(tmp, "heightmap.png")],
                                 capture_output=True, text=True, timeout=60)
        self.assertEqual(out.returncode, 0, out.stderr)
        info = json.loads(out.stdout)
        self.assertEqual(len(info["bands"]), 1)
        band = info["bands"][0]
        self.assertEqual(band["type"], "UInt16")
        self.assertEqual(band.get("noDataValue"), 0)
        meta = info["metadata"][""]
        self.assertEqual(float(meta["scale"]), self.tiles["gray16"]["scale"])
        self.assertEqual(float(meta["offset"]), self.tiles["gray16"]["offset"])
        w = [float(v) for v in pgw.split()]
        gt = info["geoTransform"]
        self.assertAlmostEqual(gt[0], w[4] - w[0] / 2, places=6)
        self.assertAlmostEqual(gt[1], w[0], places=9)
        self.assertAlmostEqual(gt[3], w[5] - w[3] / 2, places=6)
        self.assertAlmostEqual(gt[5], w[3], places=9)


if __name__ == "__main__":
    sys.exit(run_tests(OPTS))
