// IngestQueue's order (server/ingest_queue.hpp): each vehicle's scans in arrival order, the
// vehicles taking turns, a reset a barrier after everything queued before it. The real queue with
// real Vehicle objects (no mapper: the queue reads only the vehicle's source).
#include <gtest/gtest.h>
#include <deque>

#include <memory>
#include <string>
#include <vector>

#include "ingest_queue.hpp"

namespace terragrid::server {
namespace {

struct Fleet {
  std::vector<std::shared_ptr<Vehicle>> vehicles;
  IngestQueue queue;
  int next_scan = 0;
  std::deque<PointCloud> clouds;  // the jobs' clouds (a job refers to its request's cloud)

  std::shared_ptr<Vehicle> add(const std::string& id, std::uint32_t source) {
    vehicles.push_back(std::make_shared<Vehicle>(id, source, nullptr));
    return vehicles.back();
  }
  // A scan of `v`, named by its vehicle and arrival number ("a0", "b3", ...) in its cloud's size.
  void scan(const std::shared_ptr<Vehicle>& v) {
    IngestJob job;
    job.vehicle = v;
    clouds.emplace_back().points.resize(static_cast<std::size_t>(next_scan++));
    job.cloud = &clouds.back();
    queue.push(std::move(job));
  }
  void reset() {
    IngestJob job;
    job.reset = true;
    ++next_scan;
    queue.push(std::move(job));
  }
  // Everything, in the order the ingest thread takes it: "a0 b1 R ...".
  std::string drain() {
    std::string out;
    while (!queue.empty()) {
      IngestJob job = queue.pop();
      if (!out.empty()) out += ' ';
      out += job.reset ? std::string("R") : job.vehicle->id() + std::to_string(job.cloud->size());
    }
    return out;
  }
};

TEST(IngestQueue, OneVehicleIsFirstInFirstOut) {
  Fleet f;
  const auto a = f.add("a", 0);
  for (int i = 0; i < 5; ++i) f.scan(a);
  EXPECT_EQ(f.drain(), "a0 a1 a2 a3 a4");
}

TEST(IngestQueue, VehiclesTakeTurnsEachInItsOwnOrder) {
  Fleet f;
  const auto a = f.add("a", 1), b = f.add("b", 2);
  for (int i = 0; i < 4; ++i) f.scan(a);  // a floods first
  f.scan(b);
  f.scan(b);
  EXPECT_EQ(f.drain(), "a0 b4 a1 b5 a2 a3");
}

TEST(IngestQueue, TurnsWrapAroundBySource) {
  Fleet f;
  const auto d = f.add("d", 0), x = f.add("x", 7), y = f.add("y", 2);
  f.scan(x);
  f.scan(x);
  f.scan(d);
  f.scan(y);
  f.scan(d);
  EXPECT_EQ(f.drain(), "d2 y3 x0 d4 x1");
}

TEST(IngestQueue, AVehicleArrivingBehindABacklogIsNextInTurn) {
  Fleet f;
  const auto a = f.add("a", 3), c = f.add("c", 1);
  for (int i = 0; i < 4; ++i) f.scan(a);
  EXPECT_EQ(f.queue.pop().cloud->size(), 0u);  // a0 is being segmented
  f.scan(c);                                   // c4 arrives behind a1 a2 a3
  EXPECT_EQ(f.drain(), "c4 a1 a2 a3");
}

TEST(IngestQueue, AResetComesAfterEverythingQueuedBeforeIt) {
  Fleet f;
  const auto a = f.add("a", 1), b = f.add("b", 2);
  f.scan(a);
  f.scan(a);
  f.scan(b);
  f.reset();  // 3
  f.scan(a);  // 4
  f.scan(b);  // 5
  EXPECT_EQ(f.drain(), "a0 b2 a1 R b5 a4");
}

}  // namespace
}  // namespace terragrid::server
