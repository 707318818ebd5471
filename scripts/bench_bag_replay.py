#!/usr/bin/python3
"""What the replay clients cost per scan on the client side: N scans (KITTI 00, else the
simulated drive) written into a ROS 1 .bag and a ROS 2 .mcap (as the e2e tests write them),
replayed at --rate 0 into a fresh server by kitti_replay.py, bag_replay.py and mcap_replay.mjs,
interleaved, and the client's CPU time (user + system, from the kernel: little moved by other
processes on the machine) and wall time printed per scan. Not a test: it prints figures.

  /usr/bin/python3 scripts/bench_bag_replay.py --server build/bin/terragrid-server [--scans 10]
      [--rounds 2] [--sequence DIR]
"""

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, "tests", "e2e"))
sys.path.insert(0, os.path.join(REPO, "tests", "server"))
import bag_fixture as fx  # noqa: E402
from live_server import LiveServer, pick_sequence  # noqa: E402


def write_bag(drive, path):
    import rosbag
    from nav_msgs.msg import Odometry
    import test_bag_replay as t
    with rosbag.Bag(path, "w") as bag:
        for i in range(drive.count):
            ns = drive.stamps_ns[i]
            odom = Odometry()
            odom.header.stamp = t.stamp(ns)
            odom.header.frame_id, odom.child_frame_id = "map", "velodyne"
            p, q = drive.sensor_pq[i]
            pose = odom.pose.pose
            pose.position.x, pose.position.y, pose.position.z = p
            pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = q
            bag.write("/odom", odom, t.stamp(ns))
            bag.write("/points", t.cloud_message(drive.points[i], ns, "velodyne"), t.stamp(ns))


def write_mcap(drive, path, folder):
    messages = []
    for i in range(drive.count):
        ns = drive.stamps_ns[i]
        scan = os.path.join(folder, "scan%d.bin" % i)
        drive.points[i].astype("<f4").tofile(scan)
        p, q = drive.sensor_pq[i]
        messages.append({"topic": "/odom", "kind": "odom", "log_ns": ns, "stamp_ns": ns,
                         "frame_id": "map", "child_frame_id": "velodyne", "position": list(p),
                         "orientation": list(q)})
        messages.append({"topic": "/points", "kind": "cloud", "log_ns": ns, "stamp_ns": ns,
                         "frame_id": "velodyne", "points": scan, "layout": "padded",
                         "big_endian": False, "nan_points": 0})
    spec = os.path.join(folder, "spec.json")
    with open(spec, "w") as f:
        json.dump({"out": path, "chunked": True, "compression": "zstd", "messages": messages}, f)
    subprocess.run([shutil.which("node"), os.path.join(REPO, "tests", "e2e", "write_mcap.mjs"),
                    spec], check=True, timeout=600)


def run(server, command):
    """(client CPU s, wall s) of one replay into a fresh server."""
    with LiveServer(server) as s:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.monotonic()
        subprocess.run(command + ["--url", s.url, "--rate", "0", "--quiet"], check=True,
                       stdout=subprocess.DEVNULL, timeout=1800)
        wall = time.monotonic() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return cpu, wall


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--server", required=True)
    p.add_argument("--scans", type=int, default=10)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--sequence", default=os.path.join(REPO, "..", "shared", "data",
                                                       "semantickitti", "sequences", "00"))
    args = p.parse_args()
    sequence = pick_sequence(args.sequence, os.path.join(REPO, "build", "test_drive", "urban"))
    if sequence is None:
        sys.exit("no sequence (KITTI or build/test_drive/urban)")
    drive = fx.Drive(sequence, args.scans)
    with tempfile.TemporaryDirectory(prefix="terragrid-bench-bag-") as tmp:
        ref = drive.reference_sequence(os.path.join(tmp, "ref"), drive.odom_poses())
        bag, mcap = os.path.join(tmp, "drive.bag"), os.path.join(tmp, "drive.mcap")
        write_bag(drive, bag)
        write_mcap(drive, mcap, tmp)
        clients = {
            "kitti_replay.py": [sys.executable, os.path.join(REPO, "scripts", "kitti_replay.py"),
                                "--sequence", ref],
            "bag_replay.py": [sys.executable, os.path.join(REPO, "scripts", "bag_replay.py"),
                              "--bag", bag, "--odom-topic", "/odom"],
            "mcap_replay.mjs": [shutil.which("node"),
                                os.path.join(REPO, "scripts", "mcap_replay.mjs"), "--bag", mcap,
                                "--odom-topic", "/odom"],
        }
        results = {name: [] for name in clients}
        for _ in range(args.rounds):
            for name, command in clients.items():  # interleaved
                results[name].append(run(args.server, command))
    print("%d scans of %s, %d rounds interleaved; client CPU and wall time per scan (ms), "
          "best round" % (args.scans, sequence, args.rounds))
    for name, runs in results.items():
        cpu = min(r[0] for r in runs) * 1000 / args.scans
        wall = min(r[1] for r in runs) * 1000 / args.scans
        print("  %-16s cpu %7.1f ms/scan   wall %7.1f ms/scan" % (name, cpu, wall))


if __name__ == "__main__":
    main()
