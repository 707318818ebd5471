#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <random>
#include <vector>

#include "cell_fit_lanes.hpp"
#include "cell_statistics.hpp"  // core/src: internal to terragrid_core
#include "point_indexing.hpp"
#include "terragrid/config.hpp"
#include "terrain_patch_fit.hpp"
#include "wide_lanes.hpp"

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

// The touched loop's terragrid step on eight lanes (cell_fit_wide.cpp) gives the scalar loop's
// floats (GroundSegmenter::rasterize: the variance, the wall flag, TerrainPatchFit::fitCell) for
// cells of one and two points (no plane), flat, tilted, steep, two-layered and degenerate ones.
TEST(CellFit, EightLanesGiveTheFloatsOfOneCellAtATime) {
  if (!terragrid::cpuHasWideLanes()) GTEST_SKIP() << "no AVX-512 on this CPU: the lanes never run";
  const terragrid::Config config;
  const int n = 32;
  const terragrid::TerrainPatchFit fit(config, n, 1);
  PlaneFrame frame;
  frame.res = 0.33f;
  frame.inv_res = 1.f / frame.res;
  frame.edge_x = 0.5f * n * frame.res;
  frame.edge_y = frame.edge_x;
  frame.origin_z = 1.73f;
  const float oz = frame.origin_z;

  // Cells filled point by point as the statistics pass does (Welford, low and high point, moments).
  std::mt19937 rng(15);
  std::uniform_real_distribution<float> unit(0.f, 1.f);
  std::vector<PlaneCellStats> records(static_cast<std::size_t>(n * n), terragrid::kNoPlaneStats);
  std::vector<int> touched;
  for (int k = 0; k < n * n; k += 1 + static_cast<int>(rng() % 3)) {
    touched.push_back(k);
    PlaneCellStats& rec = records[static_cast<std::size_t>(k)];
    const int shape = static_cast<int>(rng() % 6);
    const int points =
        shape == 0 ? 1 + static_cast<int>(rng() % 3) : 3 + static_cast<int>(rng() % 40);
    const float slope_x = shape == 2   ? 0.2f
                          : shape == 3 ? 2.5f
                                       : 0.f,
                slope_y = shape == 2 ? -0.1f : 0.f;
    const int r = k / n, c = k % n;
    rec.max_z = -INFINITY;
    for (int j = 0; j < points; ++j) {
      const float dx = shape == 5 ? 0.1f : (unit(rng) - 0.5f) * frame.res;  // 5: one spot
      const float dy = shape == 5 ? -0.05f : (unit(rng) - 0.5f) * frame.res;
      float z = -0.2f + slope_x * dx + slope_y * dy + 0.01f * unit(rng);
      if (shape == 4 && j % 2) z += 1.5f;  // two layers
      const Eigen::Vector3f p(frame.edge_x - (static_cast<float>(r) + 0.5f) * frame.res + dx,
                              frame.edge_y - (static_cast<float>(c) + 0.5f) * frame.res + dy, z);
      frame.add(rec.moments, p);
      rec.max_z = std::max(rec.max_z, z);
      terragrid::CellStats& st = rec.stats;
      const float d = z - oz;
      const float delta = d - st.mean;
      st.mean += delta / (st.count + 1.f);
      st.m2 += delta * (d - st.mean);
      st.min_z = std::min(st.min_z, z - 0.0001f);
      st.count += 1.f;
    }
  }
  const std::size_t cells = static_cast<std::size_t>(n * n);

  // The scalar loop.
  std::vector<PlaneCellStats> scalar = records;
  std::vector<float> count(cells, -1.f), variance(cells, -1.f), pvar(cells, -1.f),
      pmin(cells, -1.f), plow(cells, -1.f);
  std::vector<std::uint8_t> wall(cells, 9);
  const float kFloatMin = std::numeric_limits<float>::min();
  for (const int k : touched) {
    const auto i = static_cast<std::size_t>(k);
    const terragrid::CellStats& st = scalar[i].stats;
    const float var = st.m2 / (st.count + kFloatMin);
    count[i] = st.count;
    variance[i] = var;
    const float below = st.mean - (st.min_z - oz);
    const float above = (scalar[i].max_z - oz) - st.mean;
    wall[i] = !(below * above < fit.overhangLayers() * var) && var > fit.objectVariance();
    fit.fitCell(scalar[i].moments, st.count, st.mean, var, st.min_z, oz, pvar[i], pmin[i], plow[i]);
  }

  // The lanes, from three starts so the groups and the tails fall differently.
  for (const std::size_t lo : {std::size_t{0}, std::size_t{3}, std::size_t{13}}) {
    std::vector<PlaneCellStats> lanes_records = records;
    for (std::size_t t = 0; t < lo; ++t) {  // the scalar loop's cells before lo
      lanes_records[static_cast<std::size_t>(touched[t])] =
          scalar[static_cast<std::size_t>(touched[t])];
    }
    std::vector<float> lcount = count, lvariance = variance, lpvar = pvar, lpmin = pmin,
                       lplow = plow;
    std::vector<std::uint8_t> lwall = wall;
    const std::size_t hi = touched.size();
    for (std::size_t t = lo; t < hi; ++t) {  // what the lanes must write again
      const auto i = static_cast<std::size_t>(touched[t]);
      lcount[i] = lvariance[i] = lpvar[i] = lpmin[i] = lplow[i] = -1.f;
      lwall[i] = 9;
    }
    terragrid::CellFitLanes in{};
    in.records = reinterpret_cast<float*>(lanes_records.data());
    in.touched = touched.data();
    in.origin_z = oz;
    in.overhang_layers = fit.overhangLayers();
    in.object_variance = fit.objectVariance();
    in.float_min = kFloatMin;
    fit.fitConstants(in);
    in.count = lcount.data();
    in.variance = lvariance.data();
    in.wall = lwall.data();
    in.patch_var = lpvar.data();
    in.patch_min = lpmin.data();
    in.patch_low = lplow.data();
    const std::size_t e = terragrid::wideFitCells(in, lo, hi);
    if (e == lo) GTEST_SKIP() << "cell_fit_wide.cpp built without AVX-512: the lanes never run";
    ASSERT_EQ(e, lo + (hi - lo) / 8 * 8);
    for (std::size_t t = e; t < hi; ++t) {  // the tail, one at a time as the segmenter does
      const auto i = static_cast<std::size_t>(touched[t]);
      lanes_records[i] = scalar[i];
      lcount[i] = count[i], lvariance[i] = variance[i], lwall[i] = wall[i];
      lpvar[i] = pvar[i], lpmin[i] = pmin[i], lplow[i] = plow[i];
    }
    auto same = [](const auto& a, const auto& b) {
      return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof a[0]) == 0;
    };
    EXPECT_TRUE(same(lcount, count)) << lo;
    EXPECT_TRUE(same(lvariance, variance)) << lo;
    EXPECT_TRUE(same(lwall, wall)) << lo;
    EXPECT_TRUE(same(lpvar, pvar)) << lo;
    EXPECT_TRUE(same(lpmin, pmin)) << lo;
    EXPECT_TRUE(same(lplow, plow)) << lo;
    EXPECT_TRUE(same(lanes_records, scalar)) << lo;  // the moments cleared, the rest kept
  }
  // The shapes gave steep cells, two-layer walls and unfitted ones among them.
  int steep = 0, walls = 0, unfitted = 0;
  for (const int k : touched) {
    const auto i = static_cast<std::size_t>(k);
    steep += records[i].stats.count >= 3.f && pvar[i] == records[i].stats.count * 1.0f;
    walls += wall[i];
    unfitted += records[i].stats.count < 3.f;
  }
  EXPECT_GT(steep, 10);
  EXPECT_GT(walls, 10);
  EXPECT_GT(unfitted, 10);
}

}  // namespace
