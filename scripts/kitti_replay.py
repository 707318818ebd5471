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
import http.client
import json
import math
import os
import socket
import sys
import time
import urllib.parse

import numpy as np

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

MAX_BUSY_TRIES = 10  # 503 answers in a row before giving up on a scan


class ReplayError(Exception):
    """A problem that ends the replay with a one-line message and an exit code."""

    def __init__(self, message, code=1):
        super().__init__(message)
        self.code = code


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


def pose_query(m):
    """The 16 row-major numbers, shortest round-trip text (the server reads them exactly)."""
    flat = [x for row in m for x in row] + [0.0, 0.0, 0.0, 1.0]
    return ",".join(repr(float(x)) for x in flat)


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


def percentile(values, q):
    """Linear interpolation between closest ranks, as terragrid-eval (0 for an empty list)."""
    if not values:
        return 0.0
    v = sorted(values)
    pos = q * (len(v) - 1.0)
    lo = int(pos)
    hi = min(lo + 1, len(v) - 1)
    return v[lo] + (pos - lo) * (v[hi] - v[lo])


def timing_summary(values):
    """median, p90 and max in ms of the server's segmentation time per scan."""
    return {"median": percentile(values, 0.5), "p90": percentile(values, 0.9),
            "max": max(values) if values else 0.0}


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
# HTTP.

class ServerClient:
    def __init__(self, url, token=None, timeout=60.0):
        parsed = urllib.parse.urlsplit(url)
        if parsed.scheme not in ("http", "https") or not parsed.hostname:
            raise ReplayError("--url %s: expected http://HOST:PORT" % url)
        self.url = url.rstrip("/")
        self.scheme = parsed.scheme
        self.host = parsed.hostname
        try:
            self.port = parsed.port
        except ValueError:
            raise ReplayError("--url %s: bad port" % url)
        self.prefix = parsed.path.rstrip("/")
        self.token = token
        self.timeout = timeout
        self.conn = None

    def _connect(self):
        cls = http.client.HTTPSConnection if self.scheme == "https" else http.client.HTTPConnection
        self.conn = cls(self.host, self.port, timeout=self.timeout)

    def close(self):
        if self.conn is not None:
            self.conn.close()
            self.conn = None

    def request(self, method, path, body=None, headers=None):
        """One request on a kept-alive connection; (status, headers, body). A connection that
        the server closed between requests is reopened once; an unreachable server is exit 2."""
        headers = dict(headers or {})
        if self.token:
            headers["Authorization"] = "Bearer " + self.token
        for attempt in (1, 2):
            if self.conn is None:
                self._connect()
            try:
                self.conn.request(method, self.prefix + path, body=body, headers=headers)
                response = self.conn.getresponse()
                data = response.read()
                if response.getheader("Connection", "").lower() == "close":
                    self.close()
                return response.status, response, data
            except (http.client.RemoteDisconnected, BrokenPipeError, ConnectionResetError) as e:
                self.close()
                if attempt == 2:
                    raise ReplayError("%s: the server closed the connection (%s)"
                                      % (self.url, e.__class__.__name__), code=2)
            except ConnectionRefusedError:
                self.close()
                raise ReplayError("cannot connect to %s: connection refused "
                                  "(is terragrid-server running?)" % self.url, code=2)
            except socket.timeout:
                self.close()
                raise ReplayError("%s: no answer within %.0f s" % (self.url, self.timeout), code=2)
            except OSError as e:
                self.close()
                raise ReplayError("cannot connect to %s: %s" % (self.url, e.strerror or e), code=2)
        raise AssertionError("unreachable")


def error_message(status, response, data):
    """The server's {"error": {"code", "message"}}, or the start of whatever it sent."""
    try:
        err = json.loads(data.decode("utf-8"))["error"]
        return "%d %s: %s" % (status, err.get("code", ""), err.get("message", ""))
    except (ValueError, KeyError, TypeError, AttributeError, UnicodeDecodeError):
        text = data[:200].decode("utf-8", "replace").strip()
        return "%d %s%s" % (status, response.reason, (": " + text) if text else "")


def header_float(response, name):
    value = response.getheader(name)
    if value is None:
        return None
    try:
        v = float(value)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def post_scan(client, scan, body, stamp, pose, want_labels, sleep=time.sleep):
    """POSTs one scan; retries 503 after Retry-After. Returns (labels or None, seg ms, total ms)."""
    query = urllib.parse.urlencode({"fields": "xyzi", "stamp": repr(float(stamp)),
                                    "pose": pose_query(pose)}, safe=",")
    headers = {"Content-Type": "application/octet-stream",
               "Accept": "application/octet-stream" if want_labels else "application/json"}
    for attempt in range(1, MAX_BUSY_TRIES + 1):
        status, response, data = client.request("POST", "/api/v1/scans?" + query, body, headers)
        if status == 503:
            if attempt == MAX_BUSY_TRIES:
                raise ReplayError("scan %d: server still busy after %d tries (%s)"
                                  % (scan, MAX_BUSY_TRIES, error_message(status, response, data)))
            wait = header_float(response, "Retry-After")
            sleep(min(max(wait if wait is not None else 1.0, 0.05), 30.0))
            continue
        if status >= 400:
            raise ReplayError("scan %d: %s" % (scan, error_message(status, response, data)))
        if status != 200:
            raise ReplayError("scan %d: unexpected answer %d %s" % (scan, status, response.reason))
        seg_ms = header_float(response, "X-Segmentation-Ms")
        total_ms = header_float(response, "X-Total-Ms")
        if want_labels:
            return data, seg_ms, total_ms
        try:
            answer = json.loads(data.decode("utf-8"))
        except (ValueError, UnicodeDecodeError):
            answer = {}
        if seg_ms is None and isinstance(answer, dict):
            seg_ms = _find_number(answer, ("segmentation_ms", "segmentation"))
        if total_ms is None and isinstance(answer, dict):
            total_ms = _find_number(answer, ("total_ms", "total"))
        return None, seg_ms, total_ms
    raise AssertionError("unreachable")


def _find_number(obj, names):
    for name in names:
        v = obj.get(name)
        if isinstance(v, (int, float)):
            return float(v)
    for v in obj.values():
        if isinstance(v, dict):
            found = _find_number(v, names)
            if found is not None:
                return found
    return None


# ----------------------------------------------------------------------------------------------
# Progress on stderr: one updating line on a terminal, plain lines (at most one a second)
# otherwise.

class Progress:
    def __init__(self, total, stream=sys.stderr, enabled=True):
        self.total = total
        self.stream = stream
        self.enabled = enabled
        self.tty = enabled and hasattr(stream, "isatty") and stream.isatty()
        self.start = time.monotonic()
        self.last_print = 0.0
        self.done = 0
        self.seg_ms = []
        self.total_ms = []
        self.shown = False

    def update(self, scan, seg_ms, total_ms):
        self.done += 1
        if seg_ms is not None:
            self.seg_ms.append(seg_ms)
        if total_ms is not None:
            self.total_ms.append(total_ms)
        if not self.enabled:
            return
        now = time.monotonic()
        final = self.done == self.total
        if not final and now - self.last_print < (0.1 if self.tty else 1.0):
            return
        self.last_print = now
        elapsed = max(now - self.start, 1e-9)
        rate = self.done / elapsed
        eta = (self.total - self.done) / rate if rate > 0 else 0.0
        mean = lambda v: "%.1f" % (sum(v) / len(v)) if v else "?"
        line = ("%d/%d scans (last %06d)  %.1f scans/s  server ms/scan: segmentation %s, "
                "total %s  ETA %s" % (self.done, self.total, scan, rate, mean(self.seg_ms),
                                      mean(self.total_ms), _duration(eta)))
        if self.tty:
            self.stream.write("\r\x1b[K" + line)
            if final:
                self.stream.write("\n")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
        self.shown = True

    def finish(self):
        if self.tty and self.shown and self.done != self.total:
            self.stream.write("\n")
            self.stream.flush()


def _duration(seconds):
    seconds = int(round(seconds))
    if seconds < 60:
        return "%ds" % seconds
    if seconds < 3600:
        return "%dm%02ds" % divmod(seconds, 60)
    h, rest = divmod(seconds, 3600)
    return "%dh%02dm" % (h, rest // 60)


# ----------------------------------------------------------------------------------------------

def parse_args(argv):
    p = argparse.ArgumentParser(
        prog="kitti_replay.py",
        description="Replay a SemanticKITTI sequence into terragrid-server and score the labels.")
    p.add_argument("--url", required=True, help="server, e.g. http://127.0.0.1:8080")
    p.add_argument("--sequence", required=True, metavar="DIR",
                   help="SemanticKITTI sequence folder (velodyne/, labels/, poses.txt, calib.txt, times.txt)")
    p.add_argument("--frames", metavar="LIST",
                   help="scans to replay in this order, e.g. 0-2 or 9-3,2-0 (default: all)")
    p.add_argument("--eval", metavar="LIST", dest="eval_list",
                   help="which replayed scans are scored (default: every replayed scan with labels)")
    p.add_argument("--rate", type=float, default=1.0, metavar="R",
                   help="playback speed as a multiple of times.txt (2: twice as fast; 0: as fast "
                        "as the server answers; default 1)")
    p.add_argument("--evaluate", action="store_true",
                   help="ask for the labels and score them against labels/")
    p.add_argument("--labels-out", metavar="DIR",
                   help="write the server's labels, DIR/NNNNNN.label, one byte per point (as "
                        "terragrid-eval --predictions-out)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--token", metavar="T", default=os.environ.get("TERRAGRID_TOKEN") or None,
                   help="bearer token (default: $TERRAGRID_TOKEN)")
    p.add_argument("--timeout", type=float, default=60.0, metavar="S",
                   help="seconds to wait for an answer (default 60)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    args = p.parse_args(argv)
    if not math.isfinite(args.rate) or args.rate < 0:
        p.error("--rate must be a finite number >= 0")
    if not math.isfinite(args.timeout) or args.timeout <= 0:
        p.error("--timeout must be > 0")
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


def write_labels(directory, scan, labels):
    try:
        with open(os.path.join(directory, "%06d.label" % scan), "wb") as f:
            f.write(labels)
    except OSError as e:
        raise ReplayError("--labels-out %s: cannot write (%s)" % (directory, e.strerror or e))


def replay(args, out=sys.stdout, err=sys.stderr):
    labels_out = getattr(args, "labels_out", None)
    if labels_out is not None and not os.path.isdir(labels_out):
        raise ReplayError("--labels-out %s: not a folder" % labels_out)
    sequence = KittiSequence(args.sequence)
    frames, planned_eval, points = plan(args, sequence)
    to_score = set(planned_eval)
    # A scan replayed more than once is scored at its last replay (as terragrid-eval does).
    last_index = {scan: k for k, scan in enumerate(frames)}
    client = ServerClient(args.url, args.token, args.timeout)
    metrics = SegmentationMetrics()
    processed, scored, seg_ms = [], set(), []
    progress = Progress(len(frames), err, enabled=not args.quiet)
    interrupted = False
    try:
        for k, scan in enumerate(frames):
            if args.rate > 0 and k > 0:
                # Pace by the recorded gap (absolute: a range may run down), never catching up.
                gap = abs(sequence.time(scan) - sequence.time(frames[k - 1])) / args.rate
                delay = last_send + gap - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            last_send = time.monotonic()
            body = sequence.read_scan(scan)
            if len(body) // 16 != points[scan]:
                raise ReplayError("%s: changed size while replaying" % sequence.scan_path(scan))
            labels, ms, total_ms = post_scan(client, scan, body, sequence.time(scan),
                                             sequence.pose(scan),
                                             args.evaluate or labels_out is not None)
            processed.append(scan)
            if ms is not None:
                seg_ms.append(ms)
            if labels is not None:
                if len(labels) != points[scan]:
                    raise ReplayError("scan %d: the server sent %d labels for %d points"
                                      % (scan, len(labels), points[scan]))
                if labels_out is not None:
                    write_labels(labels_out, scan, labels)
                if scan in to_score and last_index[scan] == k:
                    classes = sequence.read_classes(scan, points[scan])
                    try:
                        metrics.add_scan(np.frombuffer(labels, dtype=np.uint8), classes)
                    except ValueError as e:
                        raise ReplayError("scan %d: the server's labels: %s" % (scan, e))
                    scored.add(scan)
            progress.update(scan, ms, total_ms)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        progress.finish()
        client.close()

    if interrupted:
        err.write("%s: interrupted after %d of %d scans\n" % (PROG, len(processed), len(frames)))
    if args.evaluate:
        evaluated = [scan for scan in planned_eval if scan in scored]
        result = result_object(sequence.directory, processed, evaluated, metrics, seg_ms)
        if args.json:
            out.write(json.dumps(result) + "\n")
        else:
            out.write(format_table(result) + "\n")
    else:
        summary = {"sequence": sequence.directory, "frames": processed,
                   "timing_ms": timing_summary(seg_ms)}
        if args.json:
            out.write(json.dumps(summary) + "\n")
        else:
            t = summary["timing_ms"]
            out.write("replayed %d scans; segmentation per scan (server) median %.2f ms, "
                      "p90 %.2f ms, max %.2f ms\n" % (len(processed), t["median"], t["p90"],
                                                      t["max"]))
    out.flush()
    return 130 if interrupted else 0


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return replay(args)
    except ReplayError as e:
        sys.stderr.write("%s: %s\n" % (PROG, e))
        return e.code
    except KeyboardInterrupt:
        sys.stderr.write("%s: interrupted\n" % PROG)
        return 130


if __name__ == "__main__":
    sys.exit(main())
