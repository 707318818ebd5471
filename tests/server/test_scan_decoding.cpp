// Scan bodies (xyzi, xyz, xyzir; PCD in test_pcd_reader.cpp) and pose texts as the server receives
// them.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <limits>

#include "terragrid/pose_history.hpp"
#include "terragrid/scan_decoder.hpp"

namespace terragrid {
namespace {

std::vector<std::uint8_t> bytesOf(const std::vector<float>& v) {
  std::vector<std::uint8_t> b(v.size() * 4);
  std::memcpy(b.data(), v.data(), b.size());
  return b;
}

TEST(ScanDecoding, XyziIsTheKittiLayout) {
  PointCloud c;
  EXPECT_FALSE(decodeRawScan(bytesOf({1, 2, 3, 0.5f, 4, 5, 6, 0.25f}), ScanFields::kXyzi, c));
  ASSERT_EQ(c.size(), 2u);
  EXPECT_EQ(c.points[1].x, 4.f);
  EXPECT_EQ(c.points[1].intensity, 0.25f);
  EXPECT_FALSE(c.hasRings());
}

TEST(ScanDecoding, XyzAndXyzirCarryWhatTheyName) {
  PointCloud c;
  EXPECT_FALSE(decodeRawScan(bytesOf({1, 2, 3, 4, 5, 6}), ScanFields::kXyz, c));
  ASSERT_EQ(c.size(), 2u);
  EXPECT_EQ(c.points[1].z, 6.f);
  EXPECT_EQ(c.points[1].intensity, 0.f);
  EXPECT_FALSE(
      decodeRawScan(bytesOf({1, 2, 3, 0.5f, 63, 4, 5, 6, 0.5f, 7}), ScanFields::kXyzir, c));
  ASSERT_EQ(c.rings.size(), 2u);
  EXPECT_EQ(c.rings[0], 63);
  EXPECT_EQ(c.rings[1], 7);
}

TEST(ScanDecoding, BadBodiesAreErrorsAndLeaveNothing) {
  PointCloud c;
  const auto e = decodeRawScan(bytesOf({1, 2, 3, 4, 5}), ScanFields::kXyzi, c);
  ASSERT_TRUE(e);
  EXPECT_NE(e->find("multiple"), std::string::npos);
  EXPECT_EQ(c.size(), 0u);
  EXPECT_TRUE(decodeRawScan(bytesOf({1, 2, 3, 0, 1.5f}), ScanFields::kXyzir, c));
  EXPECT_TRUE(decodeRawScan(bytesOf({1, 2, 3, 0, -1.f}), ScanFields::kXyzir, c));
  EXPECT_EQ(c.size(), 0u);
  ScanFields f;
  EXPECT_FALSE(parseScanFields("xyzrgb", f));
  EXPECT_TRUE(parseScanFields("xyzir", f));
  EXPECT_EQ(scanPointSize(f), 20u);
}

TEST(ScanDecoding, PosesMustBeRigidAndFinite) {
  const Pose p = parsePoseList("1,0,0,5, 0,1,0,6, 0,0,1,7");
  EXPECT_EQ(p.translation(), Eigen::Vector3d(5, 6, 7));
  EXPECT_EQ(parsePoseList("0,-1,0,1,1,0,0,2,0,0,1,3,0,0,0,1").translation().y(), 2.0);
  EXPECT_THROW(parsePoseList("1,0,0,5,0,1,0,6,0,0,1"), std::invalid_argument);
  EXPECT_THROW(parsePoseList("1,0,0,nan,0,1,0,6,0,0,1,7"), std::invalid_argument);
  EXPECT_THROW(parsePoseList("2,0,0,0,0,1,0,0,0,0,1,0"), std::invalid_argument);   // scaled
  EXPECT_THROW(parsePoseList("1,0,0,0,0,1,0,0,0,0,-1,0"), std::invalid_argument);  // mirror
  EXPECT_THROW(parsePoseList("1,0,0,x,0,1,0,0,0,0,1,0"), std::invalid_argument);
  EXPECT_THROW(parsePoseList("1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,2"), std::invalid_argument);
  EXPECT_THROW(parsePoseList(""), std::invalid_argument);
}

TEST(ScanDecoding, PoseHistoryInterpolatesBetweenStamps) {
  PoseHistory h;
  EXPECT_FALSE(h.at(1.0));
  Pose a = Pose::Identity(), b = Pose::Identity();
  b.translation() = Eigen::Vector3d(10, 0, 0);
  b.linear() = Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  h.add(1.0, a);
  h.add(2.0, b);
  const Pose mid = *h.at(1.5);
  EXPECT_NEAR(mid.translation().x(), 5.0, 1e-9);
  EXPECT_NEAR(Eigen::AngleAxisd(mid.linear()).angle(), M_PI / 4, 1e-9);
  EXPECT_NEAR(h.at(0.0)->translation().x(), 0.0, 1e-12);   // before: the first
  EXPECT_NEAR(h.at(9.0)->translation().x(), 10.0, 1e-12);  // after: the last
  EXPECT_NEAR(h.latest()->translation().x(), 10.0, 1e-12);
}

// Issue 11 item 4: poses at stamps ±1.7e308 interpolated to NaN; now every lookup is finite and
// says where it came from and how far its poses are.
TEST(ScanDecoding, PoseLookupIsFiniteForAnyStampsAndSaysItsSource) {
  PoseHistory h;
  Pose a = Pose::Identity(), b = Pose::Identity();
  b.translation() = Eigen::Vector3d(10, 0, 0);
  h.add(-1.7e308, a);
  h.add(1.7e308, b);
  for (const double stamp : {1e308, -1e308, 0.0, 1.7e308, 1.79e308, -1.79e308}) {
    const auto l = h.lookup(stamp);
    ASSERT_TRUE(l);
    EXPECT_TRUE(l->pose.matrix().allFinite()) << stamp;
    EXPECT_GE(l->pose.translation().x(), 0.0);
    EXPECT_LE(l->pose.translation().x(), 10.0);
  }
  EXPECT_EQ(h.lookup(0.0)->source, PoseSource::kInterpolated);
  EXPECT_NEAR(h.lookup(0.0)->pose.translation().x(), 5.0, 1e-9);
  EXPECT_EQ(h.lookup(1.79e308)->source, PoseSource::kNearest);
  PoseHistory k;
  k.add(10.0, a);
  k.add(11.0, b);
  EXPECT_NEAR(k.lookup(10.25)->age_s, 0.25, 1e-12);
  EXPECT_EQ(k.lookup(11.0)->age_s, 0.0);
  EXPECT_NEAR(k.lookup(13.0)->age_s, 2.0, 1e-12);
  EXPECT_EQ(k.lookup(13.0)->source, PoseSource::kNearest);
  EXPECT_STREQ(poseSourceName(PoseSource::kLatest), "latest");
}

TEST(ScanDecoding, PosesBeyondTheTranslationLimitAndNonUnitQuaternionsAreErrors) {
  Pose p = Pose::Identity();
  p.translation() = Eigen::Vector3d(1e6, 0, 0);
  EXPECT_NO_THROW(checkPoseTranslation(p, 1e6));
  p.translation() = Eigen::Vector3d(0, 0, 1e6 + 1);
  EXPECT_THROW(checkPoseTranslation(p, 1e6), std::invalid_argument);
  EXPECT_THROW(checkPoseTranslation(parsePoseList("1,0,0,1e300,0,1,0,0,0,0,1,0"), 1e6),
               std::invalid_argument);
  EXPECT_NO_THROW(poseFromPositionQuaternion({0, 0, 0}, {0, 0, 0, 1.0000001}));
  EXPECT_THROW(poseFromPositionQuaternion({0, 0, 0}, {0, 0, 0, 2}), std::invalid_argument);
  EXPECT_THROW(poseFromPositionQuaternion({0, 0, 0}, {0.1, 0, 0, 0.9}), std::invalid_argument);
}

}  // namespace
}  // namespace terragrid
