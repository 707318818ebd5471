#!/usr/bin/python3
"""Several vehicles on one server (POST /scans?vehicle=ID), against real terragrid-server
processes on 127.0.0.1 --port 0, with real HTTP and real PNG decoding:

- each vehicle's labels, interleaved with another's on one server, equal the labels of the same
  scans on a server of its own (byte for byte, and at another thread count); the default vehicle
  (no vehicle=) is today's server;
- bad vehicle IDs are 400 bad_vehicle and change nothing; unknown IDs on reads are 404;
- fleet.max_vehicles: one more is 503 too_many_vehicles with Retry-After, changes nothing;
- fair ingest: a vehicle posting as fast as it can on many connections gets 429
  vehicle_queue_full past fleet.vehicle_queue_scans, while another at 10 Hz is never refused and
  never waits behind more than one of the flooder's scans (X-Queue-Wait-Scans);
- /status lists every vehicle (id, position, scans, last seen, queued scans), /metrics per
  vehicle; poses are per vehicle;
- fleet.vehicle_idle_timeout_s frees an idle vehicle (its window goes to the store);
- the navigation layers (slope, roughness, step, traversability and occupancy tiles, the
  heightmap of a vehicle, /terrain/height, dem.tif bands 2-5, occupancy.pgm/.yaml) cover a place
  only the second vehicle saw, from its live window;
- with the SQLite store: a vehicle driving where another mapped (committed) labels as on a
  server of its own (it warm-starts from its own row only); tiles show both vehicles' terrain,
  live and, after a restart, stored;
  the restarted server (no scan) serves the second vehicle's place in every output: height and
  navigation tiles, heights, dem.tif, occupancy and the .bt box.

The scans: the simulator's test drive (or a KITTI sequence); the second vehicle drives the same
scans shifted by an offset.

  /usr/bin/python3 tests/server/test_fleet.py --server build/bin/terragrid-server \\
      --sequence build/test_drive/urban
"""

import io
import json
import os
import sqlite3
import sys
import tempfile
import threading
import time
import unittest
import urllib.request

import numpy as np
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from live_server import LiveServer, TestOptions, http_request, run_tests, sequence_scans  # noqa: E402

OPTS = TestOptions()
SCANS = 8          # scans per vehicle
OFFSET_B = 300.0   # the second vehicle's shift in x (m): beyond the first one's window


def request(url, method="GET", body=None, headers=None):
    """(status, headers, body) without raising on 4xx/5xx."""
    return http_request(url, body, headers, method)


def post_scan(server, pose, body, vehicle=None, extra=""):
    query = "pose=" + ",".join("%.17g" % v for v in pose.reshape(-1)) + extra
    if vehicle is not None:
        query += "&vehicle=" + urllib.request.quote(vehicle, safe="")
    return request(server.url + "/api/v1/scans?" + query, "POST", body,
                   {"Content-Type": "application/octet-stream",
                    "Accept": "application/octet-stream"})


def labels_of(server, scans, vehicle=None):
    out = []
    for pose, body in scans:
        status, _, data = post_scan(server, pose, body, vehicle)
        assert status == 200, (status, data[:200])
        out.append(data)
    return out


def status_of(server, scans=None):
    """/status; with `scans`, once that many scans are processed (the labels are answered before
    the counters and the path are updated)."""
    if scans is None:
        return json.loads(server.get("/api/v1/status")[0])
    return wait_for(lambda: (lambda st: st if st["scans_processed"] >= scans else None)(
        json.loads(server.get("/api/v1/status")[0])), 20.0) or status_of(server)


def wait_for(predicate, seconds=20.0):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    return predicate()


def dem_bands(tiff):
    """GDAL's reading of a GeoTIFF's bytes (in memory): its west edge and per band the mask of
    known pixels (finite, not the band's no-data value)."""
    from osgeo import gdal
    name = "/vsimem/fleet_dem_%d.tif" % threading.get_ident()
    gdal.FileFromMemBuffer(name, tiff)
    try:
        ds = gdal.Open(name)
        bands = []
        for b in range(1, ds.RasterCount + 1):
            values, nodata = ds.GetRasterBand(b).ReadAsArray(), ds.GetRasterBand(b).GetNoDataValue()
            known = np.isfinite(values)
            if nodata is not None:
                known &= values != nodata
            bands.append(known)
        west = ds.GetGeoTransform()[0]
        ds = None
    finally:
        gdal.Unlink(name)
    return west, bands


def check_navigation_at(test, s, point, source):
    """Every navigation output of server `s` knows the terrain around `point` (map metres); the
    height answer there comes from `source` (live or store). `test`: the TestCase."""
    meta = json.loads(s.get("/api/v1/terrain/tiles.json")[0])
    z = meta["maxzoom"]
    span = 256 * 0.33
    tx, ty = int(np.floor(point[0] / span)), int(np.floor(-point[1] / span))
    for layer in ("height", "occupancy", "slope", "roughness", "step", "traversability"):
        data, _ = s.get("/api/v1/terrain/tiles/%d/%d/%d.png?layer=%s&encoding=color"
                        % (z, tx, ty, layer) + ("&min=-10&max=10" if layer == "height" else ""))
        alpha = np.array(Image.open(io.BytesIO(data)).convert("RGBA"))[:, :, 3]
        test.assertGreater(int((alpha > 0).sum()), 1000, "%s tile (%s)" % (layer, source))
    h = json.loads(s.get("/api/v1/terrain/height?x=%r&y=%r" % point)[0])
    test.assertEqual(h["source"], source)
    for key in ("slope_deg", "roughness_m", "step_m", "traversability"):
        test.assertIsNotNone(h[key], (key, h))
    test.assertIn(h["occupancy"], ("free", "occupied"), h)
    box = "min=%r,%r&max=%r,%r" % (point[0] - 12, point[1] - 12, point[0] + 12, point[1] + 12)
    west, bands = dem_bands(s.get("/api/v1/terrain/dem.tif?" + box)[0])
    test.assertEqual(len(bands), 5)
    for b, known in enumerate(bands, 1):
        test.assertGreater(int(known.sum()), 1000, "dem.tif band %d (%s)" % (b, source))
    data, _ = s.get("/api/v1/map/occupancy.pgm?" + box)
    states = np.array(Image.open(io.BytesIO(data)))
    test.assertGreater(int((states == 254).sum()), 1000, "occupancy free (%s)" % source)
    test.assertGreater(int((states == 0).sum()), 5, "occupancy occupied (%s)" % source)

    def bt(x, y):
        return s.get("/api/v1/octree.bt?min=%r,%r,-20&max=%r,%r,20"
                     % (x - 15, y - 15, x + 15, y + 15))[0]
    nothing = len(bt(-5000.0, -5000.0))  # a box nobody drove: an empty tree
    test.assertGreater(len(bt(*point)), nothing + 1000, "no obstacles in the .bt (%s)" % source)


class FleetTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.a = sequence_scans(OPTS.sequence, SCANS)
        cls.b = sequence_scans(OPTS.sequence, SCANS, (OFFSET_B, 40.0))

    def server(self, *args):
        return LiveServer(OPTS.server, "--set", "server.log_level=warn", *args)

    def test_interleaved_labels_equal_each_vehicle_alone(self):
        with self.server() as alone:
            alone_a = labels_of(alone, self.a)  # the default vehicle: today's server
        with self.server() as alone:
            alone_b = labels_of(alone, self.b, "bravo")
        # Interleaved, at another thread count: the default vehicle, a named one driving A's
        # scans too, and B.
        with self.server("--set", "segmentation.thread_count=1") as fleet:
            got = {"default": [], "alpha": [], "bravo": []}
            for i in range(SCANS):
                got["default"] += labels_of(fleet, self.a[i:i + 1])
                got["bravo"] += labels_of(fleet, self.b[i:i + 1], "bravo")
                got["alpha"] += labels_of(fleet, self.a[i:i + 1], "alpha")
            status = status_of(fleet, 3 * SCANS)
        self.assertEqual(len(alone_a), SCANS)
        self.assertTrue(any(any(x == 1 for x in l) for l in alone_a), "no ground label at all")
        for i in range(SCANS):
            self.assertEqual(got["default"][i], alone_a[i], "default vehicle, scan %d" % i)
            self.assertEqual(got["alpha"][i], alone_a[i], "alpha, scan %d" % i)
            self.assertEqual(got["bravo"][i], alone_b[i], "bravo, scan %d" % i)
        self.assertEqual(status["scans_processed"], 3 * SCANS)
        ids = [v["id"] for v in status["vehicles"]]
        self.assertEqual(ids, ["default", "alpha", "bravo"])
        for v in status["vehicles"]:
            self.assertEqual(v["scans"], SCANS)
            self.assertEqual(v["queued_scans"], 0)
            self.assertGreater(v["memory_bytes"], 1 << 20)
            self.assertLess(v["last_seen_s"], 600)
        bravo = status["vehicles"][2]["position"]
        self.assertGreater(bravo["x"], OFFSET_B - 50)  # where its poses put it
        self.assertLess(status["vehicles"][0]["position"]["x"], 100)

    def test_a_vehicle_on_another_ones_mapped_ground_starts_from_its_own_row(self):
        """One row per vehicle: alpha drives where the default vehicle mapped (committed to the
        SQLite store) and its labels are those of a server of its own, byte for byte: its window
        warm-starts from its own row only. Both vehicles' rows are in the store (SQLite
        terrain_chunk, writer = the vehicle ID, "" the default vehicle) under the same keys."""
        with self.server() as alone:
            alone_a = labels_of(alone, self.a)
        with tempfile.TemporaryDirectory() as tmp:
            store = os.path.join(tmp, "map.sqlite")
            with self.server("--set", "store.enabled=true", "--set", "store.path=" + store,
                             "--set", "store.checkpoint_interval_s=0.2") as s:
                first = labels_of(s, self.a)
                st, _, data = request(s.url + "/api/v1/map/checkpoint", "POST", b"")
                self.assertEqual(st, 200, data)
                committed = status_of(s)["store"]["chunks"]
                self.assertGreater(committed, 0)
                again = labels_of(s, self.a, "alpha")
                for i in range(SCANS):
                    self.assertEqual(first[i], alone_a[i], "default vehicle, scan %d" % i)
                    self.assertEqual(again[i], alone_a[i], "alpha on mapped ground, scan %d" % i)
                st, _, data = request(s.url + "/api/v1/map/checkpoint", "POST", b"")
                self.assertEqual(st, 200, data)
                store_status = status_of(s)["store"]
                # Same ground: alpha's rows are second rows of the same keys, not new chunks.
                self.assertEqual(store_status["chunks"], committed)
                self.assertEqual(store_status["prior_cells"], 0, store_status)
                db = sqlite3.connect("file:%s?mode=ro" % store, uri=True)
                try:
                    rows = dict(db.execute("SELECT writer, count(*) FROM terrain_chunk "
                                           "GROUP BY writer").fetchall())
                finally:
                    db.close()
                self.assertEqual(set(rows), {"", "alpha"}, rows)
                self.assertEqual(rows["alpha"], rows[""])

    def test_json_answer_names_the_vehicle_only_when_given(self):
        with self.server() as s:
            pose, body = self.a[0]
            query = "pose=" + ",".join("%.17g" % v for v in pose.reshape(-1))
            st, h, data = request(s.url + "/api/v1/scans?" + query, "POST", body,
                                  {"Content-Type": "application/octet-stream"})
            self.assertEqual(st, 200)
            self.assertNotIn("vehicle", json.loads(data))
            self.assertNotIn("X-Vehicle", h)
            st, h, data = request(s.url + "/api/v1/scans?vehicle=v.1_x-2&" + query, "POST", body,
                                  {"Content-Type": "application/octet-stream"})
            self.assertEqual(st, 200)
            answer = json.loads(data)
            self.assertEqual(answer["vehicle"], "v.1_x-2")
            self.assertEqual(answer["scan"], 0)  # scans are numbered per vehicle
            self.assertEqual(h.get("X-Vehicle"), "v.1_x-2")
            # vehicle=default is the default vehicle.
            st, _, data = request(s.url + "/api/v1/scans?vehicle=default&" + query, "POST", body,
                                  {"Content-Type": "application/octet-stream"})
            self.assertEqual(json.loads(data)["scan"], 1)
            status_of(s, 3)
            path = json.loads(s.get("/api/v1/path?vehicle=v.1_x-2")[0])
            self.assertEqual(len(path["points"]), 1)
            self.assertEqual(len(json.loads(s.get("/api/v1/path")[0])["points"]), 2)

    def test_bad_ids_are_400_and_change_nothing(self):
        with self.server() as s:
            pose, body = self.a[0]
            before = status_of(s)
            for bad in ["", "a b", "x" * 65, "caf\u00e9", "../up", "a/b", "a%00b", "ve;hicle",
                        "\x00", "a\x00b", "..", ".hidden", "-rf", "_x", "a\nb", "\u00e9t\u00e9",
                        "\U0001F697"]:
                st, _, data = post_scan(s, pose, body, bad)
                self.assertEqual(st, 400, bad)
                self.assertEqual(json.loads(data)["error"]["code"], "bad_vehicle", bad)
                st, _, data = request(
                    s.url + "/api/v1/poses?vehicle=" + urllib.request.quote(bad, safe=""),
                    "POST", json.dumps({"stamp": 1.0, "matrix": pose.reshape(-1).tolist()}).encode(),
                    {"Content-Type": "application/json"})
                self.assertEqual(st, 400, bad)
                self.assertEqual(json.loads(data)["error"]["code"], "bad_vehicle", bad)
            # Given twice: whose scan it is would be a guess.
            st, _, data = request(s.url + "/api/v1/scans?vehicle=a&vehicle=b&pose=" +
                                  ",".join("%.17g" % v for v in pose.reshape(-1)), "POST", body,
                                  {"Content-Type": "application/octet-stream"})
            self.assertEqual((st, json.loads(data)["error"]["code"]), (400, "bad_vehicle"))
            self.assertEqual(post_scan(s, pose, body, "x" * 64)[0], 200)  # the longest ID
            after = status_of(s, before["scans_processed"] + 1)
            self.assertEqual(after["scans_processed"], before["scans_processed"] + 1)
            self.assertEqual([v["id"] for v in after["vehicles"]], ["default", "x" * 64])
            for path in ["/api/v1/path", "/api/v1/scans/last.bin", "/api/v1/terrain/heightmap.png"]:
                st, _, data = request(s.url + path + "?vehicle=nobody")
                self.assertEqual(st, 404, path)
                self.assertEqual(json.loads(data)["error"]["code"], "unknown_vehicle")
                self.assertEqual(request(s.url + path + "?vehicle=no%20body")[0], 400, path)

    def test_the_cap_refuses_one_more_and_changes_nothing(self):
        with self.server("--set", "fleet.max_vehicles=2") as s:
            pose, body = self.a[0]
            self.assertEqual(post_scan(s, pose, body, "one")[0], 200)
            st, _, _ = request(s.url + "/api/v1/poses?vehicle=two", "POST",
                               json.dumps({"stamp": 5.0, "matrix": pose.reshape(-1).tolist()})
                               .encode(), {"Content-Type": "application/json"})
            self.assertEqual(st, 200)  # a pose adds a vehicle too
            st, h, data = post_scan(s, pose, body, "three")
            self.assertEqual(st, 503)
            self.assertEqual(json.loads(data)["error"]["code"], "too_many_vehicles")
            self.assertIn("Retry-After", h)
            st, _, data = request(s.url + "/api/v1/poses?vehicle=three", "POST",
                                  json.dumps({"stamp": 5.0, "matrix": pose.reshape(-1).tolist()})
                                  .encode(), {"Content-Type": "application/json"})
            self.assertEqual(st, 503)
            # The known ones and the default vehicle still go on.
            self.assertEqual(post_scan(s, pose, body, "one")[0], 200)
            self.assertEqual(post_scan(s, pose, body)[0], 200)
            status = status_of(s, 3)
            self.assertEqual([v["id"] for v in status["vehicles"]], ["default", "one", "two"])
            self.assertEqual(status["scans_processed"], 3)
            self.assertEqual(status["fleet"]["refused"], 2)
            metrics = s.get("/metrics")[0].decode()
            self.assertIn('terragrid_vehicle_scans_total{vehicle="one"} 2', metrics)
            self.assertIn('terragrid_vehicle_scans_total{vehicle="two"} 0', metrics)
            self.assertIn("terragrid_vehicles 3", metrics)
            self.assertIn("terragrid_vehicles_refused_total 2", metrics)

    def test_a_flooding_vehicle_does_not_starve_another(self):
        share = 3
        with self.server("--set", "fleet.vehicle_queue_scans=%d" % share) as s:
            stop = threading.Event()
            flood = {"ok": 0, "refused": 0, "other": [], "wait_scans": []}
            lock = threading.Lock()

            def flooder(k):
                deadline = time.monotonic() + 60.0  # bounded even if the 10 Hz side hangs
                i = k
                while not stop.is_set() and time.monotonic() < deadline:
                    st, h, data = post_scan(s, *self.a[i % len(self.a)], "flood")
                    i += 1
                    with lock:
                        if st == 200:
                            flood["ok"] += 1
                            flood["wait_scans"].append(int(h["X-Queue-Wait-Scans"]))
                        elif st == 429:
                            flood["refused"] += 1
                            body = json.loads(data)
                            if body["error"]["code"] != "vehicle_queue_full" or \
                                    "Retry-After" not in h:
                                flood["other"].append((st, data[:200]))
                        else:
                            flood["other"].append((st, data[:200]))
                    if st == 429:
                        time.sleep(0.005)  # ignores Retry-After, but does not spin a core

            threads = [threading.Thread(target=flooder, args=(k,)) for k in range(3 * share)]
            for t in threads:
                t.start()
            try:
                # Until the flooder holds its share (it is refused at least once).
                self.assertTrue(wait_for(lambda: flood["refused"] > 0, 30.0), "no 429 at all")
                steady = []
                start = time.monotonic()
                for i, (pose, body) in enumerate(self.b):  # 10 Hz, or slower when labels are
                    time.sleep(max(0.0, start + 0.1 * i - time.monotonic()))
                    t0 = time.monotonic()
                    st, h, data = post_scan(s, pose, body, "steady")
                    steady.append((st, int(h.get("X-Queue-Wait-Scans", -1)),
                                   time.monotonic() - t0, data[:200]))
            finally:
                stop.set()
                for t in threads:
                    t.join(90)
            self.assertEqual(flood["other"], [])
            for i, (st, waited, seconds, data) in enumerate(steady):
                self.assertEqual(st, 200, "steady scan %d refused: %r" % (i, data))
                # Round robin between two vehicles: the flooder's scan being segmented when it
                # came is not counted, so it never waits for another one of them.
                self.assertLessEqual(waited, 1, "steady scan %d waited for %d scans" % (i, waited))
            self.assertGreater(flood["ok"], 0)
            # The flooder's scans do wait behind its own backlog (the measure counts).
            self.assertGreaterEqual(max(flood["wait_scans"]), 1, flood["wait_scans"])
            latencies = sorted(x[2] for x in steady)
            print("\nfair ingest: steady POST->labels median %.0f ms, max %.0f ms; flooder "
                  "%d answered, %d refused (429), its max queue wait %d scans"
                  % (1e3 * latencies[len(latencies) // 2], 1e3 * latencies[-1], flood["ok"],
                     flood["refused"], max(flood["wait_scans"])))
            status = status_of(s)
            by_id = {v["id"]: v for v in status["vehicles"]}
            self.assertEqual(by_id["steady"]["refused_scans"], 0)
            self.assertEqual(by_id["steady"]["scans"], len(self.b))
            self.assertEqual(by_id["flood"]["refused_scans"], flood["refused"])
            self.assertEqual(status["fleet"]["over_share"], flood["refused"])
            self.assertEqual(status["fleet"]["vehicle_queue_scans"], share)
            metrics = s.get("/metrics")[0].decode()
            self.assertIn('terragrid_vehicle_scans_refused_total{vehicle="flood"} %d'
                          % flood["refused"], metrics)
            self.assertIn('terragrid_vehicle_scans_refused_total{vehicle="steady"} 0', metrics)
            self.assertIn("terragrid_vehicle_over_share_total %d" % flood["refused"], metrics)

    def test_poses_are_per_vehicle(self):
        with self.server() as s:
            pose, body = self.b[0]
            st, _, data = request(s.url + "/api/v1/poses?vehicle=bravo", "POST",
                                  json.dumps({"stamp": 10.0, "matrix": pose.reshape(-1).tolist()})
                                  .encode(), {"Content-Type": "application/json"})
            self.assertEqual(st, 200)
            self.assertEqual(json.loads(data), {"poses": 1, "vehicle": "bravo"})
            headers = {"Content-Type": "application/octet-stream"}
            st, h, data = request(s.url + "/api/v1/scans?vehicle=bravo&stamp=10", "POST", body,
                                  headers)
            self.assertEqual(st, 200, data)
            self.assertNotEqual(json.loads(data)["pose"]["source"], "identity")  # its own pose
            # The default vehicle has no posted pose: identity, as on a server of its own.
            st, h, data = request(s.url + "/api/v1/scans?stamp=10", "POST", body, headers)
            self.assertEqual(st, 200, data)
            self.assertEqual(json.loads(data)["pose"]["source"], "identity")
            status = status_of(s, 2)
            self.assertEqual(status["poses"], 0)
            self.assertEqual(status["vehicles"][1]["poses"], 1)
            self.assertGreater(status["vehicles"][1]["position"]["x"], OFFSET_B - 50)

    def test_an_idle_vehicle_is_freed_into_the_store(self):
        with tempfile.TemporaryDirectory() as tmp:
            store = os.path.join(tmp, "map.sqlite")
            with self.server("--set", "fleet.vehicle_idle_timeout_s=1", "--set", "store.enabled=true",
                             "--set", "store.path=" + store, "--set", "fleet.max_vehicles=1",
                             "--set", "store.checkpoint_interval_s=0.5") as s:
                labels_of(s, self.b[:3], "bravo")
                # The cap (1) is full while bravo is on the server.
                self.assertEqual(post_scan(s, *self.a[0], "charlie")[0], 503)
                freed = wait_for(lambda: status_of(s)["fleet"]["freed"] == 1, 15.0)
                self.assertTrue(freed, "bravo was not freed")
                status = status_of(s)
                self.assertEqual([v["id"] for v in status["vehicles"]], ["default"])
                for path in ["/api/v1/path", "/api/v1/terrain/heightmap.png"]:
                    st, _, data = request(s.url + path + "?vehicle=bravo")
                    self.assertEqual((st, json.loads(data)["error"]["code"]),
                                     (404, "unknown_vehicle"), path)
                x, y = self.b[2][0][0, 3], self.b[2][0][1, 3]

                def stored():
                    st, _, data = request(s.url + "/api/v1/terrain/height?x=%f&y=%f" % (x + 5, y))
                    return st == 200 and json.loads(data)["source"] == "store"
                self.assertTrue(wait_for(stored, 15.0), "bravo's window is not in the store")
                # The ID comes back as a new vehicle: scan numbers from 0, a path of its own new
                # scan only, a grid around where it is now; its old window is the store's.
                st, h, _ = post_scan(s, *self.b[3], "bravo")
                self.assertEqual((st, h.get("X-Scan")), (200, "0"))
                back = status_of(s, 4)
                bravo = back["vehicles"][1]
                self.assertEqual((bravo["id"], bravo["scans"], bravo["queued_scans"]),
                                 ("bravo", 1, 0))
                self.assertTrue(bravo["grid_initialized"])
                self.assertLess(abs(bravo["grid_position"][0] - self.b[3][0][0, 3]), 5.0)
                self.assertLess(abs(bravo["position"]["x"] - self.b[3][0][0, 3]), 1.0)
                path = json.loads(s.get("/api/v1/path?vehicle=bravo")[0])["points"]
                self.assertEqual(len(path), 1)
                self.assertEqual(back["fleet"]["freed"], 1)
                self.assertEqual(back["fleet"]["refused"], 1)  # charlie

    def test_store_tiles_show_both_vehicles(self):
        with tempfile.TemporaryDirectory() as tmp:
            store = os.path.join(tmp, "map.sqlite")
            args = ["--set", "store.enabled=true", "--set", "store.path=" + store]
            with self.server(*args) as s:
                for i in range(SCANS):
                    labels_of(s, self.a[i:i + 1])
                    labels_of(s, self.b[i:i + 1], "bravo")
                live = {k: self.known_pixels(s, p, Image) for k, p in self.places().items()}
                meta = json.loads(s.get("/api/v1/terrain/tiles.json")[0])
                st, _, data = request(s.url + "/api/v1/map/checkpoint", "POST", b"")
                self.assertEqual(st, 200, data)
            for k, n in live.items():
                self.assertGreater(n, 1000, "live tile of %s has %d known pixels" % (k, n))
            west, south, east, north = meta["extent_m"]  # both vehicles' terrain
            self.assertLess(west, 20)
            self.assertGreater(east, OFFSET_B)
            # A server restarted on the store serves both vehicles' terrain without a scan.
            with self.server(*args) as s:
                for k, p in self.places().items():
                    n = self.known_pixels(s, p, Image)
                    self.assertGreater(n, 1000, "stored tile of %s has %d known pixels" % (k, n))
                    st, _, data = request(s.url + "/api/v1/terrain/height?x=%f&y=%f" % p)
                    self.assertEqual(st, 200, (k, data))
                    self.assertEqual(json.loads(data)["source"], "store")
                # Every output at the place only bravo saw, from the store at once.
                point = self.places()["bravo"]
                check_navigation_at(self, s, point, "store")

    def test_navigation_layers_cover_a_place_only_bravo_saw(self):
        with self.server() as s:
            for i in range(SCANS):
                labels_of(s, self.a[i:i + 1])
                labels_of(s, self.b[i:i + 1], "bravo")
            s.wait_for_octree(2 * SCANS)
            check_navigation_at(self, s, self.places()["bravo"], "live")
            # The vehicle's own heightmap of a navigation layer is its window's.
            status = status_of(s)
            cells = status["grid"]["cells"]
            data, h = s.get("/api/v1/terrain/heightmap.png?vehicle=bravo&layer=slope&encoding=gray16")
            img = np.array(Image.open(io.BytesIO(data)))
            self.assertEqual(img.shape, (cells, cells))
            self.assertGreater(int((img > 0).sum()), 2000)
            self.assertGreater(float(h["X-Map-West"]), OFFSET_B - 100)
            _, h = s.get("/api/v1/terrain/heightmap.png?layer=slope&encoding=gray16")
            self.assertLess(float(h["X-Map-West"]), 100)  # the default vehicle's, as before
            # occupancy.yaml without a box: the vehicle's window.
            yaml = s.get("/api/v1/map/occupancy.yaml?vehicle=bravo")[0].decode()
            origin = [float(v) for v in yaml.split("origin:")[1].split("]")[0].strip(" [").split(",")]
            self.assertGreater(origin[0], OFFSET_B - 100)
            # dem.tif without a box: the vehicle's window, all five bands known there.
            west, bands = dem_bands(s.get("/api/v1/terrain/dem.tif?vehicle=bravo")[0])
            known = int(bands[1].sum())  # slope
            self.assertGreater(west, OFFSET_B - 100)
            self.assertGreater(known, 2000)
            data, _ = s.get("/api/v1/map/occupancy.pgm?vehicle=bravo")
            self.assertEqual(Image.open(io.BytesIO(data)).size, (cells, cells))
            self.assertEqual(request(s.url + "/api/v1/map/occupancy.pgm?vehicle=nobody")[0], 404)

    def places(self):
        # A point 6 m ahead of each vehicle's last scan: inside its window.
        return {"default": (self.a[-1][0][0, 3] + 6, self.a[-1][0][1, 3]),
                "bravo": (self.b[-1][0][0, 3] + 6, self.b[-1][0][1, 3])}

    @staticmethod
    def known_pixels(server, point, Image):
        meta = json.loads(server.get("/api/v1/terrain/tiles.json")[0])
        z = meta["maxzoom"]
        span = 256 * 0.33  # grid.resolution_m at the native zoom
        x, y = int(np.floor(point[0] / span)), int(np.floor(-point[1] / span))
        data, _ = server.get("/api/v1/terrain/tiles/%d/%d/%d.png?encoding=color&min=-10&max=10"
                             % (z, x, y))
        img = np.array(Image.open(io.BytesIO(data)).convert("RGBA"))
        return int((img[:, :, 3] > 0).sum())


if __name__ == "__main__":
    sys.exit(run_tests(OPTS))
