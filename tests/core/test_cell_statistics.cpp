#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <random>
#include <vector>

#include "cell_statistics.hpp"  // core/src: internal to terragrid_core
#include "point_indexing.hpp"

namespace {

using terragrid::PlaneCellStats;
using terragrid::PlaneFrame;
using terragrid::PlaneMoments;

// The statistics pass computes the terragrid mode's plane moments on vector lanes (its floor from
// a truncation); they must be the bits of PlaneFrame::add, point by point in input order, also
// for points on a cell's edge (u an integer), just inside or outside it, and for u below zero.
TEST(CellStatistics, PlaneMomentsAreThoseOfTheScalarFrame) {
  constexpr int kCells = 64;  // an 8 × 8 grid
  PlaneFrame frame;
  frame.res = 0.33f;
  frame.inv_res = 1.f / frame.res;
  frame.edge_x = 1234.567f;
  frame.edge_y = -87.25f;
  frame.origin_z = 1.73f;

  std::mt19937 rng(13);
  std::uniform_real_distribution<float> within(0.f, 8.f), z(-2.f, 1.f);
  std::uniform_int_distribution<int> pick(0, 9), run(1, 6);
  std::vector<Eigen::Vector3f> pts;
  std::vector<std::int32_t> cells;
  std::vector<std::uint8_t> kinds;
  auto coordinate = [&](float edge, float u) {
    // An x with (edge − x) · inv_res near u; on an edge exactly where one exists.
    return edge - u * frame.res;
  };
  for (int k = 0; k < 4000;) {
    const int cell = static_cast<int>(rng() % kCells);
    const int length = run(rng);
    for (int j = 0; j < length; ++j, ++k) {
      float u = within(rng), v = within(rng);
      const int kind = pick(rng);
      if (kind == 0) u = std::floor(u);                       // on an edge
      if (kind == 1) v = std::nextafter(std::floor(v), 0.f);  // just below an edge
      if (kind == 2) u = 0.f;
      if (kind == 3) v = std::nextafter(std::floor(v) + 1.f, 0.f);
      float x = coordinate(frame.edge_x, u), y = coordinate(frame.edge_y, v);
      if (kind == 2) x = std::nextafter(frame.edge_x, INFINITY);  // u < 0: beyond the +x edge
      if (kind == 4) x = frame.edge_x - 3.f * frame.res;  // u = 3 up to the rounding of both
      pts.emplace_back(x, y, z(rng));
      cells.push_back(cell);
      kinds.push_back(kind == 5 ? terragrid::kIgnored : terragrid::kStatistics);
    }
  }

  // The scalar frame, point by point.
  std::vector<PlaneMoments> want(kCells, PlaneMoments{});
  std::vector<float> want_max(kCells, -INFINITY);
  for (std::size_t i = 0; i < pts.size(); ++i) {
    if (kinds[i] != terragrid::kStatistics) continue;
    frame.add(want[static_cast<std::size_t>(cells[i])], pts[i]);
    want_max[static_cast<std::size_t>(cells[i])] =
        std::max(want_max[static_cast<std::size_t>(cells[i])], pts[i].z());
  }

  std::vector<PlaneCellStats> records(kCells, terragrid::kNoPlaneStats);
  std::vector<int> touched(kCells);
  terragrid::CellStatistics acc{nullptr, records.data(), touched.data(), frame.origin_z,
                                0,       kCells,         frame};
  for (std::size_t lo = 0; lo < pts.size(); lo += 333) {
    terragrid::addCellStatistics(acc, kinds.data(), cells.data(), pts.data(), lo,
                                 std::min(lo + 333, pts.size()));
  }
  EXPECT_EQ(terragrid::finishCellStatistics(acc) - touched.data(), kCells);

  for (int c = 0; c < kCells; ++c) {
    const PlaneMoments& got = records[static_cast<std::size_t>(c)].moments;
    const PlaneMoments& w = want[static_cast<std::size_t>(c)];
    EXPECT_EQ(std::memcmp(&got, &w, sizeof got), 0)
        << "cell " << c << ": sx " << got.sx << " / " << w.sx << ", sy " << got.sy << " / " << w.sy
        << ", sxx " << got.sxx << " / " << w.sxx << ", syy " << got.syy << " / " << w.syy
        << ", sxy " << got.sxy << " / " << w.sxy << ", sxz " << got.sxz << " / " << w.sxz
        << ", syz " << got.syz << " / " << w.syz;
    EXPECT_EQ(records[static_cast<std::size_t>(c)].max_z, want_max[static_cast<std::size_t>(c)]);
  }
}

}  // namespace
