// The road's centre line: projection onto it (arclength and lateral offset) against a brute-force
// nearest point, with and without a cursor carried from point to point, and the cheap
// "can the band reach this box" test that lets the ray caster skip the projection.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "terragrid/sim/road_path.hpp"

namespace {

using terragrid::sim::PathSegment;
using terragrid::sim::RoadPath;

constexpr double kBand = 8.0;
constexpr double kStep = 0.5;

// An S-bend: straight, a tight left arc (radius 20 m), a right arc, straight.
RoadPath sBend() {
  std::vector<PathSegment> segs = {
      {30.0, 0.0}, {20.0 * 1.6, 1.0 / 20.0}, {25.0 * 2.2, -1.0 / 25.0}, {40.0, 0.0}};
  return RoadPath(Eigen::Vector2d(3.0, -2.0), 0.4, segs, kBand, kStep);
}

// Nearest point of the polyline by trying every chord.
struct Nearest {
  double distance, s, n;
};
Nearest bruteForce(const RoadPath& path, const Eigen::Vector2d& p) {
  Nearest best{1e300, 0.0, 0.0};
  for (std::size_t i = 0; i + 1 < path.vertexCount(); ++i) {
    const Eigen::Vector2d a = path.vertex(i), d = path.vertex(i + 1) - a;
    const double f = std::clamp((p - a).dot(d) / d.squaredNorm(), 0.0, 1.0);
    const double dist = (p - (a + f * d)).norm();
    if (dist < best.distance) {
      const double cross = d.x() * (p.y() - a.y()) - d.y() * (p.x() - a.x());
      best = {dist, std::min((i + f) * kStep, path.length()), cross >= 0.0 ? dist : -dist};
    }
  }
  return best;
}

TEST(SimRoadPath, ProjectionIsTheNearestPointOfTheLine) {
  const RoadPath path = sBend();
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> along(-3.0, path.length() + 3.0), side(-12.0, 12.0);
  int inside = 0, outside = 0;
  for (int k = 0; k < 20000; ++k) {
    const double s0 = along(rng), n0 = side(rng);
    const Eigen::Vector2d p = path.at(std::clamp(s0, 0.0, path.length()), n0) +
                              (s0 < 0.0 ? s0 : std::max(0.0, s0 - path.length())) *
                                  Eigen::Vector2d(std::cos(0.4), std::sin(0.4));
    const Nearest truth = bruteForce(path, p);
    double s = 0.0, n = 0.0;
    const bool found = path.project(p, s, n);
    if (std::abs(truth.distance - kBand) < 1e-9) continue;  // on the edge of the band
    ASSERT_EQ(found, truth.distance <= kBand) << "at " << p.transpose();
    if (!found) {
      ++outside;
      continue;
    }
    ++inside;
    EXPECT_NEAR(n, truth.n, 1e-9) << "at " << p.transpose();
    EXPECT_NEAR(s, truth.s, 1e-9) << "at " << p.transpose();
  }
  EXPECT_GT(inside, 5000);
  EXPECT_GT(outside, 1000);
}

TEST(SimRoadPath, ACursorGivesTheSameProjection) {
  const RoadPath path = sBend();
  std::mt19937 rng(5);
  std::normal_distribution<double> jitter(0.0, 0.3);
  std::uniform_real_distribution<double> along(0.0, path.length()), side(-10.0, 10.0);
  RoadPath::Cursor cursor;
  int used = 0;
  for (int walk = 0; walk < 200; ++walk) {
    Eigen::Vector2d p = path.at(along(rng), side(rng));
    for (int k = 0; k < 100; ++k) {  // a random walk: consecutive points are close
      p += Eigen::Vector2d(jitter(rng), jitter(rng));
      double s0 = 0.0, n0 = 0.0, s1 = 0.0, n1 = 0.0;
      const bool near = cursor.chord >= 0 && (p - cursor.at).norm() < 1.0;
      const bool plain = path.project(p, s0, n0);
      ASSERT_EQ(path.project(p, s1, n1, &cursor), plain) << "at " << p.transpose();
      if (!plain) continue;
      used += near;
      EXPECT_NEAR(s1, s0, 1e-9);
      EXPECT_NEAR(n1, n0, 1e-9);
    }
  }
  EXPECT_GT(used, 5000);
}

TEST(SimRoadPath, MayReachIsFalseOnlyWhereNothingProjects) {
  const RoadPath path = sBend();
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> x(path.boundsMin().x() - 20.0,
                                           path.boundsMax().x() + 20.0),
      y(path.boundsMin().y() - 20.0, path.boundsMax().y() + 20.0);
  int unreached = 0, reached = 0;
  for (int k = 0; k < 3000; ++k) {
    const Eigen::Vector2d lo(x(rng), y(rng)), hi = lo + Eigen::Vector2d(1.0, 1.0);
    const double nearest = bruteForce(path, 0.5 * (lo + hi)).distance;
    if (path.mayReach(lo, hi)) {
      ++reached;
      // Conservative, but not by much: the index cells beside the band are 0.5 m.
      EXPECT_LT(nearest, kBand + 0.5 + 0.71 + 0.71) << lo.transpose();
      continue;
    }
    ++unreached;
    for (int i = 0; i <= 10; ++i)
      for (int j = 0; j <= 10; ++j) {
        double s = 0.0, n = 0.0;
        ASSERT_FALSE(path.project(lo + 0.1 * Eigen::Vector2d(i, j), s, n)) << lo.transpose();
      }
  }
  EXPECT_GT(reached, 100);
  EXPECT_GT(unreached, 100);
}

// A circuit: four straights and four left quarter arcs (radius 20 m), closed, starting in the
// middle of a straight so the seam is on it.
RoadPath circuit() {
  const double arc = 20.0 * 3.14159265358979323846 / 2.0;
  std::vector<PathSegment> segs = {{15.0, 0.0},       {arc, 1.0 / 20.0}, {40.0, 0.0},
                                   {arc, 1.0 / 20.0}, {30.0, 0.0},       {arc, 1.0 / 20.0},
                                   {40.0, 0.0},       {arc, 1.0 / 20.0}, {15.0, 0.0}};
  return RoadPath(Eigen::Vector2d(5.0, 1.0), 0.0, segs, kBand, kStep, true);
}

TEST(SimRoadPath, AClosedPathProjectsAcrossItsSeamAndWrapsArclengths) {
  const RoadPath path = circuit();
  ASSERT_TRUE(path.closed());
  EXPECT_NEAR((path.point(0.0) - path.point(path.length())).norm(), 0.0, 1e-12);
  EXPECT_NEAR((path.point(3.0) - path.point(3.0 + 2.0 * path.length())).norm(), 0.0, 1e-9);
  EXPECT_NEAR((path.point(-2.0) - path.point(path.length() - 2.0)).norm(), 0.0, 1e-9);
  std::mt19937 rng(17);
  std::uniform_real_distribution<double> along(-4.0, 4.0), side(-kBand + 0.01, kBand - 0.01);
  int checked = 0;
  for (int k = 0; k < 5000; ++k) {
    // Points round the seam (the start, s = 0 = length), where the open path had ends.
    const double s0 = along(rng), n0 = side(rng);
    const Eigen::Vector2d p = path.at(s0, n0);
    const Nearest truth = bruteForce(path, p);
    double s = 0.0, n = 0.0;
    ASSERT_TRUE(path.project(p, s, n)) << "at " << p.transpose();
    EXPECT_NEAR(n, n0, 1e-6) << "at s0 " << s0;
    EXPECT_NEAR(std::abs(n), truth.distance, 1e-9);
    const double expected = s0 < 0.0 ? s0 + path.length() : s0;
    // On the seam both 0 and length name the place.
    EXPECT_NEAR(std::remainder(s - expected, path.length()), 0.0, 1e-6) << "at s0 " << s0;
    EXPECT_GE(s, 0.0);
    EXPECT_LT(s, path.length());
    ++checked;
  }
  EXPECT_EQ(checked, 5000);
}

TEST(SimRoadPath, AClosedPathMustEndWhereItStarts) {
  std::vector<PathSegment> segs = {{30.0, 0.0}, {20.0 * 3.0, 1.0 / 20.0}, {30.0, 0.0}};
  try {
    RoadPath(Eigen::Vector2d::Zero(), 0.0, segs, kBand, kStep, true);
    FAIL() << "an open shape accepted as closed";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("must end where it starts"), std::string::npos);
  }
}

}  // namespace
