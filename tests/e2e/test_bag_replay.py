#!/usr/bin/python3
"""scripts/bag_replay.py (ROS 1 .bag) against real terragrid-servers: the test writes small bags
itself with rosbag's writer, from the scans and poses kitti_replay.py sends (KITTI when
../shared is there, else the simulated drive), replays them, and checks that the labels are
byte-identical to those kitti_replay.py gets for the same scans and poses. Also the exit codes.

  /usr/bin/python3 tests/e2e/test_bag_replay.py --server build/bin/terragrid-server \
      --sequence ../shared/data/semantickitti/sequences/00 --fallback-sequence build/test_drive/urban

Exit 0 all passed, 1 a failure.
"""

import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bag_fixture as fx  # noqa: E402
from live_server import TestOptions, run_tests  # noqa: E402

import genpy  # noqa: E402
import rosbag  # noqa: E402
from geometry_msgs.msg import TransformStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from sensor_msgs.msg import PointCloud2, PointField  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402

OPTS = TestOptions()
SCANS = 2
BAG_REPLAY = [sys.executable, os.path.join(fx.REPO, "scripts", "bag_replay.py")]
EXTRA_NAN_POINTS = 3  # appended to the big-endian clouds: they must come back unclassified


def stamp(ns):
    return genpy.Time(ns // 1000000000, ns % 1000000000)


def cloud_message(points, ns, frame, big_endian=False, layout="padded"):
    """A PointCloud2 of `points` (N×4 float32). "padded": x y z at 0, 4, 8, intensity at 16,
    a uint16 ring at 20, point_step 32, one row. "rows": FLOAT64 x y z, FLOAT32 intensity,
    height 2 with row padding (row_step > width·point_step)."""
    msg = PointCloud2()
    msg.header.stamp = stamp(ns)
    msg.header.frame_id = frame
    msg.is_bigendian = big_endian
    msg.is_dense = False
    o = ">" if big_endian else "<"
    n = len(points)
    if layout == "padded":
        msg.fields = [PointField("x", 0, PointField.FLOAT32, 1),
                      PointField("y", 4, PointField.FLOAT32, 1),
                      PointField("z", 8, PointField.FLOAT32, 1),
                      PointField("intensity", 16, PointField.FLOAT32, 1),
                      PointField("ring", 20, PointField.UINT16, 1)]
        dtype = np.dtype({"names": ["x", "y", "z", "intensity", "ring"],
                          "formats": [o + "f4"] * 4 + [o + "u2"],
                          "offsets": [0, 4, 8, 16, 20], "itemsize": 32})
        rec = np.zeros(n, dtype=dtype)
        for k, name in enumerate(("x", "y", "z", "intensity")):
            rec[name] = points[:, k]
        rec["ring"] = np.arange(n) % 64
        msg.height, msg.width, msg.point_step = 1, n, 32
        msg.row_step = 32 * n
        msg.data = rec.tobytes()
        return msg
    assert n % 2 == 0
    msg.fields = [PointField("intensity", 0, PointField.FLOAT32, 1),
                  PointField("x", 8, PointField.FLOAT64, 1),
                  PointField("y", 16, PointField.FLOAT64, 1),
                  PointField("z", 24, PointField.FLOAT64, 1)]
    dtype = np.dtype({"names": ["intensity", "x", "y", "z"],
                      "formats": [o + "f4", o + "f8", o + "f8", o + "f8"],
                      "offsets": [0, 8, 16, 24], "itemsize": 32})
    rec = np.zeros(n, dtype=dtype)
    for k, name in enumerate(("x", "y", "z", "intensity")):
        rec[name] = points[:, k]
    width = n // 2
    row_step = 32 * width + 8
    data = bytearray(row_step * 2)
    for row in range(2):
        data[row * row_step: row * row_step + 32 * width] = rec[row * width:(row + 1) * width].tobytes()
    msg.height, msg.width, msg.point_step, msg.row_step = 2, width, 32, row_step
    msg.data = bytes(data)
    return msg


def transform(ns, parent, child, position, quaternion):
    t = TransformStamped()
    t.header.stamp = stamp(ns)
    t.header.frame_id = parent
    t.child_frame_id = child
    (t.transform.translation.x, t.transform.translation.y, t.transform.translation.z) = position
    (t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z,
     t.transform.rotation.w) = quaternion
    return t


def with_nans(points):
    """The scan plus EXTRA_NAN_POINTS NaN points (an even count for the two-row layout)."""
    extra = EXTRA_NAN_POINTS + (len(points) + EXTRA_NAN_POINTS) % 2
    nan = np.full((extra, 4), np.nan, dtype=np.float32)
    return np.vstack([points, nan])


class BagReplay(fx.BagClientTest):
    CLIENT = BAG_REPLAY
    OPTIONS = OPTS
    SCANS = SCANS

    def write_tf_bag(self, path):
        d = self.drive
        with rosbag.Bag(path, "w") as bag:
            static = TFMessage([transform(d.stamps_ns[0], "map", "odom", (0.0, 0.0, 0.0),
                                          (0.0, 0.0, 0.0, 1.0)),
                                transform(d.stamps_ns[0], "base_link", "velodyne",
                                          fx.MOUNT_TRANSLATION, fx.MOUNT_QUATERNION)])
            bag.write("/tf_static", static, stamp(d.stamps_ns[0]))
            for i in range(SCANS):
                ns = d.stamps_ns[i]
                p, q = d.base_pq[i]
                # A TF message a little before the cloud, and one at its stamp (the one used).
                bag.write("/tf", TFMessage([transform(ns - 20000000, "odom", "base_link",
                                                      [v + 0.5 for v in p], q)]), stamp(ns - 20000000))
                bag.write("/tf", TFMessage([transform(ns, "odom", "base_link", p, q)]), stamp(ns))
                bag.write("/velodyne_points", cloud_message(d.points[i], ns, "velodyne"),
                          stamp(ns + 5000000))

    def write_odom_bag(self, path):
        d = self.drive
        with rosbag.Bag(path, "w") as bag:
            for i in range(SCANS):
                ns = d.stamps_ns[i]
                odom = Odometry()
                odom.header.stamp = stamp(ns)
                odom.header.frame_id = "map"
                odom.child_frame_id = "velodyne"
                p, q = d.sensor_pq[i]
                pose = odom.pose.pose
                pose.position.x, pose.position.y, pose.position.z = p
                (pose.orientation.x, pose.orientation.y, pose.orientation.z,
                 pose.orientation.w) = q
                bag.write("/odom", odom, stamp(ns))
                bag.write("/os_cloud", cloud_message(with_nans(d.points[i]), ns, "velodyne",
                                                     big_endian=True, layout="rows"), stamp(ns))
                # A second cloud topic, so that --cloud-topic must choose.
                bag.write("/other_points", cloud_message(d.points[i][:10], ns, "velodyne"),
                          stamp(ns))

    def test_tf_chain_bag_labels_are_byte_identical_to_kitti_replay(self):
        bag = self.path("tf.bag")
        self.write_tf_bag(bag)
        expected = self.reference("tf_reference", self.drive.tf_poses())
        got = self.replayed("tf", "--bag", bag, "--tf")
        self.assertEqual(sorted(got), ["%06d.label" % i for i in range(SCANS)])
        for name in expected:
            self.assertEqual(len(got[name]), len(expected[name]), name)
            self.assertEqual(got[name], expected[name], name)

    def test_odometry_bag_big_endian_float64_rows_labels_are_byte_identical(self):
        bag = self.path("odom.bag")
        self.write_odom_bag(bag)
        # Backwards (--frames 1,0): the clouds are read by their time, not in one pass.
        expected = self.reference("odom_reference", self.drive.odom_poses(), "--frames", "1,0")
        got = self.replayed("odom", "--bag", bag, "--odom-topic", "/odom",
                            "--cloud-topic", "/os_cloud", "--frames", "1,0")
        for i in range(SCANS):
            name = "%06d.label" % i
            n = len(expected[name])
            self.assertEqual(got[name][:n], expected[name], name)
            # The NaN points at the end: one label each, unclassified.
            self.assertEqual(len(got[name]), len(with_nans(self.drive.points[i])), name)
            self.assertEqual(set(got[name][n:]), {0}, name)

    def test_exit_codes(self):
        bag = self.path("codes.bag")
        self.write_odom_bag(bag)
        # A broken bag, a missing topic, two cloud topics without --cloud-topic, no TF chain,
        # a frame beyond the bag: exit 1 with a line naming the problem, before anything is sent.
        broken = self.path("broken.bag")
        with open(broken, "wb") as f:
            f.write(b"#ROSBAG V2.0\nnot a bag")
        cases = [(["--bag", broken, "--tf"], "not a readable ROS 1 bag"),
                 (["--bag", self.path("missing.bag"), "--tf"], "no such file"),
                 (["--bag", bag, "--odom-topic", "/nope", "--cloud-topic", "/os_cloud"],
                  "no nav_msgs/Odometry topic"),
                 (["--bag", bag, "--odom-topic", "/odom"], "several PointCloud2 topics"),
                 (["--bag", bag, "--tf", "--cloud-topic", "/os_cloud"], "no chain from 'map'"),
                 (["--bag", bag, "--odom-topic", "/odom", "--cloud-topic", "/os_cloud",
                   "--frames", "7"], "has %d clouds" % SCANS)]
        # No server on this port: exit 2.
        self.check_exit_codes(["--bag", bag, "--odom-topic", "/odom", "--cloud-topic", "/os_cloud"],
                              cases)


if __name__ == "__main__":
    sys.exit(run_tests(OPTS, missing_status=1))
