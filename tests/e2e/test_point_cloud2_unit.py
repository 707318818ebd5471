#!/usr/bin/python3
"""PointCloud2 decoding and pose arithmetic of the two bag clients without a server:
scripts/bag_replay.py (cloud_to_xyzi, quaternion_matrix, compose) and scripts/mcap_replay.mjs
(cloudToXyzi, quaternionMatrix, compose) on the same inputs give the same bytes and bits, for
every layout (offsets, padding, rows, byte order, FLOAT64, no intensity, integer intensity) and
refuse the same broken clouds.

  /usr/bin/python3 tests/e2e/test_point_cloud2_unit.py
"""

import json
import math
import os
import shutil
import subprocess
import sys
import unittest

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "scripts"))
import bag_replay as br  # noqa: E402

NODE = shutil.which("node")
HAVE_MODULES = os.path.isdir(os.path.join(REPO, "scripts", "node_modules", "@mcap", "core"))

F32, F64, U16, I8 = 7, 8, 4, 1


def make_cloud(points, layout, big_endian):
    """(fields, width, height, point_step, row_step, data) holding `points` (N×4 float32)."""
    o = ">" if big_endian else "<"
    n = len(points)
    if layout == "packed":
        fields = [("x", 0, F32, 1), ("y", 4, F32, 1), ("z", 8, F32, 1), ("intensity", 12, F32, 1)]
        rec = points.astype(o + "f4")
        return fields, n, 1, 16, 16 * n, rec.tobytes()
    if layout == "shuffled":  # z first, x last, a uint16 intensity, padding between
        fields = [("z", 0, F32, 1), ("intensity", 6, U16, 1), ("y", 8, F32, 1),
                  ("x", 16, F32, 1), ("t", 20, F32, 1)]
        dt = np.dtype({"names": ["z", "intensity", "y", "x"], "formats": [o + "f4", o + "u2",
                       o + "f4", o + "f4"], "offsets": [0, 6, 8, 16], "itemsize": 24})
        rec = np.zeros(n, dtype=dt)
        rec["x"], rec["y"], rec["z"] = points[:, 0], points[:, 1], points[:, 2]
        rec["intensity"] = np.round(np.nan_to_num(points[:, 3]) * 100).astype(np.uint16)
        return fields, n, 1, 24, 24 * n, rec.tobytes()
    if layout == "rows64":  # FLOAT64 xyz, no intensity, 3 rows padded by 5 bytes
        assert n % 3 == 0
        fields = [("x", 0, F64, 1), ("y", 8, F64, 1), ("z", 16, F64, 1), ("ring", 24, I8, 1)]
        dt = np.dtype({"names": ["x", "y", "z"], "formats": [o + "f8"] * 3,
                       "offsets": [0, 8, 16], "itemsize": 25})
        rec = np.zeros(n, dtype=dt)
        rec["x"], rec["y"], rec["z"] = points[:, 0], points[:, 1], points[:, 2]
        width = n // 3
        row_step = 25 * width + 5
        data = bytearray(row_step * 3)
        raw = rec.tobytes()
        for r in range(3):
            data[r * row_step: r * row_step + 25 * width] = raw[r * 25 * width:(r + 1) * 25 * width]
        return fields, width, 3, 25, row_step, bytes(data)
    raise ValueError(layout)


def js(request):
    """Runs mcap_replay.mjs's functions on `request` in node; its JSON answer."""
    script = """
import fs from "node:fs";
import { cloudToXyzi, quaternionMatrix, compose } from "%s";
const req = JSON.parse(fs.readFileSync(0, "utf8"));
const out = [];
for (const c of req.clouds) {
  const msg = { fields: c.fields.map(([name, offset, datatype, count]) => ({ name, offset, datatype, count })),
                width: c.width, height: c.height, point_step: c.point_step, row_step: c.row_step,
                is_bigendian: c.big_endian, data: Buffer.from(c.data, "hex") };
  try {
    const xyzi = cloudToXyzi(msg, "cloud");
    out.push({ ok: Buffer.from(xyzi.buffer).toString("hex") });
  } catch (e) { out.push({ error: e.message }); }
}
const poses = req.poses.map(([p, q]) => quaternionMatrix(p, q));
const chain = poses.reduce((a, b) => compose(a, b));
// Doubles as their IEEE bit patterns (hex), so nothing is lost in printing.
const bits = (v) => { const b = Buffer.alloc(8); b.writeDoubleBE(v); return b.toString("hex"); };
process.stdout.write(JSON.stringify({ clouds: out, poses: poses.map((m) => m.flat().map(bits)),
                                      chain: chain.flat().map(bits) }));
""" % os.path.join(REPO, "scripts", "mcap_replay.mjs")
    r = subprocess.run([NODE, "--input-type=module", "-e", script], input=json.dumps(request),
                       capture_output=True, text=True, timeout=60)
    if r.returncode != 0:
        raise AssertionError(r.stderr)
    return json.loads(r.stdout)


def bits(v):
    return np.array([v], dtype=">f8").tobytes().hex()


class PointCloud2Decoding(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rng = np.random.default_rng(7)
        cls.points = (rng.normal(size=(30, 4)) * [20, 20, 2, 0.3]).astype(np.float32)
        cls.points[4, :3] = np.nan  # a NaN point, kept in place
        cls.points[9, 0] = np.inf

    def python(self, cloud):
        fields, width, height, step, row, data, big = cloud
        return br.cloud_to_xyzi(fields, width, height, step, row, big, data, "cloud")

    def clouds(self):
        out = []
        for layout in ("packed", "shuffled", "rows64"):
            for big in (False, True):
                fields, w, h, step, row, data = make_cloud(self.points, layout, big)
                out.append((layout, big, (fields, w, h, step, row, data, big)))
        return out

    def test_every_layout_gives_the_points_in_order(self):
        for layout, big, c in self.clouds():
            xyzi = self.python(c)
            self.assertEqual(xyzi.shape, (30, 4))
            np.testing.assert_array_equal(xyzi[:, :3], self.points[:, :3], "%s %s" % (layout, big))
            if layout == "packed":
                np.testing.assert_array_equal(xyzi[:, 3], self.points[:, 3])
            elif layout == "rows64":
                self.assertTrue((xyzi[:, 3] == 0).all())  # no intensity field: 0

    def test_broken_clouds_are_refused(self):
        fields, w, h, step, row, data = make_cloud(self.points, "packed", False)
        broken = [
            ([f for f in fields if f[0] != "y"], w, h, step, row, data, "no 'y' field"),
            ([("x", 0, U16, 1)] + fields[1:], w, h, step, row, data, "datatype 4"),
            (fields, w, h, step, row - 1, data, "row_step"),
            (fields, w, h, step, row, data[:-1], "data bytes"),
            ([("x", 14, F32, 1)] + fields[1:], w, h, step, row, data, "does not fit"),
            (fields, w, h, 0, row, data, "point_step"),
        ]
        for f, w2, h2, s2, r2, d2, message in broken:
            with self.assertRaises(br.BagError) as e:
                br.cloud_to_xyzi(f, w2, h2, s2, r2, False, d2, "cloud")
            self.assertIn(message, str(e.exception))

    @unittest.skipUnless(NODE and HAVE_MODULES, "node or scripts/node_modules missing")
    def test_the_javascript_client_decodes_and_computes_the_same_bits(self):
        clouds = [c for _, _, c in self.clouds()]
        fields, w, h, step, row, data = make_cloud(self.points, "packed", False)
        clouds.append(([f for f in fields if f[0] != "y"], w, h, step, row, data, False))
        poses = [((12.5, -3.25, 1.9), (0.01, -0.02, 0.3, 0.95)),
                 ((0.27, 0.0, 1.73), (0.0, math.sin(-0.01), 0.0, math.cos(-0.01))),
                 ((1e5 / 3, 2.0 / 7, -1e-3), (0.5, 0.5, -0.5, 0.5))]
        req = {"clouds": [{"fields": c[0], "width": c[1], "height": c[2], "point_step": c[3],
                           "row_step": c[4], "data": c[5].hex(), "big_endian": c[6]}
                          for c in clouds],
               "poses": [[list(p), list(q)] for p, q in poses]}
        answer = js(req)
        for c, got in zip(clouds[:-1], answer["clouds"][:-1]):
            self.assertIn("ok", got, got)
            self.assertEqual(got["ok"], self.python(c).astype("<f4").tobytes().hex())
        self.assertIn("no 'y' field", answer["clouds"][-1]["error"])
        matrices = [br.quaternion_matrix(p, q) for p, q in poses]
        for m, got in zip(matrices, answer["poses"]):
            self.assertEqual([bits(v) for row in m for v in row], got)
        chain = matrices[0]
        for m in matrices[1:]:
            chain = br.compose(chain, m)
        self.assertEqual([bits(v) for row in chain for v in row], answer["chain"])


if __name__ == "__main__":
    result = unittest.main(exit=False, verbosity=2).result
    sys.exit(0 if result.wasSuccessful() else 1)
