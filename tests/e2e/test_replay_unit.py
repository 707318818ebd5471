#!/usr/bin/python3
"""Unit tests of scripts/kitti_replay.py without terragrid-server: scan lists, poses, the file
checks, the scoring on a hand-built case, and the HTTP behaviour (retries, errors, exit codes)
against a small scripted HTTP server on loopback.

  /usr/bin/python3 tests/e2e/test_replay_unit.py [-v]
"""

import http.server
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import unittest
import urllib.parse

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
REPLAY = os.path.join(REPO, "scripts", "kitti_replay.py")
sys.path.insert(0, os.path.join(REPO, "scripts"))
import kitti_replay as kr  # noqa: E402


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rot_z(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def write_sequence(root, scans=3, points=50, labels=True, poses=True, seed=1):
    """A small SemanticKITTI-shaped sequence; returns (dir, {scan: xyzi}, {scan: raw labels})."""
    rng = np.random.default_rng(seed)
    os.makedirs(os.path.join(root, "velodyne"))
    if labels:
        os.makedirs(os.path.join(root, "labels"))
    clouds, raws = {}, {}
    for s in range(scans):
        xyzi = rng.uniform(-20, 20, size=(points + s, 4)).astype(np.float32)
        xyzi.tofile(os.path.join(root, "velodyne", "%06d.bin" % s))
        clouds[s] = xyzi
        if labels:
            classes = rng.choice([0, 1, 10, 40, 44, 48, 50, 70, 72, 252], size=points + s)
            instances = rng.integers(0, 5, size=points + s)
            raw = (instances.astype(np.uint32) << 16) | classes.astype(np.uint32)
            raw.astype("<u4").tofile(os.path.join(root, "labels", "%06d.label" % s))
            raws[s] = raw
    if poses:
        tr = np.hstack([rot_z(90) @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]),
                        [[0.1], [-0.2], [0.3]]])
        with open(os.path.join(root, "calib.txt"), "w") as f:
            f.write("P0: " + " ".join(["0"] * 12) + "\n")
            f.write("Tr: " + " ".join("%.12e" % v for v in tr.ravel()) + "\n")
        with open(os.path.join(root, "poses.txt"), "w") as f:
            for s in range(scans):
                p = np.hstack([rot_z(5 * s), [[s * 0.8], [0.1 * s], [0.0]]])
                f.write(" ".join("%.6e" % v for v in p.ravel()) + "\n")
    with open(os.path.join(root, "times.txt"), "w") as f:
        for s in range(scans):
            f.write("%.6e\n" % (0.1 * s))
    return root, clouds, raws


def run_replay(*args, env=None):
    proc = subprocess.run([sys.executable, REPLAY, *args], capture_output=True, text=True,
                          timeout=120, env=env)
    return proc.returncode, proc.stdout, proc.stderr


class FrameListTest(unittest.TestCase):
    def test_ranges_run_up_and_down_in_the_order_written(self):
        self.assertEqual(kr.parse_frame_list("9-3,2-0"), [9, 8, 7, 6, 5, 4, 3, 2, 1, 0])
        self.assertEqual(kr.parse_frame_list("0-2"), [0, 1, 2])
        self.assertEqual(kr.parse_frame_list("5,7,9"), [5, 7, 9])
        self.assertEqual(kr.parse_frame_list("4-4"), [4])

    def test_malformed_lists_are_rejected_naming_the_item(self):
        for bad in ["", "1,,2", "a", "1-2-3", "-1", "1-", "3,x-4", " 1"]:
            with self.assertRaises(ValueError, msg=bad):
                kr.parse_frame_list(bad)
        with self.assertRaisesRegex(ValueError, "'x-4'"):
            kr.parse_frame_list("3,x-4")


class PoseTest(unittest.TestCase):
    def test_world_pose_is_inv_tr_times_p_times_tr(self):
        with tempfile.TemporaryDirectory() as tmp:
            root, _, _ = write_sequence(os.path.join(tmp, "seq"))
            seq = kr.KittiSequence(root)
            tr = np.eye(4)
            with open(os.path.join(root, "calib.txt")) as f:
                line = [l for l in f if l.startswith("Tr:")][0]
            tr[:3, :] = np.array([float(v) for v in line[3:].split()]).reshape(3, 4)
            with open(os.path.join(root, "poses.txt")) as f:
                cams = [np.vstack([np.array([float(v) for v in l.split()]).reshape(3, 4),
                                   [0, 0, 0, 1]]) for l in f]
            for s in range(3):
                expected = np.linalg.inv(tr) @ cams[s] @ tr
                got = np.vstack([np.array(seq.pose(s)), [0, 0, 0, 1]])
                np.testing.assert_allclose(got, expected, atol=1e-9)
            # The query carries 16 numbers that read back exactly.
            numbers = [float(v) for v in kr.pose_query(seq.pose(2)).split(",")]
            self.assertEqual(len(numbers), 16)
            self.assertEqual(numbers[:12], [x for row in seq.pose(2) for x in row])
            self.assertEqual(numbers[12:], [0.0, 0.0, 0.0, 1.0])

    def test_without_poses_every_scan_gets_the_identity(self):
        with tempfile.TemporaryDirectory() as tmp:
            root, _, _ = write_sequence(os.path.join(tmp, "seq"), poses=False)
            seq = kr.KittiSequence(root)
            self.assertEqual(seq.pose(1), [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0],
                                           [0.0, 0.0, 1.0, 0.0]])

    def test_the_shared_sequence_matches_terragrid_s_eigen_poses_closely(self):
        shared = os.environ.get("TERRAGRID_SEQUENCE") or os.path.join(
            REPO, "..", "shared", "data", "semantickitti", "sequences", "00")
        if not os.path.isdir(shared):
            self.skipTest("shared KITTI data absent: %s" % shared)
        seq = kr.KittiSequence(shared)
        p1 = np.array(seq.pose(1))
        # Scan 1 of sequence 00: the car moved ~0.86 m forward (+x in the LiDAR frame).
        self.assertAlmostEqual(p1[0, 3], 0.85876775941849792, places=12)
        np.testing.assert_allclose(p1[:, :3].T @ p1[:, :3], np.eye(3), atol=1e-6)


class FileCheckTest(unittest.TestCase):
    """Broken files are found before anything is sent: exit 1 naming the file, even with no
    server listening (a connection attempt would be exit 2)."""

    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.root, _, _ = write_sequence(os.path.join(self.tmp.name, "seq"))
        self.url = "http://127.0.0.1:%d" % free_port()

    def tearDown(self):
        self.tmp.cleanup()

    def assertBroken(self, path_part, *extra):
        code, out, err = run_replay("--url", self.url, "--sequence", self.root, "--rate", "0",
                                    "--evaluate", *extra)
        self.assertEqual(code, 1, err)
        self.assertIn(path_part, err)
        self.assertEqual(len(err.strip().splitlines()), 1, err)
        self.assertEqual(out, "")

    def test_a_truncated_bin_is_named(self):
        path = os.path.join(self.root, "velodyne", "000001.bin")
        with open(path, "r+b") as f:
            f.truncate(os.path.getsize(path) - 5)
        self.assertBroken("000001.bin")

    def test_a_label_file_with_the_wrong_count_is_named(self):
        path = os.path.join(self.root, "labels", "000002.label")
        with open(path, "r+b") as f:
            f.truncate(os.path.getsize(path) - 4)
        self.assertBroken("000002.label")

    def test_a_pose_line_with_eleven_numbers_is_named(self):
        path = os.path.join(self.root, "poses.txt")
        lines = open(path).read().splitlines()
        lines[1] = " ".join(lines[1].split()[:11])
        open(path, "w").write("\n".join(lines) + "\n")
        self.assertBroken("poses.txt: line 2")

    def test_a_pose_that_is_not_finite_is_named(self):
        path = os.path.join(self.root, "poses.txt")
        lines = open(path).read().splitlines()
        lines[0] = " ".join(["nan"] + lines[0].split()[1:])
        open(path, "w").write("\n".join(lines) + "\n")
        self.assertBroken("poses.txt: line 1")

    def test_poses_without_calibration_are_refused(self):
        os.remove(os.path.join(self.root, "calib.txt"))
        self.assertBroken("calib.txt")

    def test_a_missing_scan_is_named(self):
        self.assertBroken("000007.bin", "--frames", "0,7")

    def test_bad_scan_lists_are_refused(self):
        self.assertBroken("--frames", "--frames", "0-x")
        self.assertBroken("--eval: scan 2 is not in --frames", "--frames", "0-1", "--eval", "2")

    def test_not_a_sequence(self):
        self.assertBroken("no velodyne/", "--sequence", self.tmp.name)


class ScoringTest(unittest.TestCase):
    """ALGORITHM 5 on a case counted by hand."""

    def test_pooled_and_per_scan_figures(self):
        m = kr.SegmentationMetrics()
        # scan A: 40/1 TP, 40/2 FN, 40/3 TP (outlier = ground), 48/1 TP, 10/1 FP, 10/2 TN,
        # 50/2 TN, 70/1 excluded, 0/2 excluded, 1/1 excluded, 72/0 not counted, 252/2 TN.
        m.add_scan(np.array([1, 2, 3, 1, 1, 2, 2, 1, 2, 1, 0, 2], np.uint8),
                   np.array([40, 40, 40, 48, 10, 10, 50, 70, 0, 1, 72, 252], np.uint16))
        # scan B: no predicted ground: its precision is 0 (0/0), recall 0.
        m.add_scan(np.array([2, 2], np.uint8), np.array([40, 10], np.uint16))
        self.assertEqual((m.tp, m.fp, m.fn, m.tn), (3, 1, 2, 4))
        self.assertAlmostEqual(m.precision(), 0.75)
        self.assertAlmostEqual(m.recall(), 0.6)
        self.assertAlmostEqual(m.f1(), 2 / 3)
        self.assertAlmostEqual(m.accuracy(), 0.7)
        self.assertAlmostEqual(m.iou_ground(), 0.5)
        self.assertAlmostEqual(m.per_scan_precision(), 0.375)
        self.assertAlmostEqual(m.per_scan_recall(), 0.375)
        self.assertEqual(m.per_class(), {0: (0, 1), 1: (1, 0), 10: (1, 2), 40: (2, 2),
                                         48: (1, 0), 50: (0, 1), 70: (1, 0), 252: (0, 1)})

    def test_result_object_keys_and_table(self):
        m = kr.SegmentationMetrics()
        m.add_scan(np.array([1, 2], np.uint8), np.array([40, 50], np.uint16))
        r = kr.result_object("seq", [0, 1], [1], m, [3.0, 1.0, 2.0])
        for key in ["sequence", "frames", "evaluated", "tp", "fp", "fn", "tn", "precision",
                    "recall", "f1", "accuracy", "iou_ground", "per_scan_precision",
                    "per_scan_recall", "per_class", "timing_ms"]:
            self.assertIn(key, r)
        self.assertEqual(r["per_class"]["40"], {"name": "road", "ground": 1, "obstacle": 0,
                                                "total": 1})
        # terragrid-eval's percentiles: linear between closest ranks.
        self.assertEqual(r["timing_ms"], {"median": 2.0, "p90": 2.8, "max": 3.0})
        self.assertEqual(kr.timing_summary([4.0, 1.0])["median"], 2.5)
        table = kr.format_table(r)
        self.assertIn("building", table)
        self.assertIn("100.00", table)
        self.assertIn("TP 1  FP 0  FN 0  TN 1", table)

    def test_empty_metrics_are_zero_not_a_division_error(self):
        m = kr.SegmentationMetrics()
        self.assertEqual((m.precision(), m.recall(), m.f1(), m.iou_ground(),
                          m.per_scan_precision()), (0.0, 0.0, 0.0, 0.0, 0.0))
        self.assertEqual(kr.timing_summary([]), {"median": 0.0, "p90": 0.0, "max": 0.0})

    def test_label_codes_beyond_3_are_an_error(self):
        with self.assertRaises(ValueError):
            kr.SegmentationMetrics().add_scan(np.array([4], np.uint8), np.array([40], np.uint16))


class ScriptedServer:
    """A loopback HTTP server whose answers to POST /api/v1/scans the test scripts: each entry
    of `script` is a function (handler, query, body) → None after answering."""

    def __init__(self, script):
        self.script = list(script)
        self.requests = []
        outer = self

        class Handler(http.server.BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *a):
                pass

            def do_POST(self):
                length = int(self.headers.get("Content-Length", "0"))
                body = self.rfile.read(length)
                url = urllib.parse.urlsplit(self.path)
                query = urllib.parse.parse_qs(url.query)
                outer.requests.append({"path": url.path, "query": query, "body": body,
                                       "headers": dict(self.headers)})
                answer = outer.script.pop(0) if len(outer.script) > 1 else outer.script[0]
                answer(self, query, body)

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = "http://127.0.0.1:%d" % self.httpd.server_address[1]
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.httpd.shutdown()
        self.httpd.server_close()


def send(handler, status, body=b"", headers=None, ctype="application/json"):
    handler.send_response(status)
    handler.send_header("Content-Type", ctype)
    handler.send_header("Content-Length", str(len(body)))
    for k, v in (headers or {}).items():
        handler.send_header(k, v)
    handler.end_headers()
    handler.wfile.write(body)


def rule_labels(body):
    """The scripted server's "segmentation": ground below z = 0, obstacle above, every 7th
    point unclassified."""
    xyzi = np.frombuffer(body, dtype="<f4").reshape(-1, 4)
    labels = np.where(xyzi[:, 2] < 0, 1, 2).astype(np.uint8)
    labels[::7] = 0
    return labels


def answer_labels(handler, query, body):
    send(handler, 200, rule_labels(body).tobytes(),
         {"X-Scan": "1", "X-Segmentation-Ms": "4.5", "X-Total-Ms": "6.0"},
         "application/octet-stream")


def answer_busy(handler, query, body):
    send(handler, 503, json.dumps({"error": {"code": "busy", "message": "ingest queue full"}})
         .encode(), {"Retry-After": "0"})


def answer_error(status, code, message):
    def answer(handler, query, body):
        send(handler, status, json.dumps({"error": {"code": code, "message": message}}).encode())
    return answer


class HttpBehaviourTest(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.root, self.clouds, self.raws = write_sequence(os.path.join(self.tmp.name, "seq"))

    def tearDown(self):
        self.tmp.cleanup()

    def test_scans_go_out_as_specified_and_are_scored(self):
        with ScriptedServer([answer_labels]) as srv:
            code, out, err = run_replay("--url", srv.url, "--sequence", self.root, "--frames",
                                        "2-0", "--rate", "0", "--evaluate", "--json",
                                        "--token", "s3cret")
        self.assertEqual(code, 0, err)
        self.assertEqual(len(srv.requests), 3)
        seq = kr.KittiSequence(self.root)
        for req, scan in zip(srv.requests, [2, 1, 0]):
            self.assertEqual(req["path"], "/api/v1/scans")
            self.assertEqual(req["query"]["fields"], ["xyzi"])
            self.assertEqual(float(req["query"]["stamp"][0]), seq.time(scan))
            pose = [float(v) for v in req["query"]["pose"][0].split(",")]
            self.assertEqual(pose, [x for row in seq.pose(scan) for x in row] + [0, 0, 0, 1])
            self.assertEqual(req["body"], self.clouds[scan].tobytes())
            self.assertEqual(req["headers"]["Authorization"], "Bearer s3cret")
            self.assertEqual(req["headers"]["Accept"], "application/octet-stream")
        result = json.loads(out)
        self.assertEqual(result["frames"], [2, 1, 0])
        self.assertEqual(result["evaluated"], [2, 1, 0])
        expected = kr.SegmentationMetrics()
        for scan in [2, 1, 0]:
            expected.add_scan(rule_labels(self.clouds[scan].tobytes()),
                              (self.raws[scan] & 0xFFFF).astype(np.uint16))
        self.assertEqual([result[k] for k in ("tp", "fp", "fn", "tn")],
                         [expected.tp, expected.fp, expected.fn, expected.tn])
        self.assertGreater(result["tp"] + result["fp"] + result["fn"] + result["tn"], 0)
        self.assertEqual(result["timing_ms"], {"median": 4.5, "p90": 4.5, "max": 4.5})

    def test_eval_list_scores_only_those_scans(self):
        with ScriptedServer([answer_labels]) as srv:
            code, out, err = run_replay("--url", srv.url, "--sequence", self.root, "--frames",
                                        "0-2", "--eval", "1", "--rate", "0", "--evaluate",
                                        "--json")
        self.assertEqual(code, 0, err)
        result = json.loads(out)
        self.assertEqual((result["frames"], result["evaluated"]), ([0, 1, 2], [1]))

    def test_a_scan_replayed_twice_is_scored_at_its_last_replay(self):
        calls = []

        def first_all_obstacle(handler, query, body):
            calls.append(1)
            labels = rule_labels(body) if len(calls) > 1 else np.full(len(body) // 16, 2, np.uint8)
            send(handler, 200, labels.tobytes(), ctype="application/octet-stream")
        with ScriptedServer([first_all_obstacle]) as srv:
            code, out, err = run_replay("--url", srv.url, "--sequence", self.root, "--frames",
                                        "1,1", "--rate", "0", "--evaluate", "--json")
        self.assertEqual(code, 0, err)
        result = json.loads(out)
        self.assertEqual((result["frames"], result["evaluated"]), ([1, 1], [1]))
        expected = kr.SegmentationMetrics()
        expected.add_scan(rule_labels(self.clouds[1].tobytes()),
                          (self.raws[1] & 0xFFFF).astype(np.uint16))
        self.assertEqual((result["tp"], result["tn"]), (expected.tp, expected.tn))
        self.assertGreater(result["tp"], 0)

    def test_busy_server_is_retried_after_retry_after(self):
        with ScriptedServer([answer_busy, answer_busy, answer_labels]) as srv:
            code, out, err = run_replay("--url", srv.url, "--sequence", self.root, "--frames",
                                        "0", "--rate", "0", "--evaluate", "--json")
            self.assertEqual(code, 0, err)
            self.assertEqual(len(srv.requests), 3)
            self.assertEqual(srv.requests[0]["body"], srv.requests[2]["body"])

    def test_a_server_that_stays_busy_is_given_up_on(self):
        with ScriptedServer([answer_busy]) as srv:
            code, out, err = run_replay("--url", srv.url, "--sequence", self.root, "--rate", "0")
            self.assertEqual(code, 1)
            self.assertEqual(len(srv.requests), kr.MAX_BUSY_TRIES)
            self.assertIn("scan 0", err)
            self.assertIn("busy", err)

    def test_an_error_answer_prints_the_server_message_and_scan(self):
        with ScriptedServer([answer_labels, answer_error(400, "bad_pose", "pose is not rigid")]) as srv:
            code, out, err = run_replay("--url", srv.url, "--sequence", self.root, "--rate", "0",
                                        "--quiet")
        self.assertEqual(code, 1)
        self.assertIn("scan 1", err)
        self.assertIn("400 bad_pose: pose is not rigid", err)
        self.assertEqual(len(srv.requests), 2)  # nothing after the error

    def test_wrong_label_count_from_the_server_is_an_error(self):
        def short(handler, query, body):
            send(handler, 200, b"\x01\x02", ctype="application/octet-stream")
        with ScriptedServer([short]) as srv:
            code, out, err = run_replay("--url", srv.url, "--sequence", self.root, "--rate", "0",
                                        "--evaluate")
        self.assertEqual(code, 1)
        self.assertIn("2 labels for 50 points", err)

    def test_connection_refused_is_one_line_and_exit_2(self):
        url = "http://127.0.0.1:%d" % free_port()
        code, out, err = run_replay("--url", url, "--sequence", self.root, "--evaluate")
        self.assertEqual(code, 2)
        self.assertEqual(len(err.strip().splitlines()), 1, err)
        self.assertIn(url, err)
        self.assertEqual(out, "")

    def test_ctrl_c_prints_what_was_scored_so_far(self):
        import signal
        with ScriptedServer([answer_labels]) as srv:
            # times.txt gaps of 0.1 s at --rate 0.02: a scan every 5 s; interrupt after the first.
            proc = subprocess.Popen(
                [sys.executable, REPLAY, "--url", srv.url, "--sequence", self.root, "--rate",
                 "0.02", "--evaluate", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
            deadline = time.monotonic() + 30
            while not srv.requests and time.monotonic() < deadline:
                time.sleep(0.02)
            time.sleep(0.2)
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=30)
        self.assertEqual(proc.returncode, 130, err)
        self.assertIn("interrupted after 1 of 3 scans", err)
        result = json.loads(out)
        self.assertEqual((result["frames"], result["evaluated"]), ([0], [0]))
        expected = kr.SegmentationMetrics()
        expected.add_scan(rule_labels(self.clouds[0].tobytes()),
                          (self.raws[0] & 0xFFFF).astype(np.uint16))
        self.assertEqual(result["tp"], expected.tp)

    def test_rate_paces_by_times_txt(self):
        # times.txt: 0, 0.1, 0.2 s. At --rate 0.5 three scans take at least 0.4 s (a lower bound:
        # sleeping never ends early).
        with ScriptedServer([answer_labels]) as srv:
            start = time.monotonic()
            code, _, err = run_replay("--url", srv.url, "--sequence", self.root, "--rate", "0.5")
            elapsed = time.monotonic() - start
        self.assertEqual(code, 0, err)
        self.assertGreaterEqual(elapsed, 0.4)


if __name__ == "__main__":
    runner = unittest.TextTestRunner(verbosity=2)
    result = runner.run(unittest.defaultTestLoader.loadTestsFromModule(sys.modules[__name__]))
    failed = len(result.failures) + len(result.errors)
    print("%d passed, %d failed, %d skipped" % (result.testsRun - failed - len(result.skipped),
                                                failed, len(result.skipped)))
    sys.exit(1 if failed else 0)
