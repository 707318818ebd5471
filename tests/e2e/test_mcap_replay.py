#!/usr/bin/python3
"""scripts/mcap_replay.mjs (ROS 2 .mcap, CDR) against real terragrid-servers: small .mcap files
written by @mcap/core's writer (tests/e2e/write_mcap.mjs) from the scans and poses
kitti_replay.py sends (KITTI when ../shared is there, else the simulated drive), replayed, and
the labels checked byte-identical to kitti_replay.py's for the same scans and poses (the poses
are the matrices the clients compute from the stored quaternions: tests/e2e/bag_fixture.py).
Also the exit codes.

  /usr/bin/python3 tests/e2e/test_mcap_replay.py --server build/bin/terragrid-server \
      --sequence ../shared/data/semantickitti/sequences/00 --fallback-sequence build/test_drive/urban

Exit 0 all passed, 1 a failure.
"""

import json
import os
import shutil
import subprocess
import sys


sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bag_fixture as fx  # noqa: E402
from live_server import TestOptions, run_tests  # noqa: E402

OPTS = TestOptions()
SCANS = 2
NODE = shutil.which("node") or "node"
MCAP_REPLAY = [NODE, os.path.join(fx.REPO, "scripts", "mcap_replay.mjs")]
WRITER = os.path.join(fx.REPO, "tests", "e2e", "write_mcap.mjs")
NAN_POINTS = 3


def nan_count(points):
    """NaN points appended so the two-row layout has an even count."""
    return NAN_POINTS + (len(points) + NAN_POINTS) % 2


class McapReplay(fx.BagClientTest):
    CLIENT = MCAP_REPLAY
    OPTIONS = OPTS
    SCANS = SCANS

    @classmethod
    def setUpClass(cls):
        super().setUpClass()
        cls.scan_files = []
        for i in range(SCANS):
            path = os.path.join(cls.tmp.name, "scan%d.bin" % i)
            cls.drive.points[i].astype("<f4").tofile(path)
            cls.scan_files.append(path)

    def write(self, name, messages, chunked=True, compression=None):
        out = self.path(name)
        spec = self.path(name + ".json")
        with open(spec, "w") as f:
            json.dump({"out": out, "chunked": chunked, "compression": compression,
                       "messages": messages}, f)
        r = subprocess.run([NODE, WRITER, spec], capture_output=True, text=True, timeout=120)
        self.assertEqual(r.returncode, 0, r.stderr)
        return out

    def tf_messages(self):
        d = self.drive
        t0 = d.stamps_ns[0]
        msgs = [{"topic": "/tf_static", "kind": "tf_static", "log_ns": t0, "transforms": [
            {"stamp_ns": t0, "frame_id": "map", "child_frame_id": "odom",
             "translation": [0.0, 0.0, 0.0], "rotation": [0.0, 0.0, 0.0, 1.0]},
            {"stamp_ns": t0, "frame_id": "base_link", "child_frame_id": "velodyne",
             "translation": list(fx.MOUNT_TRANSLATION), "rotation": list(fx.MOUNT_QUATERNION)}]}]
        for i in range(SCANS):
            ns = d.stamps_ns[i]
            p, q = d.base_pq[i]
            msgs.append({"topic": "/tf", "kind": "tf", "log_ns": ns - 20000000, "transforms": [
                {"stamp_ns": ns - 20000000, "frame_id": "odom", "child_frame_id": "base_link",
                 "translation": [v + 0.5 for v in p], "rotation": list(q)}]})
            msgs.append({"topic": "/tf", "kind": "tf", "log_ns": ns, "transforms": [
                {"stamp_ns": ns, "frame_id": "odom", "child_frame_id": "base_link",
                 "translation": list(p), "rotation": list(q)}]})
            msgs.append({"topic": "/velodyne_points", "kind": "cloud", "log_ns": ns + 5000000,
                         "stamp_ns": ns, "frame_id": "velodyne", "points": self.scan_files[i],
                         "layout": "padded", "big_endian": False, "nan_points": 0})
        return msgs

    def odom_messages(self):
        d = self.drive
        msgs = []
        for i in range(SCANS):
            ns = d.stamps_ns[i]
            p, q = d.sensor_pq[i]
            msgs.append({"topic": "/odom", "kind": "odom", "log_ns": ns, "stamp_ns": ns,
                         "frame_id": "map", "child_frame_id": "velodyne", "position": list(p),
                         "orientation": list(q)})
            msgs.append({"topic": "/os_cloud", "kind": "cloud", "log_ns": ns, "stamp_ns": ns,
                         "frame_id": "velodyne", "points": self.scan_files[i], "layout": "rows",
                         "big_endian": True, "nan_points": nan_count(d.points[i])})
        return msgs

    def test_tf_chain_zstd_mcap_labels_are_byte_identical_to_kitti_replay(self):
        bag = self.write("tf.mcap", self.tf_messages(), compression="zstd")
        with open(bag, "rb") as f:
            self.assertIn(b"zstd", f.read())  # the chunks really are compressed
        expected = self.reference("tf_reference", self.drive.tf_poses())
        got = self.replayed("tf", "--bag", bag, "--tf")
        self.assertEqual(sorted(got), ["%06d.label" % i for i in range(SCANS)])
        for name in expected:
            self.assertEqual(got[name], expected[name], name)

    def test_odometry_mcap_big_endian_float64_rows_labels_are_byte_identical(self):
        bag = self.write("odom.mcap", self.odom_messages(), chunked=False)
        # Backwards (--frames 1,0): the clouds are read by their time, not in one pass.
        expected = self.reference("odom_reference", self.drive.odom_poses(), "--frames", "1,0")
        got = self.replayed("odom", "--bag", bag, "--odom-topic", "/odom", "--frames", "1,0")
        for i in range(SCANS):
            name = "%06d.label" % i
            n = len(expected[name])
            self.assertEqual(got[name][:n], expected[name], name)
            self.assertEqual(len(got[name]) - n, nan_count(self.drive.points[i]), name)
            self.assertEqual(set(got[name][n:]), {0}, name)  # NaN points: unclassified

    def test_exit_codes(self):
        bag = self.write("codes.mcap", self.odom_messages()[:2])
        broken = self.path("broken.mcap")
        with open(broken, "wb") as f:
            f.write(b"\x89MCAP0\r\nnot an mcap at all")
        cases = [(["--bag", broken, "--tf"], "not a readable indexed MCAP file"),
                 (["--bag", self.path("missing.mcap"), "--tf"], "no such file"),
                 (["--bag", bag, "--odom-topic", "/nope"], "no nav_msgs/msg/Odometry topic"),
                 (["--bag", bag, "--tf"], "no chain from 'map'"),
                 (["--bag", bag, "--odom-topic", "/odom", "--frames", "3"], "has 1 clouds"),
                 (["--bag", bag, "--odom-topic", "/odom", "--frames", "1-x"], "--frames")]
        url = self.check_exit_codes(["--bag", bag, "--odom-topic", "/odom"], cases)
        # A malformed command line: exit 2 with the usage, as argparse does.
        r = self.run_client("--url", url, "--bag", bag)
        self.assertEqual(r.returncode, 2)
        self.assertIn("--tf --odom-topic", r.stderr)


def node_modules_missing(_):
    if not os.path.isdir(os.path.join(fx.REPO, "scripts", "node_modules", "@mcap", "core")):
        return "scripts/node_modules is missing: run (cd scripts && npm ci) (scripts/setup.sh does)"
    return None


if __name__ == "__main__":
    sys.exit(run_tests(OPTS, missing_status=1, require=node_modules_missing))
