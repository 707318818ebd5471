#!/usr/bin/python3
"""End to end: a real terragrid-server on a free loopback port, scripts/kitti_replay.py
streaming the shared KITTI scans (or, without them, the simulated test drive) into it over real
HTTP, and terragrid-eval run on the same frames: the counts must be identical. Also the token,
a stopped server and a broken sequence.

  /usr/bin/python3 tests/e2e/test_replay_e2e.py --server build/bin/terragrid-server \
      --eval build/bin/terragrid-eval --sequence ../shared/data/semantickitti/sequences/00

Exit 0 all passed, 1 a failure, 77 skipped (neither the shared data nor the simulated drive).
"""

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import unittest
import urllib.request

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
REPLAY = os.path.join(REPO, "scripts", "kitti_replay.py")
sys.path.insert(0, os.path.join(REPO, "tests", "server"))
from live_server import LiveServer, TestOptions, run_tests  # noqa: E402
OPTS = TestOptions()  # the command line, set by run_tests


def Server(*extra_args):
    """terragrid-server --port 0 in its own temporary folder (tests/server/live_server.py)."""
    return LiveServer(OPTS.server, *extra_args, workdir=True)


def replay(url, *args, sequence=None):
    proc = subprocess.run([sys.executable, REPLAY, "--url", url, "--sequence",
                           sequence or OPTS.sequence, "--rate", "0", *args],
                          capture_output=True, text=True, timeout=600)
    return proc.returncode, proc.stdout, proc.stderr


def evaluate(*args):
    proc = subprocess.run([OPTS.eval, "--sequence", OPTS.sequence, "--json", *args],
                          capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        raise AssertionError("terragrid-eval %s failed: %s" % (" ".join(args), proc.stderr))
    return json.loads(proc.stdout)


COUNT_KEYS = ("frames", "evaluated", "tp", "fp", "fn", "tn", "precision", "recall", "f1",
              "accuracy", "iou_ground", "per_scan_precision", "per_scan_recall", "per_class")


class ReplayMatchesEvalTest(unittest.TestCase):
    """The server's labels, scored by the replay client, give terragrid-eval's counts."""

    def compare(self, *frame_args):
        expected = evaluate(*frame_args)
        with Server() as server:
            code, out, err = replay(server.url, "--evaluate", "--json", *frame_args)
            self.assertEqual(code, 0, err)
            got = json.loads(out)
            status = server.get_json("/api/v1/status")
        for key in COUNT_KEYS:
            self.assertEqual(got[key], expected[key], "%s differs for %s" % (key, frame_args))
        self.assertGreater(got["tp"], 100000)  # real scans scored, not an empty comparison
        self.assertEqual(status.get("scans_processed"), len(expected["frames"]))
        for key in ("median", "p90", "max"):
            self.assertGreater(got["timing_ms"][key], 0.0)
        return got

    def test_cold_start_frames_0_to_2(self):
        got = self.compare("--frames", "0-2")
        self.assertEqual(got["evaluated"], [0, 1, 2])

    def test_warm_start_9_down_to_0_scoring_2_to_0(self):
        got = self.compare("--frames", "9-0", "--eval", "2-0")
        self.assertEqual(got["frames"], list(range(9, -1, -1)))

    def test_readable_table_has_the_same_figures(self):
        expected = evaluate("--frames", "0")
        with Server() as server:
            code, out, err = replay(server.url, "--evaluate", "--frames", "0")
        self.assertEqual(code, 0, err)
        self.assertIn("TP %d  FP %d  FN %d  TN %d" % (expected["tp"], expected["fp"],
                                                      expected["fn"], expected["tn"]), out)
        self.assertIn("F1 %.4f" % expected["f1"], out)
        self.assertIn("road", out)


class ScoringMatchesEvalTest(unittest.TestCase):
    """The client's scoring alone: a scripted server answers every scan with the labels that
    terragrid-eval wrote for it (--predictions-out); the client must score them to the same
    figures. Isolates scoring from segmentation."""

    def test_eval_predictions_scored_by_the_client(self):
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        from test_replay_unit import ScriptedServer, send
        with tempfile.TemporaryDirectory() as pred:
            expected = evaluate("--frames", "9-0", "--eval", "2-0", "--predictions-out", pred)
            scans = {}
            for s in range(10):
                with open(os.path.join(OPTS.sequence, "velodyne", "%06d.bin" % s), "rb") as f:
                    scans[f.read()] = s

            def answer(handler, query, body):
                with open(os.path.join(pred, "%06d.label" % scans[body]), "rb") as f:
                    send(handler, 200, f.read(), {"X-Segmentation-Ms": "1.5"},
                         "application/octet-stream")
            with ScriptedServer([answer]) as srv:
                code, out, err = replay(srv.url, "--frames", "9-0", "--eval", "2-0",
                                        "--evaluate", "--json")
        self.assertEqual(code, 0, err)
        got = json.loads(out)
        for key in COUNT_KEYS:
            self.assertEqual(got[key], expected[key], key)
        self.assertEqual(got["timing_ms"], {"median": 1.5, "p90": 1.5, "max": 1.5})


class TokenTest(unittest.TestCase):
    def test_a_server_with_a_token_refuses_scans_without_it(self):
        with Server("--set", "server.api_token=secret") as server:
            code, out, err = replay(server.url, "--frames", "0-1", "--evaluate", "--json")
            self.assertEqual(code, 1, err)
            self.assertIn("401", err)
            self.assertIn("scan 0", err)
            self.assertEqual(out, "")
            self.assertEqual(server.get_json("/api/v1/status").get("scans_processed"), 0)

            code, out, err = replay(server.url, "--frames", "0-1", "--token", "wrong")
            self.assertEqual(code, 1, err)
            self.assertIn("401", err)

            code, out, err = replay(server.url, "--frames", "0-1", "--evaluate", "--json",
                                    "--token", "secret")
            self.assertEqual(code, 0, err)
            self.assertEqual(json.loads(out)["evaluated"], [0, 1])
            self.assertEqual(server.get_json("/api/v1/status").get("scans_processed"), 2)


class FailureTest(unittest.TestCase):
    def test_a_stopped_server_is_exit_2_with_one_line(self):
        with Server() as server:
            url = server.url
        code, out, err = replay(url, "--frames", "0-2", "--evaluate")
        self.assertEqual(code, 2, err)
        self.assertEqual(len(err.strip().splitlines()), 1, err)
        self.assertIn(url, err)
        self.assertEqual(out, "")

    def test_a_broken_sequence_is_exit_1_naming_the_file(self):
        with tempfile.TemporaryDirectory() as tmp:
            seq = os.path.join(tmp, "00")
            os.makedirs(os.path.join(seq, "velodyne"))
            os.makedirs(os.path.join(seq, "labels"))
            for name in ("calib.txt", "poses.txt", "times.txt"):
                shutil.copy(os.path.join(OPTS.sequence, name), seq)
            for s in range(3):
                shutil.copy(os.path.join(OPTS.sequence, "velodyne", "%06d.bin" % s),
                            os.path.join(seq, "velodyne"))
                shutil.copy(os.path.join(OPTS.sequence, "labels", "%06d.label" % s),
                            os.path.join(seq, "labels"))
            broken = os.path.join(seq, "velodyne", "000001.bin")
            os.chmod(broken, 0o644)
            with open(broken, "r+b") as f:
                f.truncate(os.path.getsize(broken) - 7)
            with Server() as server:
                code, out, err = replay(server.url, "--evaluate", sequence=seq)
                status = server.get_json("/api/v1/status")
            self.assertEqual(code, 1, err)
            self.assertIn(broken, err)
            self.assertIn("multiple of 16", err)
            # Checked before anything was sent: the server saw no scan.
            self.assertEqual(status.get("scans_processed"), 0)


class DemoTest(unittest.TestCase):
    """scripts/demo.sh (without setup, on this build): starts the server, replays, prints the
    metrics and working URLs, keeps serving until Ctrl-C, then stops the server."""

    def test_demo_prints_metrics_and_urls_that_answer_then_stops_on_ctrl_c(self):
        import signal
        build = os.path.dirname(os.path.dirname(OPTS.server))
        expected = evaluate("--frames", "0-2")
        # The demo's server keeps its map in BUILD/demo/data (the default store): left from an
        # earlier run, it starts warm and its labels are not terragrid-eval's cold ones (a second
        # ctest in the same build failed here every time).
        shutil.rmtree(os.path.join(build, "demo", "data"), ignore_errors=True)
        proc = subprocess.Popen(
            [os.path.join(REPO, "scripts", "demo.sh"), "--no-setup", "--build", build, "--port",
             "0", "--frames", "0-2", "--rate", "0", "--sequence", OPTS.sequence],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
        out, urls = "", {}
        try:
            while "press Ctrl-C" not in out:
                line = proc.stdout.readline()
                if not line:
                    break
                out += line
            self.assertIn("press Ctrl-C", out)
            self.assertIn("TP %d  FP %d  FN %d  TN %d" % (expected["tp"], expected["fp"],
                                                          expected["fn"], expected["tn"]), out)
            urls = dict(re.findall(r"^  (viewer|tile|heightmap|octree)\s+(http://\S+)$", out,
                                   re.M))
            self.assertEqual(set(urls), {"viewer", "tile", "heightmap", "octree"}, out)
            for name in ("tile", "heightmap"):
                with urllib.request.urlopen(urls[name], timeout=30) as r:
                    self.assertEqual(r.read(8), b"\x89PNG\r\n\x1a\n", name)
            with urllib.request.urlopen(urls["octree"], timeout=30) as r:
                self.assertTrue(r.read(64).startswith(b"# Octomap OcTree binary file"))
            with urllib.request.urlopen(urls["viewer"], timeout=30) as r:
                self.assertEqual(r.status, 200)
        finally:
            os.killpg(proc.pid, signal.SIGINT)
            rest, _ = proc.communicate(timeout=60)
        self.assertIn("server stopped", rest)
        self.assertIn("viewer", urls)
        with self.assertRaises(OSError):
            urllib.request.urlopen(urls["viewer"], timeout=5)

    def test_demo_without_the_sample_drives_a_simulated_street_and_says_so(self):
        # A clone without ../shared: the demo still serves a live map, from terragrid-sim.
        import signal
        build = os.path.dirname(os.path.dirname(OPTS.server))
        env = dict(os.environ, TERRAGRID_SHARED_DIR="/nonexistent")
        proc = subprocess.Popen(
            [os.path.join(REPO, "scripts", "demo.sh"), "--no-setup", "--build", build, "--port",
             "0", "--rate", "0", "--sim-scans", "4"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
            env=env)
        out = ""
        try:
            while "press Ctrl-C" not in out:
                line = proc.stdout.readline()
                if not line:
                    break
                out += line
            self.assertIn("press Ctrl-C", out)
            self.assertIn("the KITTI sample is not at /nonexistent/", out)
            self.assertIn("simulated", out)
            self.assertIn("4 scans processed", out)
            urls = dict(re.findall(r"^  (tile|status)\s+(http://\S+)$", out, re.M))
            with urllib.request.urlopen(urls["status"], timeout=30) as r:
                self.assertEqual(json.loads(r.read())["scans_processed"], 4)
            with urllib.request.urlopen(urls["tile"], timeout=30) as r:
                png = r.read()
            self.assertEqual(png[:8], b"\x89PNG\r\n\x1a\n")
            from PIL import Image
            import io
            alpha = Image.open(io.BytesIO(png)).convert("RGBA").getchannel("A")
            self.assertGreater(sum(1 for a in alpha.getdata() if a > 0), 1000, "a live map")
        finally:
            os.killpg(proc.pid, signal.SIGINT)
            rest, _ = proc.communicate(timeout=60)
        self.assertIn("server stopped", rest)

    def test_demo_sim_rejects_an_unknown_scene(self):
        proc = subprocess.run([os.path.join(REPO, "scripts", "demo.sh"), "--no-setup",
                               "--sim", "moon"], capture_output=True, text=True, timeout=60)
        self.assertEqual(proc.returncode, 1)
        self.assertIn("no scene 'moon'", proc.stderr)
        self.assertIn("urban", proc.stderr)

    def test_demo_without_the_data_says_so(self):
        proc = subprocess.run([os.path.join(REPO, "scripts", "demo.sh"), "--no-setup",
                               "--sequence", "/nonexistent/sequences/00"],
                              capture_output=True, text=True, timeout=60)
        self.assertEqual(proc.returncode, 1)
        self.assertIn("/nonexistent/sequences/00", proc.stderr)
        self.assertIn("not there", proc.stderr)


if __name__ == "__main__":
    # Without the shared KITTI sequence the simulated drive (--fallback-sequence) stands in.
    sys.exit(run_tests(OPTS, arguments=[("--eval", {"required": True, "type": os.path.abspath})]))
