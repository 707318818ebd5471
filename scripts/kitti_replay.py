#!/usr/bin/python3
"""Streams a SemanticKITTI sequence into a running terragrid-server, as a vehicle would, and
optionally scores the labels that come back (ALGORITHM 5, the same counts as terragrid-eval).

  /usr/bin/python3 scripts/kitti_replay.py --url URL --sequence DIR [--frames LIST] [--rate R]
                   [--evaluate] [--eval LIST] [--labels-out DIR] [--json] [--token T]

Exit codes: 0 done; 1 a broken file, a bad argument or an error answer from the server;
2 the server cannot be reached; 130 interrupted (Ctrl-C; what was scored so far is printed).
Standard library and numpy only (runs with Debian's /usr/bin/python3).
"""

import argparse
import json
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
# The HTTP client, the posting loop and the flags every replay client shares (names kept here
# for the clients and tests that use them as kitti_replay.*).
from replay_posting import (MAX_BUSY_TRIES, Progress, ReplayError, ServerClient,  # noqa: E402,F401
                            pose_query, post_scan, timing_summary)
import replay_posting  # noqa: E402

PROG = "kitti_replay"

# ALGORITHM 5: the class sets of the reference's evaluation.
GROUND_CLASSES = (40, 44, 48, 49, 60, 72)
EXCLUDED_CLASSES = (0, 1, 70)

# SemanticKITTI semantic-kitti.yaml names (as terragrid's semanticClassName).
CLASS_NAMES = {
    0: "unlabeled", 1: "outlier", 10: "car", 11: "bicycle", 13: "bus", 15: "motorcycle",
    16: "on-rails", 18: "truck", 20: "other-vehicle", 30: "person", 31: "bicyclist",
    32: "motorcyclist", 40: "road", 44: "parking", 48: "sidewalk", 49: "other-ground",
    50: "building", 51: "fence", 52: "other-structure", 60: "lane-marking", 70: "vegetation",
    71: "trunk", 72: "terrain", 80: "pole", 81: "traffic-sign", 99: "other-object",
    252: "moving-car", 253: "moving-bicyclist", 254: "moving-person", 255: "moving-motorcyclist",
    256: "moving-on-rails", 257: "moving-bus", 258: "moving-truck", 259: "moving-other-vehicle",
}

# Label codes (ARCHITECTURE): 0 unclassified, 1 ground, 2 obstacle, 3 below-ground outlier.
LABEL_UNCLASSIFIED, LABEL_GROUND, LABEL_OBSTACLE, LABEL_OUTLIER = 0, 1, 2, 3



def class_name(semantic_class):
    return CLASS_NAMES.get(int(semantic_class), "unknown")


# ----------------------------------------------------------------------------------------------
# Scan lists ("0-2", "9-3,2-0", "5,7,9"): the same rules as terragrid's parseFrameList.

def parse_frame_list(text):
    frames = []
    for item in text.split(","):
        if item == "":
            raise ValueError("empty item in scan list '%s'" % text)
        parts = item.split("-")
        if len(parts) > 2:
            raise ValueError("bad scan number in '%s'" % item)
        numbers = []
        for part in parts:
            if not part or len(part) > 9 or not all("0" <= ch <= "9" for ch in part):
                raise ValueError("bad scan number in '%s'" % item)
            numbers.append(int(part))
        if len(numbers) == 1:
            frames.append(numbers[0])
        else:
            first, last = numbers
            step = 1 if first <= last else -1
            frames.extend(range(first, last + step, step))
    return frames


# ----------------------------------------------------------------------------------------------
# Poses. T_world_velo = inv(Tr) · P_i · Tr with Tr and P_i rigid 3×4 matrices (rows of 4).
# The arithmetic follows the order in which Eigen evaluates terragrid's Isometry3d products
# (rows 0-1 as SSE2 packets summed k = 0, 1, 2; row 2 as a scalar reduction a0 + (a1 + a2)), so
# the poses we send are bit-identical to the ones terragrid-eval computes (checked on the
# shared sequence 00). A last-bit difference would only matter for points that round
# differently to float, but identical counts are part of the contract.

def _dot3(row, a):
    return (a[0] + a[1]) + a[2] if row < 2 else a[0] + (a[1] + a[2])


def rigid_inverse(m):
    rt = [[m[j][i] for j in range(3)] for i in range(3)]
    return [rt[i] + [-_dot3(i, [rt[i][k] * m[k][3] for k in range(3)])] for i in range(3)]


def rigid_product(a, b):
    out = []
    for i in range(3):
        row = [_dot3(i, [a[i][k] * b[k][j] for k in range(3)]) for j in range(3)]
        row.append(_dot3(i, [a[i][k] * b[k][3] for k in range(3)]) + a[i][3])
        out.append(row)
    return out


def rows34(values):
    return [list(values[0:4]), list(values[4:8]), list(values[8:12])]


def parse_finite_numbers(text, count):
    values = []
    for token in text.split():
        try:
            v = float(token)
        except ValueError:
            return None
        if not math.isfinite(v):
            return None
        values.append(v)
    return values if len(values) == count else None


# ----------------------------------------------------------------------------------------------
# The sequence folder, checked before anything is sent: a broken file names itself.

class KittiSequence:
    def __init__(self, directory):
        self.directory = directory
        velodyne = os.path.join(directory, "velodyne")
        if not os.path.isdir(velodyne):
            raise ReplayError("%s: not a SemanticKITTI sequence (no velodyne/ folder)" % directory)
        self.scans = sorted(
            int(name[:6]) for name in os.listdir(velodyne)
            if len(name) == 10 and name.endswith(".bin") and name[:6].isdigit())
        self._scan_set = set(self.scans)
        self.poses = self._read_poses()
        self.times = self._read_times()

    def scan_path(self, scan):
        return os.path.join(self.directory, "velodyne", "%06d.bin" % scan)

    def label_path(self, scan):
        return os.path.join(self.directory, "labels", "%06d.label" % scan)

    def has_scan(self, scan):
        return scan in self._scan_set

    def has_labels(self, scan):
        return os.path.isfile(self.label_path(scan))

    def _read_poses(self):
        poses_path = os.path.join(self.directory, "poses.txt")
        if not os.path.exists(poses_path):
            return None  # identity for every scan
        calib_path = os.path.join(self.directory, "calib.txt")
        if not os.path.exists(calib_path):
            raise ReplayError("%s: missing (poses.txt needs the sequence's own Tr)" % calib_path)
        tr = None
        with open(calib_path, encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("Tr:"):
                    values = parse_finite_numbers(line[3:], 12)
                    if values is None:
                        raise ReplayError("%s: the Tr: line must hold 12 finite numbers" % calib_path)
                    tr = rows34(values)
                    break
        if tr is None:
            raise ReplayError("%s: no Tr: line (velodyne to camera-0 calibration)" % calib_path)
        tr_inv = rigid_inverse(tr)
        poses = []
        with open(poses_path, encoding="utf-8", errors="replace") as f:
            for number, line in enumerate(f, 1):
                if not line.strip():
                    continue
                values = parse_finite_numbers(line, 12)
                if values is None:
                    raise ReplayError(
                        "%s: line %d is not a pose of 12 finite numbers" % (poses_path, number))
                poses.append(rigid_product(rigid_product(tr_inv, rows34(values)), tr))
        if self.scans and len(poses) < self.scans[-1] + 1:
            raise ReplayError("%s: %d poses, but scans go up to %d"
                              % (poses_path, len(poses), self.scans[-1]))
        return poses

    def _read_times(self):
        times_path = os.path.join(self.directory, "times.txt")
        if not os.path.exists(times_path):
            return None
        times = []
        with open(times_path, encoding="utf-8", errors="replace") as f:
            for number, line in enumerate(f, 1):
                if not line.strip():
                    continue
                values = parse_finite_numbers(line, 1)
                if values is None:
                    raise ReplayError("%s: line %d is not one finite number" % (times_path, number))
                times.append(values[0])
        return times

    def pose(self, scan):
        if self.poses is None:
            return [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
        return self.poses[scan]

    def time(self, scan):
        if self.times is not None and scan < len(self.times):
            return self.times[scan]
        return 0.1 * scan

    def check_scan_file(self, scan):
        """Size checks by stat only (cheap for a whole sequence); returns the point count."""
        path = self.scan_path(scan)
        if not self.has_scan(scan):
            raise ReplayError("%s: no such scan in the sequence" % path)
        size = os.path.getsize(path)
        if size % 16 != 0:
            raise ReplayError("%s: size %d bytes is not a multiple of 16 "
                              "(float32 x, y, z, remission per point)" % (path, size))
        return size // 16

    def check_label_file(self, scan, points):
        path = self.label_path(scan)
        size = os.path.getsize(path)
        if size % 4 != 0 or size // 4 != points:
            raise ReplayError("%s: %d bytes hold %d labels, but the scan has %d points"
                              % (path, size, size // 4, points))

    def read_scan(self, scan):
        path = self.scan_path(scan)
        try:
            with open(path, "rb") as f:
                body = f.read()
        except OSError as e:
            raise ReplayError("%s: cannot read (%s)" % (path, e.strerror or e))
        if len(body) % 16 != 0:
            raise ReplayError("%s: size %d bytes is not a multiple of 16 "
                              "(float32 x, y, z, remission per point)" % (path, len(body)))
        return body

    def read_classes(self, scan, points):
        """Semantic class ids (lower 16 bits of each uint32 label)."""
        path = self.label_path(scan)
        try:
            raw = np.fromfile(path, dtype="<u4")
        except OSError as e:
            raise ReplayError("%s: cannot read (%s)" % (path, e.strerror or e))
        if os.path.getsize(path) % 4 != 0 or raw.size != points:
            raise ReplayError("%s: %d bytes hold %d labels, but the scan has %d points"
                              % (path, os.path.getsize(path), raw.size, points))
        return (raw & 0xFFFF).astype(np.uint16)


# ----------------------------------------------------------------------------------------------
# Scoring (ALGORITHM 5), the same arithmetic as terragrid's SegmentationMetrics.

def _ratio(num, den):
    return num / den if den else 0.0


class SegmentationMetrics:
    def __init__(self):
        self.tp = self.fp = self.fn = self.tn = 0
        self.scans = 0
        self.precision_sum = 0.0
        self.recall_sum = 0.0
        self.ground = np.zeros(65536, dtype=np.int64)    # per class: predicted ground
        self.obstacle = np.zeros(65536, dtype=np.int64)  # per class: predicted obstacle

    def add_scan(self, labels, classes):
        labels = np.asarray(labels, dtype=np.uint8)
        classes = np.asarray(classes, dtype=np.uint16)
        if labels.shape != classes.shape:
            raise ValueError("%d labels for %d classes" % (labels.size, classes.size))
        bad = labels > LABEL_OUTLIER
        if bad.any():
            raise ValueError("label code %d is not one of 0-3" % int(labels[bad][0]))
        pred_ground = (labels == LABEL_GROUND) | (labels == LABEL_OUTLIER)
        pred_obstacle = labels == LABEL_OBSTACLE  # unclassified points are in neither
        gt_ground = np.isin(classes, GROUND_CLASSES)
        gt_nonground = ~gt_ground & ~np.isin(classes, EXCLUDED_CLASSES)
        tp = int(np.count_nonzero(gt_ground & pred_ground))
        fn = int(np.count_nonzero(gt_ground & pred_obstacle))
        fp = int(np.count_nonzero(gt_nonground & pred_ground))
        tn = int(np.count_nonzero(gt_nonground & pred_obstacle))
        self.tp += tp
        self.fp += fp
        self.fn += fn
        self.tn += tn
        self.scans += 1
        self.precision_sum += _ratio(tp, tp + fp)
        self.recall_sum += _ratio(tp, tp + fn)
        self.ground += np.bincount(classes[pred_ground], minlength=65536)
        self.obstacle += np.bincount(classes[pred_obstacle], minlength=65536)

    def precision(self):
        return _ratio(self.tp, self.tp + self.fp)

    def recall(self):
        return _ratio(self.tp, self.tp + self.fn)

    def f1(self):
        return _ratio(2 * self.tp, 2 * self.tp + self.fp + self.fn)

    def accuracy(self):
        return _ratio(self.tp + self.tn, self.tp + self.fp + self.fn + self.tn)

    def iou_ground(self):
        return _ratio(self.tp, self.tp + self.fp + self.fn)

    def per_scan_precision(self):
        return _ratio(self.precision_sum, self.scans)

    def per_scan_recall(self):
        return _ratio(self.recall_sum, self.scans)

    def per_class(self):
        """{class id: (ground, obstacle)} for every class seen among counted points."""
        seen = np.nonzero(self.ground + self.obstacle)[0]
        return {int(c): (int(self.ground[c]), int(self.obstacle[c])) for c in seen}


def result_object(sequence, frames, evaluated, metrics, seg_ms):
    per_class = {}
    for c, (g, o) in sorted(metrics.per_class().items()):
        per_class[str(c)] = {"name": class_name(c), "ground": g, "obstacle": o, "total": g + o}
    return {
        "sequence": sequence,
        "frames": frames,
        "evaluated": evaluated,
        "tp": metrics.tp, "fp": metrics.fp, "fn": metrics.fn, "tn": metrics.tn,
        "precision": metrics.precision(),
        "recall": metrics.recall(),
        "f1": metrics.f1(),
        "accuracy": metrics.accuracy(),
        "iou_ground": metrics.iou_ground(),
        "per_scan_precision": metrics.per_scan_precision(),
        "per_scan_recall": metrics.per_scan_recall(),
        "per_class": per_class,
        "timing_ms": timing_summary(seg_ms),
    }


def format_table(result):
    """The readable table, line for line the one terragrid-eval prints."""
    t = result["timing_ms"]
    out = [
        "%s: %s, %d scans processed, %d scored" % (PROG, result["sequence"],
                                                   len(result["frames"]),
                                                   len(result["evaluated"])),
        "  precision %.4f  recall %.4f  F1 %.4f  accuracy %.4f  IoU_ground %.4f" % (
            result["precision"], result["recall"], result["f1"], result["accuracy"],
            result["iou_ground"]),
        "  TP %d  FP %d  FN %d  TN %d  (pooled over the scored scans)" % (
            result["tp"], result["fp"], result["fn"], result["tn"]),
        "  per scan (Patchwork++ protocol): precision %.4f  recall %.4f" % (
            result["per_scan_precision"], result["per_scan_recall"]),
        "  segmentation ms per scan (server): median %.2f  p90 %.2f  max %.2f" % (
            t["median"], t["p90"], t["max"]),
        "  %-20s %9s %10s %10s" % ("class", "ground%", "obstacle%", "points"),
    ]
    for row in result["per_class"].values():
        total = row["total"]
        out.append("  %-20s %9.2f %10.2f %10d" % (
            row["name"], 100.0 * _ratio(row["ground"], total),
            100.0 * _ratio(row["obstacle"], total), total))
    return "\n".join(out)


# ----------------------------------------------------------------------------------------------

def parse_args(argv):
    p = argparse.ArgumentParser(
        prog="kitti_replay.py",
        description="Replay a SemanticKITTI sequence into terragrid-server and score the labels.")
    replay_posting.add_arguments(p)
    p.add_argument("--sequence", required=True, metavar="DIR",
                   help="SemanticKITTI sequence folder (velodyne/, labels/, poses.txt, calib.txt, times.txt)")
    p.add_argument("--frames", metavar="LIST",
                   help="scans to replay in this order, e.g. 0-2 or 9-3,2-0 (default: all)")
    p.add_argument("--eval", metavar="LIST", dest="eval_list",
                   help="which replayed scans are scored (default: every replayed scan with labels)")
    p.add_argument("--evaluate", action="store_true",
                   help="ask for the labels and score them against labels/")
    replay_posting.add_output_arguments(p, "times.txt")
    args = p.parse_args(argv)
    replay_posting.check_arguments(p, args)
    return args


def plan(args, sequence):
    """The frames to replay, the set to score, and the point count of every frame (checked)."""
    try:
        frames = parse_frame_list(args.frames) if args.frames is not None else list(sequence.scans)
    except ValueError as e:
        raise ReplayError("--frames: %s" % e)
    if not frames:
        raise ReplayError("%s: no scans to replay" % sequence.directory)
    points = {}
    for scan in frames:
        if scan not in points:
            points[scan] = sequence.check_scan_file(scan)
            if sequence.poses is not None and scan >= len(sequence.poses):
                raise ReplayError("%s: no pose for scan %d"
                                  % (os.path.join(sequence.directory, "poses.txt"), scan))
    # Which scans are scored, listed as terragrid-eval lists them: --eval as written, else
    # every replayed scan with labels, once, in the order first replayed.
    if args.eval_list is not None:
        if not args.evaluate:
            raise ReplayError("--eval needs --evaluate")
        try:
            evaluated = parse_frame_list(args.eval_list)
        except ValueError as e:
            raise ReplayError("--eval: %s" % e)
        replayed = set(frames)
        for scan in evaluated:
            if scan not in replayed:
                raise ReplayError("--eval: scan %d is not in --frames" % scan)
            if not sequence.has_labels(scan):
                raise ReplayError("%s: missing (needed by --eval)" % sequence.label_path(scan))
    elif args.evaluate:
        evaluated = []
        for scan in frames:
            if sequence.has_labels(scan) and scan not in evaluated:
                evaluated.append(scan)
    else:
        evaluated = []
    for scan in sorted(set(evaluated)):
        sequence.check_label_file(scan, points[scan])
    return frames, evaluated, points


def replay(args, out=sys.stdout, err=sys.stderr):
    replay_posting.check_labels_out(args)
    sequence = KittiSequence(args.sequence)
    frames, planned_eval, points = plan(args, sequence)
    to_score = set(planned_eval)
    # A scan replayed more than once is scored at its last replay (as terragrid-eval does).
    last_index = {scan: k for k, scan in enumerate(frames)}
    metrics = SegmentationMetrics()
    scored = set()

    def scan_at(k, scan):
        body = sequence.read_scan(scan)
        if len(body) // 16 != points[scan]:
            raise ReplayError("%s: changed size while replaying" % sequence.scan_path(scan))
        return body, points[scan], sequence.time(scan), sequence.pose(scan)

    def score(k, scan, labels):
        if scan in to_score and last_index[scan] == k:
            classes = sequence.read_classes(scan, points[scan])
            try:
                metrics.add_scan(np.frombuffer(labels, dtype=np.uint8), classes)
            except ValueError as e:
                raise ReplayError("scan %d: the server's labels: %s" % (scan, e))
            scored.add(scan)

    processed, seg_ms, interrupted = replay_posting.post_scans(
        PROG, args, frames, scan_at, want_labels=args.evaluate, on_labels=score, err=err)
    if args.evaluate:
        evaluated = [scan for scan in planned_eval if scan in scored]
        result = result_object(sequence.directory, processed, evaluated, metrics, seg_ms)
        if args.json:
            out.write(json.dumps(result) + "\n")
        else:
            out.write(format_table(result) + "\n")
    else:
        replay_posting.write_summary(args, {"sequence": sequence.directory}, processed, seg_ms,
                                     out)
    out.flush()
    return 130 if interrupted else 0


def main(argv=None):
    return replay_posting.run(PROG, replay, parse_args(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    sys.exit(main())
