#pragma once
// Where one POST /scans spends its time inside the server, stage by stage, so that POST → labels
// can be set against the segmentation alone (bench_segmentation; issue 15). The stages follow one
// another without gaps:
//   read_body   the head parsed → the whole body read from the connection
//   decode      query, pose and body turned into a PointCloud, until it is queued
//   queue_wait  queued → the ingest thread takes it (a scan of another vehicle or the octree's
//               share of the cores in front of it)
//   prepare     taken → segmentation starts, and after it until the labels are handed over
//               (lattice, octree hold-off, scan numbers)
//   segmentation the segmenter's own time (its stages are terragrid_stage_seconds' move, …)
//   handoff     labels ready on the ingest thread → the HTTP thread has them
//   answer      the answer's headers and body built
//   write       the answer written to the connection
// Every stage but `write` goes back to the client in a Server-Timing header (W3C Server Timing);
// all of them go into /metrics (terragrid_stage_seconds{stage=…}).
#include <chrono>
#include <string>

namespace terragrid::server {

struct ScanRequestStages {
  double read_body_ms = 0.0;
  double decode_ms = 0.0;
  double queue_wait_ms = 0.0;
  double prepare_ms = 0.0;
  double segmentation_ms = 0.0;
  double handoff_ms = 0.0;
  double answer_ms = 0.0;
};

// "read;dur=0.512, decode;dur=0.301, …" (milliseconds, 3 decimals): every stage but the answer
// and its write, which are not over when the header is set.
std::string serverTimingHeader(const ScanRequestStages& stages);

// The moments of the scan request on this HTTP thread (a connection's requests run on one
// thread one after another): the body read, and the answer built (its write is timed from there
// when the access log line is written, after httplib wrote the answer).
void markScanBodyRead(std::chrono::steady_clock::time_point began_reading);
double scanBodyReadMs();  // of the last markScanBodyRead on this thread
void markScanAnswered();
// Milliseconds since markScanAnswered() on this thread, once (then cleared); negative when no
// scan answer was marked.
double takeScanWriteMs();

}  // namespace terragrid::server
