#!/usr/bin/python3
"""Registered clouds (POST /scans?origin=) and the sensor->base extrinsic (sensor.x_m ...
sensor.yaw_deg, pose.frame=base) against real terragrid-servers on loopback ports.

  /usr/bin/python3 tests/e2e/test_registered_clouds.py --server build/bin/terragrid-server \
      --sequence ../shared/data/semantickitti/sequences/00 --fallback-sequence build/test_drive/urban

The scans are the ones scripts/kitti_replay.py sends (its own KittiSequence reads them and their
poses), KITTI when ../shared is there, else the simulated test drive.
Exit 0 all passed, 1 a failure.
"""

import json
import os
import sys
import time
import unittest
import urllib.parse

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "scripts"))
sys.path.insert(0, os.path.join(REPO, "tests", "server"))
import kitti_replay as kr  # noqa: E402
from live_server import LiveServer, TestOptions, http_request, run_tests  # noqa: E402

OPTS = TestOptions()
SCANS = 4


def post_scan(url, body, **query):
    q = urllib.parse.urlencode(query, safe=",")
    return http_request(url + "/api/v1/scans?" + q, body,
                   {"Content-Type": "application/octet-stream",
                    "Accept": "application/octet-stream"})


def post_pose(url, stamp, matrix):
    body = json.dumps({"stamp": stamp, "matrix": [float(v) for v in np.asarray(matrix).ravel()]})
    status, _, data = http_request(url + "/api/v1/poses", body.encode(),
                              {"Content-Type": "application/json"})
    assert status == 200, data


def pose4(m34):
    return np.vstack([np.array(m34, dtype=np.float64), [0.0, 0.0, 0.0, 1.0]])


def to_map_frame(points, pose):
    """float32(R p + t) with the server's arithmetic (point_indexing.cpp: in double, the terms
    summed left to right, no fused multiply-add, rounded once to float)."""
    p = points[:, :3].astype(np.float64)
    out = np.empty_like(points)
    for r in range(3):
        out[:, r] = (pose[r, 0] * p[:, 0] + pose[r, 1] * p[:, 1] + pose[r, 2] * p[:, 2]
                     + pose[r, 3]).astype(np.float32)
    out[:, 3] = points[:, 3]
    return out


def rpy_matrix(roll, pitch, yaw):
    """R = Rz(yaw) Ry(pitch) Rx(roll), degrees (URDF; sensor_mount.hpp)."""
    r, p, y = np.radians([roll, pitch, yaw])
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


class Drive:
    """The first SCANS scans and poses, exactly as kitti_replay.py sends them."""

    def __init__(self, directory):
        self.seq = kr.KittiSequence(directory)
        self.bodies = [self.seq.read_scan(i) for i in range(SCANS)]
        self.points = [np.frombuffer(b, dtype="<f4").reshape(-1, 4) for b in self.bodies]
        self.poses = [pose4(self.seq.pose(i)) for i in range(SCANS)]
        self.stamps = [self.seq.time(i) for i in range(SCANS)]


def sensor_frame_labels(server, drive):
    """What kitti_replay.py's post_scan gets back for each scan (its own function)."""
    client = kr.ServerClient(server.url)
    try:
        return [kr.post_scan(client, i, drive.bodies[i], drive.stamps[i],
                             [list(row) for row in drive.poses[i][:3]], True)[0]
                for i in range(SCANS)]
    finally:
        client.close()


def sensor_path(server, count):
    """GET /path once it holds `count` positions (published just after each answer)."""
    for _ in range(200):
        points = json.loads(server.get("/api/v1/path")[0])["points"]
        if len(points) >= count:
            return np.array(points)
        time.sleep(0.05)
    raise AssertionError("the path did not reach %d positions" % count)


def scans_processed(server):
    return server.get_json("/api/v1/status")["scans_processed"]


class RegisteredClouds(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.drive = Drive(OPTS.sequence)
        with LiveServer(OPTS.server) as s:
            cls.reference = sensor_frame_labels(s, cls.drive)

    def test_labels_equal_the_sensor_frame_scans_bit_for_bit(self):
        # Orientation from /poses, position from origin=, points in the map frame computed
        # with the server's own arithmetic: the same floats reach the segmenter, so the labels
        # must be byte-identical (no tolerance).
        d = self.drive
        with LiveServer(OPTS.server) as s:
            for i in range(SCANS):
                post_pose(s.url, d.stamps[i], d.poses[i])
                registered = to_map_frame(d.points[i], d.poses[i])
                origin = ",".join(repr(float(v)) for v in d.poses[i][:3, 3])
                status, headers, labels = post_scan(s.url, registered.tobytes(),
                                                    origin=origin, stamp=repr(d.stamps[i]))
                self.assertEqual(status, 200, labels)
                self.assertEqual(headers.get("X-Pose-Source"), "interpolated")
                self.assertEqual(len(labels), len(d.points[i]))
                self.assertEqual(labels, self.reference[i], "scan %d" % i)
            np.testing.assert_array_equal(sensor_path(s, SCANS), np.array([p[:3, 3] for p in d.poses]))

    def test_without_posted_poses_the_orientation_is_the_identity(self):
        d = self.drive
        with LiveServer(OPTS.server) as s:
            registered = to_map_frame(d.points[0], d.poses[0])
            origin = ",".join(repr(float(v)) for v in d.poses[0][:3, 3])
            q = urllib.parse.urlencode({"origin": origin}, safe=",")
            status, _, data = s.request("/api/v1/scans?" + q, registered.tobytes(),
                                        {"Content-Type": "application/octet-stream"})
            self.assertEqual(status, 200, data)
            answer = json.loads(data)
            self.assertEqual(answer["pose"]["source"], "identity")
            self.assertEqual(answer["pose"]["origin"], [float(v) for v in d.poses[0][:3, 3]])
            self.assertEqual(answer["points"], len(d.points[0]))
            # The ground under a level vehicle is found as ground: most points are labelled.
            self.assertGreater(answer["ground"], answer["points"] // 4)

    def test_bad_origins_are_400_and_change_nothing(self):
        d = self.drive
        body = to_map_frame(d.points[0], d.poses[0]).tobytes()
        pose = ",".join(repr(float(v)) for v in d.poses[0].ravel())
        cases = [({"origin": "1,2"}, "bad_origin"),
                 ({"origin": "1,2,3,4"}, "bad_origin"),
                 ({"origin": "nan,0,0"}, "bad_origin"),
                 ({"origin": "0,inf,0"}, "bad_origin"),
                 ({"origin": "a,b,c"}, "bad_origin"),
                 ({"origin": "2e6,0,0"}, "bad_origin"),  # beyond pose.max_translation_m
                 ({"origin": "1,2,3", "pose": pose}, "conflicting_pose")]
        with LiveServer(OPTS.server) as s:
            for query, code in cases:
                status, _, data = post_scan(s.url, body, **query)
                self.assertEqual(status, 400, (query, data))
                self.assertEqual(json.loads(data)["error"]["code"], code, query)
            self.assertEqual(scans_processed(s), 0)
            # A stale posted pose is refused for a registered cloud as for any scan.
            post_pose(s.url, 0.0, d.poses[0])
            status, _, data = post_scan(s.url, body, origin="1,2,3", stamp="100")
            self.assertEqual(status, 400, data)
            self.assertEqual(json.loads(data)["error"]["code"], "stale_pose")
            self.assertEqual(scans_processed(s), 0)
            self.assertEqual(json.loads(s.get("/api/v1/healthz")[0]).get("status", "ok"), "ok")


class Extrinsic(unittest.TestCase):
    # A mount with every part of the extrinsic set: 0.8 m forward, 0.3 m right, 1.73 m up,
    # rolled, pitched and yawed.
    MOUNT = {"x_m": 0.8, "y_m": -0.3, "height_m": 1.73, "roll_deg": 1.5, "pitch_deg": -2.0,
             "yaw_deg": 90.0}

    @classmethod
    def setUpClass(cls):
        cls.drive = Drive(OPTS.sequence)
        m = cls.MOUNT
        # The reference: the same mount, kitti_replay's sensor poses (pose.frame=sensor), so
        # both servers derive the same base plane (sensor pose E^-1).
        with LiveServer(OPTS.server, *cls.mount_args("sensor")) as s:
            cls.reference = sensor_frame_labels(s, cls.drive)
        cls.extrinsic = np.eye(4)
        cls.extrinsic[:3, :3] = rpy_matrix(m["roll_deg"], m["pitch_deg"], m["yaw_deg"])
        cls.extrinsic[:3, 3] = [m["x_m"], m["y_m"], m["height_m"]]

    @classmethod
    def mount_args(cls, frame="base"):
        args = ["--set", "pose.frame=" + frame]
        for k, v in cls.MOUNT.items():
            args += ["--set", "sensor.%s=%r" % (k, v)]
        return args

    def replay_base_poses(self, server):
        """The same scans with base poses B = P E^-1 (P: kitti_replay's sensor pose)."""
        d = self.drive
        labels = []
        for i in range(SCANS):
            base = d.poses[i] @ np.linalg.inv(self.extrinsic)
            pose = ",".join(repr(float(v)) for v in base.ravel())
            status, _, data = post_scan(server.url, d.bodies[i], pose=pose,
                                        stamp=repr(d.stamps[i]))
            self.assertEqual(status, 200, data)
            labels.append(data)
        return labels

    def test_base_poses_through_the_extrinsic_give_the_sensor_poses(self):
        d = self.drive
        with LiveServer(OPTS.server, *self.mount_args()) as s:
            labels = self.replay_base_poses(s)
            path = sensor_path(s, SCANS)
            config = json.loads(s.get("/api/v1/status")[0]).get("config", {})
        # The sensor positions the server used are those of kitti_replay's sensor poses (to the
        # rounding of composing B E, far below a micrometre).
        np.testing.assert_allclose(path, np.array([p[:3, 3] for p in d.poses]), rtol=0,
                                   atol=1e-6)
        if config:
            self.assertEqual(config["pose"]["frame"], "base")
            self.assertEqual(config["sensor"]["yaw_deg"], 90.0)
        # Labels: the points reach the map through B E instead of P, equal to the last bits of
        # a double; a point can only change its label where float32 rounding moves it across a
        # cell edge.
        for i in range(SCANS):
            a = np.frombuffer(labels[i], dtype=np.uint8)
            b = np.frombuffer(self.reference[i], dtype=np.uint8)
            self.assertEqual(a.size, b.size)
            differ = int(np.count_nonzero(a != b))
            sys.stderr.write("  scan %d: %d of %d labels differ\n" % (i, differ, a.size))
            self.assertLessEqual(differ, max(5, a.size // 10000), "scan %d: %d labels differ"
                                 % (i, differ))

    def test_ignoring_the_extrinsic_would_be_seen(self):
        # Control: the same base poses read as sensor poses (pose.frame=sensor) put the sensor
        # somewhere else, so the check above can fail.
        with LiveServer(OPTS.server, *self.mount_args("sensor")) as s:
            self.replay_base_poses(s)
            path = sensor_path(s, SCANS)
        expected = np.array([p[:3, 3] for p in self.drive.poses])
        self.assertGreater(np.abs(path - expected).max(), 0.5)

    def test_bad_mounts_stop_the_server_at_start(self):
        import subprocess
        for key, value in [("sensor.roll_deg", "181"), ("sensor.pitch_deg", "-91"),
                           ("sensor.x_m", "1e9"), ("sensor.yaw_deg", "\"ninety\""),
                           ("pose.frame", "odom")]:
            proc = subprocess.run([OPTS.server, "--port", "0", "--set", "%s=%s" % (key, value)],
                                  capture_output=True, text=True, timeout=30)
            self.assertNotEqual(proc.returncode, 0, key)
            self.assertIn(key, proc.stderr)


if __name__ == "__main__":
    sys.exit(run_tests(OPTS, missing_status=1))
