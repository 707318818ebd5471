#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

#include "point_indexing.hpp"  // core/src: internal to terragrid_core

namespace {

struct Indexed {
  std::vector<Eigen::Vector3f> map;
  std::vector<std::int32_t> cell;
  std::vector<std::uint8_t> kind;
  std::size_t below = 0;
};

Indexed run(const terragrid::PointIndexing& g, const std::vector<terragrid::LidarPoint>& in,
            std::size_t lo, std::size_t hi, terragrid::IndexLanes lanes) {
  Indexed out;
  out.map.assign(in.size(), Eigen::Vector3f::Zero());
  out.cell.assign(in.size(), 7);
  out.kind.assign(in.size(), 9);
  out.below = terragrid::indexPoints(g, in.data(), lo, hi,
                                     {out.map.data(), out.cell.data(), out.kind.data()}, lanes);
  return out;
}

}  // namespace

// The widest lanes (eight on a CPU with AVX-512), four lanes and the scalar reference give the
// same bits for every point: its map coordinates, cell and kind, over a range that starts off a
// multiple of eight and spans pieces of 1024, with points outside the grid, not finite, too close,
// on rings above the limit and below the old ground (candidates).
TEST(PointIndexing, EveryLaneWidthGivesTheScalarBits) {
  constexpr int n = 365;
  constexpr double res = 0.33;
  terragrid::PointIndexing g;
  // A yaw, a little roll and pitch, a translation: every product of the transform matters.
  const double yaw = 0.7, roll = 0.03, pitch = -0.02;
  const double cy = std::cos(yaw), sy = std::sin(yaw), cr = std::cos(roll), sr = std::sin(roll),
               cp = std::cos(pitch), sp = std::sin(pitch);
  const double rot[9] = {cy * cp,
                         cy * sp * sr - sy * cr,
                         cy * sp * cr + sy * sr,
                         sy * cp,
                         sy * sp * sr + cy * cr,
                         sy * sp * cr - cy * sr,
                         -sp,
                         cp * sr,
                         cp * cr};
  for (int k = 0; k < 9; ++k) g.rot[k] = rot[k];
  g.tr[0] = 1234.567, g.tr[1] = -987.125, g.tr[2] = 12.5;
  const double half = 0.5 * n * res;
  g.edge_x = 1234.0 + half;
  g.edge_y = -987.0 + half;
  g.inv_res = 1.0 / res;
  g.cells = n;
  g.row0 = 200, g.col0 = 364;
  g.origin_x = 1234.567f, g.origin_y = -987.125f;
  g.min_dist_sq = 2.5 * 2.5;
  std::vector<float> height(static_cast<std::size_t>(n) * n);
  std::mt19937 random(11);
  std::uniform_real_distribution<float> any_height(8.f, 14.f);
  for (float& h : height) h = any_height(random);
  g.height = height.data();
  g.precheck = 0.1;
  g.max_ring = 60;

  constexpr std::size_t kPoints = 2600;
  std::vector<terragrid::LidarPoint> in(kPoints);
  std::vector<std::uint16_t> rings(kPoints);
  std::uniform_real_distribution<float> any_xy(-75.f, 75.f), any_z(-3.f, 2.f);
  std::uniform_int_distribution<int> any_ring(0, 63);
  const float inf = std::numeric_limits<float>::infinity();
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (std::size_t i = 0; i < kPoints; ++i) {
    in[i] = {any_xy(random), any_xy(random), any_z(random), 0.5f};
    if (i % 13 == 4) in[i].x *= 0.02f, in[i].y *= 0.02f;  // near the sensor
    if (i % 97 == 5) in[i].x = nan;
    if (i % 89 == 6) in[i].z = inf;
    if (i % 83 == 7) in[i].y = -inf;
    if (i % 31 == 8) in[i].x = 1e30f;
    rings[i] = static_cast<std::uint16_t>(any_ring(random));
  }
  for (const bool with_rings : {false, true}) {
    g.rings = with_rings ? rings.data() : nullptr;
    for (const auto& [lo, hi] :
         {std::pair<std::size_t, std::size_t>{3, kPoints}, {0, 5}, {1024, 1024 + 17}, {9, 2057}}) {
      const Indexed ref = run(g, in, lo, hi, terragrid::IndexLanes::kScalar);
      std::size_t kinds_seen[5] = {};
      for (std::size_t i = lo; i < hi; ++i) ++kinds_seen[ref.kind[i]];
      if (hi - lo > 1000) {
        for (const int k : {terragrid::kOutside, terragrid::kStatistics, terragrid::kIgnored,
                            terragrid::kCandidate}) {
          ASSERT_GT(kinds_seen[k], 0u) << "kind " << k;
        }
      }
      for (const auto lanes : {terragrid::IndexLanes::kFour, terragrid::IndexLanes::kWidest}) {
        const Indexed got = run(g, in, lo, hi, lanes);
        EXPECT_EQ(got.below, ref.below);
        for (std::size_t i = 0; i < kPoints; ++i) {
          ASSERT_EQ(std::memcmp(got.map[i].data(), ref.map[i].data(), sizeof(float) * 3), 0)
              << "point " << i << " lanes " << static_cast<int>(lanes);
          ASSERT_EQ(got.cell[i], ref.cell[i]) << "point " << i;
          ASSERT_EQ(got.kind[i], ref.kind[i]) << "point " << i;
        }
      }
    }
  }
  if (!terragrid::wideIndexing()) GTEST_LOG_(INFO) << "no AVX-512 here: the widest lanes are four";
}
