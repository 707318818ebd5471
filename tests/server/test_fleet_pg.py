#!/usr/bin/python3
"""Every server serves the fleet's map (issue 17 item 4) from one real PostgreSQL: server A takes
the scans of two vehicles (the default one and "bravo", on disjoint ground); server B, started on
the same database, never gets a scan and serves bravo's place in every output at once (height and
navigation tiles, /terrain/height, dem.tif with its five bands, occupancy.pgm, the .bt box);
after A stops, a restarted A serves it too, with no scan of its own.

The database: the ctest fixture's throwaway cluster (scripts/pg_cluster.sh, its URL in
TERRAGRID_TEST_PG_URL), a fresh database of its own made with psql. Without that variable the
test is skipped (77).

  TERRAGRID_TEST_PG_URL='postgresql:///terragrid?host=DIR&user=postgres' \\
  /usr/bin/python3 tests/server/test_fleet_pg.py --server build/bin/terragrid-server \\
      --sequence build/test_drive/urban
"""

import os
import random
import re
import subprocess
import sys
import tempfile
import unittest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from live_server import LiveServer, TestOptions, run_tests, sequence_scans  # noqa: E402
from test_fleet import check_navigation_at, labels_of, status_of, wait_for  # noqa: E402

OPTS = TestOptions()
SCANS = 8
OFFSET_B = (300.0, 40.0)  # bravo's shift: beyond the default vehicle's window


def fresh_database(url):
    """A new empty database on the cluster of `url` (postgresql:///NAME?host=...); its URL."""
    name = "fleet_%d_%d" % (os.getpid(), random.randrange(1 << 30))
    subprocess.run(["psql", "-q", "-v", "ON_ERROR_STOP=1", url, "-c", "CREATE DATABASE " + name],
                   check=True, timeout=30)
    return re.sub(r"^(postgresql://[^/]*/)[^?]*", r"\g<1>" + name, url)


class FleetPgTest(unittest.TestCase):
    def server(self, url, writer, data_dir):
        return LiveServer(OPTS.server, "--set", "server.log_level=warn",
                          "--set", "store.enabled=true", "--set", "store.backend=postgresql",
                          "--set", 'store.url="%s"' % url, "--set", "store.writer=" + writer,
                          "--set", 'server.data_dir="%s"' % data_dir,
                          "--set", "store.checkpoint_interval_s=0.5")

    def test_a_server_that_saw_no_scan_serves_the_fleet_map(self):
        url = fresh_database(OPTS.pg_url)
        a_scans = sequence_scans(OPTS.sequence, SCANS)
        b_scans = sequence_scans(OPTS.sequence, SCANS, OFFSET_B)
        bravo = (b_scans[-1][0][0, 3] + 6, b_scans[-1][0][1, 3])  # inside bravo's last window
        with tempfile.TemporaryDirectory() as da, tempfile.TemporaryDirectory() as db:
            with self.server(url, "a", da) as a, self.server(url, "b", db) as b:
                for i in range(SCANS):
                    labels_of(a, a_scans[i:i + 1])
                    labels_of(a, b_scans[i:i + 1], "bravo")
                a.wait_for_octree(2 * SCANS)
                st, _, data = a.request("/api/v1/map/checkpoint", b"", method="POST")
                self.assertEqual(st, 200, data)
                # B sees A's commit at its next refresh (one checkpoint interval): twice, bounded.
                before = status_of(b)["store"]["refreshes"]
                self.assertTrue(wait_for(
                    lambda: status_of(b)["store"]["refreshes"] >= before + 2, 20.0))
                self.assertEqual(status_of(b)["scans_processed"], 0)
                check_navigation_at(self, b, bravo, "store")
                self.assertEqual(a.stop()[0], 0)
            # A restarted on the database: the whole fleet map at once, no scan.
            with self.server(url, "a", da) as a:
                check_navigation_at(self, a, bravo, "store")
                self.assertEqual(status_of(a)["store"]["backend"], "postgresql")


def main():
    OPTS.pg_url = os.environ.get("TERRAGRID_TEST_PG_URL", "")
    return run_tests(OPTS, require=lambda o: None if o.pg_url else
                     "no PostgreSQL: TERRAGRID_TEST_PG_URL is not set (the ctest fixture sets it)")


if __name__ == "__main__":
    sys.exit(main())
