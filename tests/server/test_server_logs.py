#!/usr/bin/python3
"""What terragrid-server prints, against a real server on a free loopback port: stdout carries
only the "listening on" line; stderr one access line per request and one line per scan (and a
start and a stop line), nothing stray (no OctoMap " done.", no reader chatter); server.log_level
warn keeps only the failed requests, debug adds the query strings.

  /usr/bin/python3 tests/server/test_server_logs.py --server build/bin/terragrid-server \\
      --sequence ../shared/data/semantickitti/sequences/00 --fallback-sequence build/test_drive/urban

Exit 0 all passed, 1 a failure, 77 skipped (no sequence at all).
"""

import os
import re
import sys
import unittest
import urllib.error

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from live_server import LiveServer, TestOptions, run_tests  # noqa: E402

OPTS = TestOptions()
LINE = re.compile(r"^terragrid-server: \d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z (.*)$")


def session(*args):
    """Scans 0-2 and a fixed set of GETs (one of them a 404); returns what the server printed."""
    with LiveServer(OPTS.server, *args) as s:
        s.post_scans(OPTS.sequence, 3)
        for path in ("/api/v1/status", "/api/v1/octree.bt", "/api/v1/octree.ot",
                     "/api/v1/terrain/tiles/20/0/0.png?encoding=gray16", "/api/v1/path", "/"):
            s.get(path)
        try:
            s.get("/api/v1/no-such-route")
        except urllib.error.HTTPError as e:
            assert e.code == 404
        status, stdout_rest, stderr = s.stop()
        return s, status, s.first_line + stdout_rest, stderr


class ServerLogTest(unittest.TestCase):
    def parsed(self, stderr):
        lines = stderr.splitlines()
        bodies = []
        for line in lines:
            m = LINE.match(line)
            self.assertIsNotNone(m, "a stray line on stderr: %r" % line)
            bodies.append(m.group(1))
        return bodies

    def test_info_logs_every_request_and_scan_on_stderr_and_nothing_else_on_stdout(self):
        s, status, stdout, stderr = session()
        self.assertEqual(status, 0)
        self.assertEqual(stdout.splitlines(), ["terragrid-server listening on " + s.url])
        bodies = self.parsed(stderr)
        access = [b for b in bodies if b.startswith("access ")]
        scans = [b for b in bodies if b.startswith("scan ")]
        self.assertEqual(len(access), s.requests, "\n".join(access))
        self.assertEqual(len(scans), 3)
        for n, line in enumerate(scans):
            self.assertRegex(line, r"^scan %d: \d+ points, \d+ ground, \d+ obstacle, " % n)
        self.assertTrue(any(re.match(r"access 127\.0\.0\.1 GET /api/v1/no-such-route 404 \d+ B "
                                     r"\d+\.\d ms$", a) for a in access), access)
        self.assertTrue(any(re.match(r"access 127\.0\.0\.1 POST /api/v1/scans 200 ", a)
                            for a in access), access)
        # The query is left out at info (a pose has 16 numbers).
        self.assertFalse(any("?" in a for a in access))
        others = [b for b in bodies if not b.startswith(("access ", "scan "))]
        self.assertEqual(len(others), 4, others)  # the background slice, listening, signal, stopped
        self.assertTrue(others[0].startswith("background threads (octree-worker, map-keeper) ask "
                                             "for a 20 ms slice"), others)
        self.assertTrue(others[1].startswith("listening on "))
        self.assertTrue(others[-1].startswith("stopped"), others)

    def test_warn_keeps_only_failed_requests(self):
        _, status, _, stderr = session("--set", "server.log_level=warn")
        self.assertEqual(status, 0)
        bodies = self.parsed(stderr)
        self.assertEqual(len(bodies), 1, bodies)
        self.assertIn(" 404 ", bodies[0])

    def test_debug_adds_the_query(self):
        _, _, _, stderr = session("--set", "server.log_level=debug")
        self.assertIn("GET /api/v1/terrain/tiles/20/0/0.png?encoding=gray16 200", stderr)

    def test_a_bad_level_is_refused_naming_the_key(self):
        import subprocess
        p = subprocess.run([OPTS.server, "--port", "0", "--set", "server.log_level=loud"],
                           capture_output=True, text=True, timeout=60)
        self.assertEqual(p.returncode, 2)
        self.assertIn("server.log_level", p.stderr)
        self.assertEqual(p.stdout, "")


if __name__ == "__main__":
    sys.exit(run_tests(OPTS))
