"""The scans and poses the bag tests write into bags, and the reference sequence kitti_replay.py
replays for them: the first scans of the KITTI sequence (or the simulated drive) as
kitti_replay.py reads them, their sensor poses turned into the quaternions a bag holds, and a
sequence folder whose poses are exactly the matrices the bag clients compute back from those
quaternions (scripts/bag_replay.py quaternion_matrix / compose; scripts/mcap_replay.mjs does the
same IEEE operations in the same order). So both sides send the same scans with the same poses,
and the labels must be byte-identical."""

import math
import os
import subprocess
import sys
import tempfile
import unittest

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "scripts"))
sys.path.insert(0, os.path.join(REPO, "tests", "server"))
import bag_replay as br  # noqa: E402
import kitti_replay as kr  # noqa: E402
from live_server import LiveServer, unused_url  # noqa: E402

KITTI_REPLAY = [sys.executable, os.path.join(REPO, "scripts", "kitti_replay.py")]

# base_link → velodyne (a static TF): a mount ahead of and above the base, slightly pitched.
MOUNT_TRANSLATION = (0.27, 0.0, 1.73)
MOUNT_QUATERNION = (0.0, math.sin(math.radians(-1.0) / 2), 0.0, math.cos(math.radians(-1.0) / 2))


def matrix_to_quaternion(r):
    """(x, y, z, w) of a rotation matrix (Shepperd), as a recorder would store it."""
    t = r[0][0] + r[1][1] + r[2][2]
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        return ((r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s,
                0.25 * s)
    i = max(range(3), key=lambda k: r[k][k])
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(1.0 + r[i][i] - r[j][j] - r[k][k]) * 2
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (r[j][i] + r[i][j]) / s
    q[k] = (r[k][i] + r[i][k]) / s
    q[3] = (r[k][j] - r[j][k]) / s
    return tuple(q)


class Drive:
    """`count` scans: points (N×4 float32), stamps (ns) and the poses in both forms."""

    def __init__(self, directory, count):
        seq = kr.KittiSequence(directory)
        self.directory = directory
        self.count = count
        self.bodies = [seq.read_scan(i) for i in range(count)]
        self.points = [np.frombuffer(b, dtype="<f4").reshape(-1, 4) for b in self.bodies]
        # Stamps as a bag holds them (integer ns), from the sequence's times.
        self.stamps_ns = [int(round(seq.time(i) * 1e9)) + 1000000000 for i in range(count)]
        self.sensor = [np.vstack([np.array(seq.pose(i)), [0, 0, 0, 1]]) for i in range(count)]
        mount = np.vstack([np.array(br.quaternion_matrix(MOUNT_TRANSLATION, MOUNT_QUATERNION)),
                           [0, 0, 0, 1]])
        # Odometry of the sensor itself, and TF odom → base_link with base = sensor · mount⁻¹.
        self.sensor_pq = [(p[:3, 3].tolist(), matrix_to_quaternion(p[:3, :3].tolist()))
                          for p in self.sensor]
        base = [p @ np.linalg.inv(mount) for p in self.sensor]
        self.base_pq = [(b[:3, 3].tolist(), matrix_to_quaternion(b[:3, :3].tolist()))
                        for b in base]

    def odom_poses(self):
        """What bag_replay / mcap_replay send for the odometry of the sensor."""
        return [br.quaternion_matrix(p, q) for p, q in self.sensor_pq]

    def tf_poses(self):
        """What they send for map → odom (identity) → base_link → velodyne (static mount)."""
        identity = br.quaternion_matrix((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        mount = br.quaternion_matrix(MOUNT_TRANSLATION, MOUNT_QUATERNION)
        out = []
        for p, q in self.base_pq:
            pose = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
            for m in (identity, br.quaternion_matrix(p, q), mount):
                pose = br.compose(pose, m)
            out.append(pose)
        return out

    def reference_sequence(self, folder, poses):
        """A KITTI-layout folder kitti_replay.py reads: the same scans, Tr = identity (so its
        T = Tr⁻¹ P Tr is P to the bit), poses.txt the given 3×4 poses, times.txt the stamps."""
        os.makedirs(os.path.join(folder, "velodyne"))
        for i in range(self.count):
            os.symlink(os.path.abspath(os.path.join(self.directory, "velodyne", "%06d.bin" % i)),
                       os.path.join(folder, "velodyne", "%06d.bin" % i))
        with open(os.path.join(folder, "calib.txt"), "w") as f:
            f.write("Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
        with open(os.path.join(folder, "poses.txt"), "w") as f:
            for m in poses:
                f.write(" ".join(repr(float(v)) for row in m for v in row) + "\n")
        with open(os.path.join(folder, "times.txt"), "w") as f:
            for ns in self.stamps_ns:
                f.write(repr(ns * 1e-9) + "\n")
        return folder


def replay_labels(server_binary, command, out_dir):
    """Runs a replay client (`command` + --url) against a fresh server; the label files."""
    os.makedirs(out_dir)
    with LiveServer(server_binary) as s:
        proc = subprocess.run(command + ["--url", s.url, "--labels-out", out_dir, "--rate", "0",
                                         "--quiet"], capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        raise AssertionError("%s exited %d: %s" % (command[1], proc.returncode, proc.stderr))
    labels = {}
    for name in sorted(os.listdir(out_dir)):
        with open(os.path.join(out_dir, name), "rb") as f:
            labels[name] = f.read()
    return labels


class BagClientTest(unittest.TestCase):
    """What the tests of both bag clients share: a temporary folder, the drive of `SCANS` scans,
    the labels kitti_replay.py gets for the same scans and poses, the client run by itself, and
    its exit codes. A test sets CLIENT (the client's command), OPTIONS (its TestOptions, filled
    by run_tests before the cases run) and SCANS."""

    CLIENT = None
    OPTIONS = None
    SCANS = 2

    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory(prefix="terragrid-bag-")
        cls.drive = Drive(cls.OPTIONS.sequence, cls.SCANS)

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def path(self, name):
        return os.path.join(self.tmp.name, name)

    def reference(self, name, poses, *extra):
        """kitti_replay.py's labels for the drive's scans at `poses` (a fresh server)."""
        folder = self.drive.reference_sequence(self.path(name), poses)
        return replay_labels(self.OPTIONS.server, KITTI_REPLAY + ["--sequence", folder, *extra],
                             self.path(name + "_labels"))

    def replayed(self, name, *args):
        """The client's labels for `args` (a fresh server)."""
        return replay_labels(self.OPTIONS.server, self.CLIENT + list(args),
                             self.path(name + "_labels"))

    def run_client(self, *args):
        return subprocess.run(self.CLIENT + list(args), capture_output=True, text=True,
                              timeout=60)

    def check_exit_codes(self, refused_args, cases):
        """No server listening: exit 2 naming it. Each (args, message) of `cases`: exit 1 with
        one line holding `message`, before anything is sent."""
        url = unused_url()
        r = self.run_client("--url", url, *refused_args, "--quiet")
        self.assertEqual(r.returncode, 2, r.stderr)
        self.assertIn("connection refused", r.stderr)
        for args, message in cases:
            r = self.run_client("--url", url, *args, "--quiet")
            self.assertEqual(r.returncode, 1, (args, r.stderr))
            self.assertIn(message, r.stderr, args)
            self.assertEqual(r.stderr.count("\n"), 1, r.stderr)
        return url
