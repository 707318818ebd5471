"""A real terragrid-server for the Python tests: started with --port 0, its URL read from the
line it prints on stdout, fed KITTI-format scans with their poses, stopped with SIGTERM. Its
stdout and stderr are kept for tests that check what it prints."""

import json
import os
import re
import subprocess
import tempfile
import time
import urllib.request

import numpy as np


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


class LiveServer:
    def __init__(self, binary, *args):
        self.binary, self.args = binary, list(args)
        self.requests = 0  # requests this object sent

    def __enter__(self):
        self.stderr_file = tempfile.TemporaryFile(mode="w+")
        self.proc = subprocess.Popen([self.binary, "--port", "0", *self.args],
                                     stdout=subprocess.PIPE, stderr=self.stderr_file, text=True)
        self.first_line = self.proc.stdout.readline()
        m = re.search(r"http://[\d.]+:\d+", self.first_line)
        if not m:
            self.proc.kill()
            raise RuntimeError("no URL from the server: %r" % self.first_line)
        self.url = m.group(0)
        return self

    def stop(self):
        """SIGTERM; returns (exit status, rest of stdout, all of stderr)."""
        self.proc.terminate()
        rest = self.proc.stdout.read()
        status = self.proc.wait(timeout=60)
        self.stderr_file.seek(0)
        return status, rest, self.stderr_file.read()

    def __exit__(self, *exc):
        if self.proc.poll() is None:
            self.stop()

    def get(self, path):
        self.requests += 1
        with urllib.request.urlopen(self.url + path, timeout=60) as r:
            return r.read(), dict(r.headers)

    def post_scans(self, sequence, count):
        tr = matrices(os.path.join(sequence, "calib.txt"), "Tr:")[0]
        poses = matrices(os.path.join(sequence, "poses.txt"))
        for i in range(count):
            pose = np.linalg.inv(tr) @ poses[i] @ tr
            with open(os.path.join(sequence, "velodyne", "%06d.bin" % i), "rb") as f:
                body = f.read()
            query = ",".join("%.17g" % v for v in pose.reshape(-1))
            req = urllib.request.Request(self.url + "/api/v1/scans?pose=" + query, data=body,
                                         headers={"Content-Type": "application/octet-stream"})
            self.requests += 1
            with urllib.request.urlopen(req, timeout=120) as r:
                r.read()
        for _ in range(600):
            status = json.loads(self.get("/api/v1/status")[0])
            if status["scans_processed"] >= count:
                return status
            time.sleep(0.05)
        raise RuntimeError("the server did not process the scans")


def pick_sequence(sequence, fallback):
    """The KITTI sequence when it is there, else the simulated drive, else None."""
    for s in (sequence, fallback):
        if s and os.path.isdir(os.path.join(s, "velodyne")):
            return s
    return None
