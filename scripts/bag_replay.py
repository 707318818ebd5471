#!/usr/bin/python3
"""Streams the LiDAR scans of a ROS 1 .bag into a running terragrid-server, as a vehicle would:
the clouds of a sensor_msgs/PointCloud2 topic, each with its pose from TF (/tf and /tf_static,
a chain of frames from --map-frame to the cloud's frame) or from a nav_msgs/Odometry topic.

  /usr/bin/python3 scripts/bag_replay.py --url URL --bag FILE [--cloud-topic T]
                   (--tf [--map-frame F] | --odom-topic T) [--frames LIST] [--rate R]
                   [--labels-out DIR] [--json] [--token T]

The flags, the progress line and the exit codes are those of kitti_replay.py (whose HTTP client
and progress this uses): 0 done; 1 a broken bag, a bad argument or an error answer from the
server; 2 the server cannot be reached; 130 interrupted. A bag has no ground-truth labels, so
there is no --evaluate; --labels-out writes the server's labels instead. Needs Debian's
python3-rosbag (reading uses the message definitions stored in the bag; no ROS install).

PointCloud2: x, y, z (FLOAT32 or FLOAT64) at any offsets, any point_step and row_step, either
byte order; intensity (any numeric type) optional, else 0. Every point is sent in the cloud's
order, NaN ones too: the server labels non-finite points unclassified (0), so the labels stay
one per point of the message. Poses: the pose of the cloud's frame (or --pose-frame) in
--map-frame at the cloud's header stamp, interpolated (linear position, slerp rotation)
between the two pose messages around it; an exact stamp gives that message's pose unchanged.
With --odom-topic the odometry's pose is the pose sent; when its child_frame_id is not the
cloud's frame, run the server with pose.frame=base and the sensor->base extrinsic
(docs/configuration.md) and the server makes it the sensor pose.
"""

import argparse
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import kitti_replay as kr  # noqa: E402  (frame lists)
import replay_posting  # noqa: E402  (the flags, HTTP client, posting loop and exit codes)

PROG = "bag_replay"

# sensor_msgs/PointField datatypes.
POINT_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


class BagError(replay_posting.ReplayError):
    pass


# ----------------------------------------------------------------------------------------------
# PointCloud2 → the server's raw xyzi body (float32 little-endian, 16 bytes a point).

def cloud_to_xyzi(fields, width, height, point_step, row_step, is_bigendian, data, where):
    """fields: [(name, offset, datatype, count)]. Returns an (N, 4) float32 array, N = w·h."""
    by_name = {}
    for name, offset, datatype, count in fields:
        by_name.setdefault(name, (offset, datatype, count))
    for axis in ("x", "y", "z"):
        if axis not in by_name:
            raise BagError("%s: the cloud has no '%s' field (fields: %s)"
                           % (where, axis, ", ".join(f[0] for f in fields) or "none"))
    if point_step <= 0 or width < 0 or height < 0:
        raise BagError("%s: bad point_step %d / width %d / height %d"
                       % (where, point_step, width, height))
    if width * point_step > row_step:
        raise BagError("%s: row_step %d is less than width %d x point_step %d"
                       % (where, row_step, width, point_step))
    if len(data) < row_step * height:
        raise BagError("%s: %d data bytes, but height %d x row_step %d needs %d"
                       % (where, len(data), height, row_step, row_step * height))
    order = ">" if is_bigendian else "<"
    names, formats, offsets = [], [], []
    for name in ("x", "y", "z", "intensity"):
        if name not in by_name:
            continue
        offset, datatype, count = by_name[name]
        code = POINT_FIELD_TYPES.get(datatype)
        if code is None or (name in "xyz" and code not in ("f4", "f8")):
            raise BagError("%s: field '%s' has datatype %d (x, y, z must be FLOAT32 or FLOAT64)"
                           % (where, name, datatype))
        if count < 1 or offset < 0 or offset + np.dtype(code).itemsize > point_step:
            raise BagError("%s: field '%s' (offset %d, count %d) does not fit point_step %d"
                           % (where, name, offset, count, point_step))
        names.append(name)
        formats.append(order + code)
        offsets.append(offset)
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets,
                      "itemsize": point_step})
    out = np.zeros((width * height, 4), dtype=np.float32)
    buf = memoryview(data)
    for row in range(height):
        rec = np.frombuffer(buf[row * row_step: row * row_step + width * point_step], dtype=dtype)
        part = out[row * width:(row + 1) * width]
        for column, name in enumerate(("x", "y", "z", "intensity")):
            if name in names:
                part[:, column] = rec[name].astype(np.float32)
    return out


# ----------------------------------------------------------------------------------------------
# Rigid transforms as 3×4 row lists. The arithmetic is spelled out (no numpy products, whose
# summation order and fused multiply-adds vary) so that scripts/mcap_replay.mjs, doing the same
# IEEE operations in the same order, computes the same bits.

def quaternion_matrix(position, quaternion):
    """3×4 rows from a position and a quaternion (x, y, z, w), normalised first."""
    x, y, z, w = (float(v) for v in quaternion)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError("the orientation quaternion is zero or not finite")
    x, y, z, w = x / n, y / n, z / n, w / n
    px, py, pz = (float(v) for v in position)
    if not all(math.isfinite(v) for v in (px, py, pz)):
        raise ValueError("the position is not finite")
    return [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w), px],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w), py],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y), pz],
    ]


def compose(a, b):
    """a · b of two 3×4 rigid transforms."""
    out = []
    for i in range(3):
        row = [a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j] for j in range(3)]
        row.append(a[i][0] * b[0][3] + a[i][1] * b[1][3] + a[i][2] * b[2][3] + a[i][3])
        out.append(row)
    return out


def slerp(q0, q1, t):
    dot = q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3]
    if dot < 0.0:
        q1 = [-v for v in q1]
        dot = -dot
    if dot > 0.9995:
        q = [q0[k] + t * (q1[k] - q0[k]) for k in range(4)]
    else:
        theta = math.acos(dot)
        s0 = math.sin((1.0 - t) * theta) / math.sin(theta)
        s1 = math.sin(t * theta) / math.sin(theta)
        q = [s0 * q0[k] + s1 * q1[k] for k in range(4)]
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return [v / n for v in q]


class PoseTrack:
    """Stamped (position, quaternion) of one frame in its parent, looked up at a stamp (ns)."""

    def __init__(self):
        self.stamps, self.values = [], []

    def add(self, ns, position, quaternion):
        self.stamps.append(ns)
        self.values.append((list(position), list(quaternion)))

    def finish(self):
        order = sorted(range(len(self.stamps)), key=lambda k: self.stamps[k])
        self.stamps = [self.stamps[k] for k in order]
        self.values = [self.values[k] for k in order]

    def at(self, ns, tolerance_ns):
        """3×4 rows at `ns`, or None when no message lies within the tolerance."""
        import bisect
        k = bisect.bisect_left(self.stamps, ns)
        if k < len(self.stamps) and self.stamps[k] == ns:
            return quaternion_matrix(*self.values[k])
        before = k - 1 if k > 0 else None
        after = k if k < len(self.stamps) else None
        if before is None or after is None:
            end = before if after is None else after
            if end is None or abs(self.stamps[end] - ns) > tolerance_ns:
                return None
            return quaternion_matrix(*self.values[end])
        t0, t1 = self.stamps[before], self.stamps[after]
        if min(ns - t0, t1 - ns) > tolerance_ns:
            return None
        t = (ns - t0) / (t1 - t0)
        (p0, q0), (p1, q1) = self.values[before], self.values[after]
        position = [p0[i] + t * (p1[i] - p0[i]) for i in range(3)]
        return quaternion_matrix(position, slerp(q0, q1, t))


class TfTree:
    """Edges parent → child from /tf (stamped) and /tf_static (for all times)."""

    def __init__(self):
        self.parent = {}   # child → parent
        self.dynamic = {}  # child → PoseTrack
        self.static = {}   # child → 3×4

    def add(self, transform, static):
        parent = transform.header.frame_id.lstrip("/")
        child = transform.child_frame_id.lstrip("/")
        if self.parent.get(child, parent) != parent:
            raise BagError("TF: frame '%s' has two parents ('%s' and '%s')"
                           % (child, self.parent[child], parent))
        self.parent[child] = parent
        t, r = transform.transform.translation, transform.transform.rotation
        if static:
            self.static[child] = quaternion_matrix((t.x, t.y, t.z), (r.x, r.y, r.z, r.w))
        else:
            self.dynamic.setdefault(child, PoseTrack()).add(
                stamp_ns(transform.header.stamp), (t.x, t.y, t.z), (r.x, r.y, r.z, r.w))

    def finish(self):
        for track in self.dynamic.values():
            track.finish()

    def lookup(self, root, frame, ns, tolerance_ns):
        """root ← frame at `ns` (3×4), or raises BagError saying which link is missing."""
        chain, f = [], frame
        while f != root:
            if f not in self.parent:
                raise BagError("TF: no chain from '%s' to '%s' (stops at '%s')" % (root, frame, f))
            if len(chain) > 64:
                raise BagError("TF: a loop above '%s'" % frame)
            if f in self.static:
                chain.append(self.static[f])
            else:
                m = self.dynamic[f].at(ns, tolerance_ns)
                if m is None:
                    raise BagError("TF: no transform '%s' -> '%s' within the tolerance of stamp "
                                   "%.9f" % (self.parent[f], f, ns * 1e-9))
                chain.append(m)
            f = self.parent[f]
        pose = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
        for m in reversed(chain):  # root first: root←a · a←b · …
            pose = compose(pose, m)
        return pose


def stamp_ns(stamp):
    return int(stamp.secs) * 1000000000 + int(stamp.nsecs)


# ----------------------------------------------------------------------------------------------

class RosBag:
    """The clouds of one topic (by index, bag order) and the poses, checked before sending."""

    def __init__(self, path, args):
        try:
            import rosbag
        except ImportError:
            raise BagError("python3-rosbag is not installed (apt-get install python3-rosbag)")
        self.rosbag = rosbag
        if not os.path.isfile(path):
            raise BagError("%s: no such file" % path)
        try:
            self.bag = rosbag.Bag(path, "r")
        except Exception as e:  # rosbag raises ROSBagException, ValueError, struct.error …
            raise BagError("%s: not a readable ROS 1 bag (%s)" % (path, e))
        self.path = path
        info = self.bag.get_type_and_topic_info().topics
        clouds = sorted(t for t, i in info.items() if i.msg_type == "sensor_msgs/PointCloud2")
        if args.cloud_topic is None:
            if len(clouds) != 1:
                raise BagError("%s: %s; name one with --cloud-topic" % (
                    path, "no sensor_msgs/PointCloud2 topic" if not clouds else
                    "several PointCloud2 topics (%s)" % ", ".join(clouds)))
            args.cloud_topic = clouds[0]
        elif args.cloud_topic not in clouds:
            raise BagError("%s: no PointCloud2 topic '%s' (there are: %s)"
                           % (path, args.cloud_topic, ", ".join(clouds) or "none"))
        self.topic = args.cloud_topic
        self.tolerance_ns = int(round(args.pose_tolerance * 1e9))
        self.total = info[self.topic].message_count  # from the bag's index
        self.times = None  # the clouds' bag times, read when a cloud is wanted by its index
        self.tf = None
        self.odom = None
        if args.odom_topic is not None:
            if info.get(args.odom_topic) is None or \
                    info[args.odom_topic].msg_type != "nav_msgs/Odometry":
                raise BagError("%s: no nav_msgs/Odometry topic '%s'" % (path, args.odom_topic))
            self.odom = PoseTrack()
            self.odom_frames = set()
            for _, msg, _ in self.bag.read_messages(topics=[args.odom_topic]):
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                self.odom.add(stamp_ns(msg.header.stamp), (p.x, p.y, p.z), (q.x, q.y, q.z, q.w))
                self.odom_frames.add(msg.child_frame_id.lstrip("/"))
            self.odom.finish()
        else:
            self.tf = TfTree()
            for topic, static in (("/tf", False), ("/tf_static", True)):
                if topic not in info:
                    continue
                for _, msg, _ in self.bag.read_messages(topics=[topic]):
                    for transform in msg.transforms:
                        self.tf.add(transform, static)
            self.tf.finish()
        self.map_frame = args.map_frame
        self.pose_frame = args.pose_frame

    def count(self):
        return self.total

    def decode(self, msg, index):
        """(xyzi float32 array, stamp seconds, stamp ns, frame_id) of one cloud message."""
        where = "%s: %s message %d" % (self.path, self.topic, index)
        fields = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
        points = cloud_to_xyzi(fields, msg.width, msg.height, msg.point_step, msg.row_step,
                               msg.is_bigendian, msg.data, where)
        ns = stamp_ns(msg.header.stamp)
        return points, ns * 1e-9, ns, msg.header.frame_id.lstrip("/")

    def cloud(self, index):
        """Cloud `index`, read by its bag time (any order of --frames)."""
        if self.times is None:
            self.times = [t for _, _, t in self.bag.read_messages(topics=[self.topic], raw=True)]
            # Clouds sharing a bag time are told apart by their rank among those.
            self.ranks, seen = [], {}
            for t in self.times:
                self.ranks.append(seen.get(t, 0))
                seen[t] = self.ranks[-1] + 1
        t = self.times[index]
        seen = 0
        for _, msg, _ in self.bag.read_messages(topics=[self.topic], start_time=t, end_time=t):
            if seen == self.ranks[index]:
                return self.decode(msg, index)
            seen += 1
        raise BagError("%s: %s message %d vanished while replaying" % (self.path, self.topic, index))

    def in_order(self):
        """Every cloud from the first, in one pass over the bag."""
        index = 0
        for _, msg, _ in self.bag.read_messages(topics=[self.topic]):
            yield self.decode(msg, index)
            index += 1

    def pose(self, index, ns, frame):
        if self.odom is not None:
            m = self.odom.at(ns, self.tolerance_ns)
            if m is None:
                raise BagError("scan %d: no odometry within the tolerance of stamp %.9f"
                               % (index, ns * 1e-9))
            return m
        try:
            return self.tf.lookup(self.map_frame, self.pose_frame or frame, ns, self.tolerance_ns)
        except BagError as e:
            raise BagError("scan %d: %s" % (index, e))

    def close(self):
        self.bag.close()


def parse_args(argv):
    p = argparse.ArgumentParser(
        prog="bag_replay.py",
        description="Replay the PointCloud2 scans of a ROS 1 bag into terragrid-server.")
    replay_posting.add_arguments(p)
    p.add_argument("--bag", required=True, metavar="FILE", help="the ROS 1 .bag")
    p.add_argument("--cloud-topic", metavar="T",
                   help="sensor_msgs/PointCloud2 topic (default: the bag's only one)")
    poses = p.add_mutually_exclusive_group(required=True)
    poses.add_argument("--tf", action="store_true",
                       help="poses from /tf and /tf_static: --map-frame to the cloud's frame")
    poses.add_argument("--odom-topic", metavar="T", help="poses from this nav_msgs/Odometry topic")
    p.add_argument("--map-frame", default="map", metavar="F", help="TF root frame (default map)")
    p.add_argument("--pose-frame", metavar="F",
                   help="TF frame whose pose is sent (default: the cloud's frame_id; e.g. "
                        "base_link with the server's pose.frame=base)")
    p.add_argument("--pose-tolerance", type=float, default=0.1, metavar="S",
                   help="a pose message must lie this close (s) to a cloud's stamp (default 0.1)")
    p.add_argument("--frames", metavar="LIST",
                   help="clouds to replay by index in the bag (0-based), e.g. 0-2 or 9-3,2-0 "
                        "(default: all)")
    replay_posting.add_output_arguments(p, "the header stamps")
    args = p.parse_args(argv)
    replay_posting.check_arguments(p, args)
    if not math.isfinite(args.pose_tolerance) or args.pose_tolerance < 0:
        p.error("--pose-tolerance must be a finite number >= 0")
    return args


def replay(args, out=sys.stdout, err=sys.stderr):
    replay_posting.check_labels_out(args)
    bag = RosBag(args.bag, args)
    try:
        try:
            frames = (kr.parse_frame_list(args.frames) if args.frames is not None
                      else list(range(bag.count())))
        except ValueError as e:
            raise BagError("--frames: %s" % e)
        if not frames:
            raise BagError("%s: no clouds on %s" % (args.bag, bag.topic))
        for scan in frames:
            if scan >= bag.count():
                raise BagError("--frames: cloud %d, but %s has %d clouds"
                               % (scan, bag.topic, bag.count()))
        # --frames 0, 1, 2, … (the default): one pass over the clouds; any other order: by time.
        sequential = bag.in_order() if frames == list(range(len(frames))) else None

        def scan_at(k, scan):
            cloud = next(sequential, None) if sequential else bag.cloud(scan)
            if cloud is None:
                raise BagError("%s: %s has fewer clouds than its index says"
                               % (args.bag, bag.topic))
            points, stamp, ns, frame = cloud
            if k == 0 and bag.odom is not None and bag.odom_frames and \
                    frame not in bag.odom_frames and not args.quiet:
                err.write("%s: note: the odometry is of '%s', the clouds of '%s': the server "
                          "needs pose.frame=base and the sensor->base extrinsic\n"
                          % (PROG, "', '".join(sorted(bag.odom_frames)), frame))
            return points.astype("<f4").tobytes(), len(points), stamp, bag.pose(scan, ns, frame)

        processed, seg_ms, interrupted = replay_posting.post_scans(PROG, args, frames, scan_at,
                                                                   err=err)
    finally:
        bag.close()
    replay_posting.write_summary(args, {"bag": args.bag, "topic": bag.topic}, processed, seg_ms,
                                 out)
    out.flush()
    return 130 if interrupted else 0


def main(argv=None):
    return replay_posting.run(PROG, replay, parse_args(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    sys.exit(main())
