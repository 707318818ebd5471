"""What every replay client posts with (kitti_replay.py, bag_replay.py): the command-line flags
they share (--url, --rate, --labels-out, --json, --token, --timeout, --quiet), the HTTP client
(kept-alive connection, 503 retries after Retry-After, the server's error answers, exit 2 when
it cannot be reached), the posting loop (paced by the recorded stamps, the label count checked,
--labels-out written, progress on stderr, Ctrl-C ends it cleanly), and the summary line.
Standard library only."""

import http.client
import json
import math
import os
import socket
import sys
import time
import urllib.parse

MAX_BUSY_TRIES = 10  # 503 answers in a row before giving up on a scan

class ReplayError(Exception):
    """A problem that ends the replay with a one-line message and an exit code."""

    def __init__(self, message, code=1):
        super().__init__(message)
        self.code = code


def pose_query(m):
    """The 16 row-major numbers, shortest round-trip text (the server reads them exactly)."""
    flat = [x for row in m for x in row] + [0.0, 0.0, 0.0, 1.0]
    return ",".join(repr(float(x)) for x in flat)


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


def write_labels(directory, scan, labels):
    try:
        with open(os.path.join(directory, "%06d.label" % scan), "wb") as f:
            f.write(labels)
    except OSError as e:
        raise ReplayError("--labels-out %s: cannot write (%s)" % (directory, e.strerror or e))


# ----------------------------------------------------------------------------------------------
# The flags every replay client takes, and the loop that posts its scans.

def add_arguments(parser):
    """--url first; the rest after the client's own flags (call add_output_arguments)."""
    parser.add_argument("--url", required=True, help="server, e.g. http://127.0.0.1:8080")


def add_output_arguments(parser, stamps="the recorded stamps"):
    parser.add_argument("--rate", type=float, default=1.0, metavar="R",
                        help="playback speed as a multiple of %s (2: twice as fast; 0: as fast "
                             "as the server answers; default 1)" % stamps)
    parser.add_argument("--labels-out", metavar="DIR",
                        help="write the server's labels, DIR/NNNNNN.label, one byte per point "
                             "(as terragrid-eval --predictions-out)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--token", metavar="T", default=os.environ.get("TERRAGRID_TOKEN") or None,
                        help="bearer token (default: $TERRAGRID_TOKEN)")
    parser.add_argument("--timeout", type=float, default=60.0, metavar="S",
                        help="seconds to wait for an answer (default 60)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def check_arguments(parser, args):
    if not math.isfinite(args.rate) or args.rate < 0:
        parser.error("--rate must be a finite number >= 0")
    if not math.isfinite(args.timeout) or args.timeout <= 0:
        parser.error("--timeout must be > 0")


def check_labels_out(args):
    labels_out = getattr(args, "labels_out", None)
    if labels_out is not None and not os.path.isdir(labels_out):
        raise ReplayError("--labels-out %s: not a folder" % labels_out)


def post_scans(prog, args, frames, scan_at, want_labels=False, on_labels=None, err=sys.stderr):
    """Posts frames[k] for k = 0, 1, ...: scan_at(k, scan) gives (body, point count, stamp s,
    3x4 pose). Paced by the stamps' gaps over --rate (absolute: a range may run down; never
    catching up), labels asked for when --labels-out or want_labels, their count checked, written
    to --labels-out, then on_labels(k, scan, labels). Ctrl-C ends it with a line on stderr.
    Returns (the scans posted, segmentation ms of each, whether Ctrl-C ended it)."""
    labels_out = getattr(args, "labels_out", None)
    want_labels = want_labels or labels_out is not None
    client = ServerClient(args.url, args.token, args.timeout)
    progress = Progress(len(frames), err, enabled=not args.quiet)
    processed, seg_ms = [], []
    interrupted = False
    last_send = last_stamp = None
    try:
        for k, scan in enumerate(frames):
            body, points, stamp, pose = scan_at(k, scan)
            if args.rate > 0 and k > 0:
                delay = last_send + abs(stamp - last_stamp) / args.rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            last_send, last_stamp = time.monotonic(), stamp
            labels, ms, total_ms = post_scan(client, scan, body, stamp, pose, want_labels)
            processed.append(scan)
            if ms is not None:
                seg_ms.append(ms)
            if labels is not None:
                if len(labels) != points:
                    raise ReplayError("scan %d: the server sent %d labels for %d points"
                                      % (scan, len(labels), points))
                if labels_out is not None:
                    write_labels(labels_out, scan, labels)
                if on_labels is not None:
                    on_labels(k, scan, labels)
            progress.update(scan, ms, total_ms)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        progress.finish()
        client.close()
    if interrupted:
        err.write("%s: interrupted after %d of %d scans\n" % (prog, len(processed), len(frames)))
    return processed, seg_ms, interrupted


def write_summary(args, summary, processed, seg_ms, out=sys.stdout):
    """`summary` (what was replayed) with the frames posted and the timing: one JSON object
    (--json) or the readable line."""
    summary = dict(summary, frames=processed, timing_ms=timing_summary(seg_ms))
    if args.json:
        out.write(json.dumps(summary) + "\n")
    else:
        t = summary["timing_ms"]
        out.write("replayed %d scans; segmentation per scan (server) median %.2f ms, "
                  "p90 %.2f ms, max %.2f ms\n" % (len(processed), t["median"], t["p90"], t["max"]))


def run(prog, replay, args):
    """main() of a replay client: replay(args)'s exit status; a ReplayError is one line on
    stderr and its code (1 or 2), Ctrl-C outside the loop 130."""
    try:
        return replay(args)
    except ReplayError as e:
        sys.stderr.write("%s: %s\n" % (prog, e))
        return e.code
    except KeyboardInterrupt:
        sys.stderr.write("%s: interrupted\n" % prog)
        return 130
