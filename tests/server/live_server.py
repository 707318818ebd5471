"""A real terragrid-server for the Python tests: started with --port 0, its URL read from the
line it prints on stdout, fed KITTI-format scans with their poses, stopped with SIGTERM. Its
stdout and stderr are kept for tests that check what it prints. Also the command line every
live-server test takes (run_tests) and the HTTP helpers they share, so that each test says only
what it checks."""

import argparse
import json
import os
import re
import select
import socket
import subprocess
import sys
import tempfile
import time
import unittest
import urllib.error
import urllib.request

import numpy as np

SKIP = 77  # ctest SKIP_RETURN_CODE of the live-server tests


def matrices(path, prefix=None):
    out = []
    with open(path) as f:
        for line in f:
            if prefix and not line.startswith(prefix):
                continue
            v = [float(x) for x in (line[len(prefix):] if prefix else line).split()]
            if len(v) == 12:
                out.append(np.vstack([np.array(v).reshape(3, 4), [0, 0, 0, 1]]))
    return out


def sequence_scans(sequence, count, shift=(0.0, 0.0)):
    """[(sensor pose 4x4, scan bytes)] of the first `count` scans of a KITTI-layout folder, the
    poses as kitti_replay.py sends them (Tr⁻¹ P Tr), moved by `shift` metres in x and y."""
    tr = matrices(os.path.join(sequence, "calib.txt"), "Tr:")[0]
    poses = matrices(os.path.join(sequence, "poses.txt"))
    out = []
    for i in range(min(count, len(poses))):
        pose = np.linalg.inv(tr) @ poses[i] @ tr
        pose[0, 3] += shift[0]
        pose[1, 3] += shift[1]
        with open(os.path.join(sequence, "velodyne", "%06d.bin" % i), "rb") as f:
            out.append((pose, f.read()))
    return out


def pose_query(pose):
    """The pose= value of a 4x4 (or 3x4) matrix, every double exactly."""
    return ",".join("%.17g" % v for v in np.asarray(pose).reshape(-1))


def http_request(url, body=None, headers=None, method=None, timeout=120):
    """(status, headers, body) of one request; 4xx/5xx answers are returned, not raised."""
    req = urllib.request.Request(url, data=body, headers=headers or {}, method=method)
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        with e:
            return e.code, dict(e.headers), e.read()


def unused_url():
    """http://127.0.0.1:PORT of a port nothing listens on (bound once, then freed)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return "http://127.0.0.1:%d" % s.getsockname()[1]


class LiveServer:
    """terragrid-server --port 0 ARGS... as a context manager. workdir=True runs it in a
    temporary folder of its own (removed at the stop), for tests of files it writes."""

    def __init__(self, binary, *args, workdir=False, start_timeout=60):
        self.binary = os.path.abspath(binary) if os.sep in binary else binary
        self.args = list(args)
        self.workdir, self.start_timeout = workdir, start_timeout
        self.requests = 0  # requests this object sent
        self.proc = None
        self.stopped = None  # what stop() returned

    def __enter__(self):
        self.dir = tempfile.TemporaryDirectory(prefix="terragrid-live-") if self.workdir else None
        self.stderr_file = tempfile.TemporaryFile(mode="w+")
        # The store is on by default; a test that does not ask for one says so (no shared data/,
        # no map left by an earlier run).
        store = [] if any("store.enabled" in a for a in self.args) else ["--set", "store.enabled=false"]
        self.proc = subprocess.Popen([self.binary, "--port", "0", *self.args, *store],
                                     cwd=self.dir.name if self.dir else None,
                                     stdout=subprocess.PIPE, stderr=self.stderr_file, text=True)
        ready, _, _ = select.select([self.proc.stdout], [], [], self.start_timeout)
        self.first_line = self.proc.stdout.readline() if ready else ""
        m = re.search(r"http://[\d.]+:\d+", self.first_line)
        if not m:
            _, _, err = self.stop()
            raise RuntimeError("no URL from the server within %g s: %r %s"
                               % (self.start_timeout, self.first_line, err[-2000:]))
        self.url = m.group(0)
        return self

    def stop(self):
        """SIGTERM (SIGKILL after 60 s); returns (exit status, rest of stdout, all of stderr).
        Closes what it opened; a second call returns the first call's answer."""
        if self.stopped is not None:
            return self.stopped
        if self.proc.poll() is None:
            self.proc.terminate()
        rest = self.proc.stdout.read()
        try:
            status = self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            status = self.proc.wait()
        self.proc.stdout.close()
        self.stderr_file.seek(0)
        err = self.stderr_file.read()
        self.stderr_file.close()
        if self.dir:
            self.dir.cleanup()
        self.stopped = (status, rest, err)
        return self.stopped

    def __exit__(self, *exc):
        self.stop()

    def get(self, path):
        """(body, headers) of a GET; a 4xx/5xx raises urllib's HTTPError."""
        self.requests += 1
        with urllib.request.urlopen(self.url + path, timeout=60) as r:
            return r.read(), dict(r.headers)

    def get_json(self, path):
        return json.loads(self.get(path)[0])

    def request(self, path, body=None, headers=None, method=None):
        """(status, headers, body); 4xx/5xx answers are returned, not raised."""
        self.requests += 1
        return http_request(self.url + path, body, headers, method)

    def error(self, path):
        """(status, parsed JSON error body or None) of a GET that may fail."""
        status, _, body = self.request(path)
        if status == 200:
            return 200, None
        return status, json.loads(body or b"{}")

    def height_at(self, x, y):
        """GET /terrain/height at map (x, y): its JSON, {"known": False} for the 404 of an
        unknown cell; any other answer is an AssertionError."""
        status, _, body = self.request("/api/v1/terrain/height?x=%.6f&y=%.6f" % (x, y))
        if status == 404:
            return {"known": False}
        if status != 200:
            raise AssertionError("/terrain/height: %d %s" % (status, body[:200]))
        return json.loads(body)

    def post_scan(self, pose, body, query="", labels=False):
        """POST /scans?pose=...&QUERY; (status, headers, body). labels=True asks for the label
        bytes (Accept: application/octet-stream) instead of the JSON summary."""
        headers = {"Content-Type": "application/octet-stream"}
        if labels:
            headers["Accept"] = "application/octet-stream"
        return self.request("/api/v1/scans?pose=" + pose_query(pose) + query, body, headers)

    def wait_for_scans(self, count, seconds=60.0):
        """/status once `count` scans are processed (the labels are answered before the counters
        are updated)."""
        deadline = time.monotonic() + seconds
        while True:
            status = self.get_json("/api/v1/status")
            if status["scans_processed"] >= count:
                return status
            if time.monotonic() > deadline:
                raise RuntimeError("the server processed %d of %d scans in %g s"
                                   % (status["scans_processed"], count, seconds))
            time.sleep(0.05)

    def wait_for_octree(self, count, seconds=60.0):
        """/status once `count` scans are processed and the octree has taken them all in."""
        deadline = time.monotonic() + seconds
        while True:
            s = self.get_json("/api/v1/status")
            if (s["scans_processed"] >= count and s["octree_lag_scans"] == 0
                    and s["octree_queue_depth"] == 0):
                return s
            if time.monotonic() > deadline:
                raise RuntimeError("the octree did not catch up with %d scans in %g s"
                                   % (count, seconds))
            time.sleep(0.05)

    def post_scans(self, sequence, count):
        for pose, body in sequence_scans(sequence, count):
            status, _, data = self.post_scan(pose, body)
            if status != 200:
                raise RuntimeError("scan refused: %d %s" % (status, data[:200]))
        return self.wait_for_scans(count, 30.0)


def pick_sequence(sequence, fallback):
    """The KITTI sequence when it is there, else the simulated drive, else None."""
    for s in (sequence, fallback):
        if s and os.path.isdir(os.path.join(s, "velodyne")):
            return s
    return None


class TestOptions(argparse.Namespace):
    """The command line of a live-server test (filled by run_tests): server, sequence (KITTI or
    the simulated drive, whichever is there) and what the test adds."""


def run_tests(options, missing_status=SKIP, require=None, arguments=()):
    """main() of a live-server test: --server BIN --sequence DIR [--fallback-sequence DIR] plus
    `arguments` ([(flag, argparse keywords)]) parsed into `options`; the test module's unittest
    cases run with the rest of the command line. No sequence at all: exit `missing_status`
    (77 = skipped). `require(options)` may name what else is missing (exit `missing_status`).
    Exit 0 all passed, 1 a failure (or no server binary)."""
    p = argparse.ArgumentParser()
    p.add_argument("--server", required=True)
    p.add_argument("--sequence", default="")
    p.add_argument("--fallback-sequence", default="")
    for flag, keywords in arguments:
        p.add_argument(flag, **keywords)
    _, rest = p.parse_known_args(namespace=options)
    options.server = os.path.abspath(options.server)
    if not os.access(options.server, os.X_OK):
        print("FAILED: %s is not an executable" % options.server)
        return 1
    given = options.sequence
    options.sequence = pick_sequence(options.sequence, options.fallback_sequence)
    if options.sequence is None:
        print("no scans: neither the KITTI sequence (%s) nor the simulated drive (%s) is there"
              % (given, options.fallback_sequence))
        return missing_status
    missing = require(options) if require else None
    if missing:
        print(missing)
        return missing_status
    print("scans from %s" % options.sequence)
    sys.stdout.flush()
    result = unittest.main(module="__main__", argv=[sys.argv[0]] + rest, exit=False,
                           verbosity=2).result
    return 0 if result.wasSuccessful() else 1
