#pragma once
// The body of a POST /scans, read straight into the memory the segmenter reads. A raw xyzi body
// (KITTI .bin, the common case) has LidarPoint's layout, so its bytes land in the points of a
// PointCloud that stays with the HTTP thread; the ingest thread reads that cloud by reference
// while the request waits for its labels. So a scan is not copied into a second buffer and
// nothing is allocated per request once the thread has held a body of that size (a fresh 2 MB
// per scan also costs page faults). Other formats are decoded from these bytes into a second
// cloud of the thread. Bodies over 16 MB are not kept after their request.
#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "terragrid/point_cloud.hpp"

namespace terragrid::server {

class ScanBody {
 public:
  // The calling thread's (a connection's requests run on one thread one after another).
  static ScanBody& local();

  // Starts a body; `declared` is its Content-Length when known (0: unknown, grown as it comes).
  void begin(std::size_t declared);
  void append(const char* data, std::size_t n);
  // Room for the body's next `n` bytes, to be written in place (by recv()), then added(written).
  char* room(std::size_t n);
  void added(std::size_t n) { size_ += n; }
  std::span<const std::uint8_t> bytes() const;

  // The body as xyzi points (its size must be a multiple of 16 bytes): the cloud holding them,
  // in the sensor frame, without rings.
  PointCloud& asXyzi();
  // The cloud other formats are decoded into (the decoders clear it), in the sensor frame.
  PointCloud& decoded();
  // The answer's labels (application/octet-stream), one byte per point: the ingest thread writes
  // them here (IngestJob::labels_out) and the answer is sent from here, so they too keep one
  // buffer per thread.
  std::vector<std::uint8_t>& labels() { return labels_; }

 private:
  PointCloud raw_;        // its points' storage holds the body's bytes
  std::size_t size_ = 0;  // bytes of the body so far
  PointCloud decoded_;
  std::vector<std::uint8_t> labels_;
};

}  // namespace terragrid::server
