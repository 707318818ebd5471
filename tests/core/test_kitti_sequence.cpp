#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>

#include "kitti_fixture.hpp"
#include "terragrid/frame_list.hpp"
#include "terragrid/ground_segmenter.hpp"
#include "terragrid/kitti_sequence.hpp"
#include "terragrid/label.hpp"

namespace fs = std::filesystem;
using terragrid::KittiError;
using terragrid::KittiSequence;

namespace {

// A throwaway sequence folder with the files the test writes.
class TempSequence {
 public:
  TempSequence() {
    dir_ = fs::temp_directory_path() /
           ("terragrid_seq_" + std::to_string(::getpid()) + "_" + std::to_string(counter_++));
    fs::create_directories(dir_ / "velodyne");
    fs::create_directories(dir_ / "labels");
  }
  ~TempSequence() { fs::remove_all(dir_); }
  void write(const std::string& rel, const std::string& bytes) const {
    std::ofstream(dir_ / rel, std::ios::binary) << bytes;
  }
  void writePoints(const std::string& rel, const std::vector<float>& xyzi) const {
    write(rel, std::string(reinterpret_cast<const char*>(xyzi.data()), xyzi.size() * 4));
  }
  std::string path() const { return dir_.string(); }

 private:
  fs::path dir_;
  static inline int counter_ = 0;
};

const char* kCalib =
    "P0: 1 0 0 0 0 1 0 0 0 0 1 0\n"
    "Tr: 0 -1 0 0 0 0 -1 0 1 0 0 0\n";

std::string errorOf(const std::function<void()>& f) {
  try {
    f();
  } catch (const KittiError& e) {
    return e.what();
  }
  return "";
}

}  // namespace

TEST(FrameList, RangesMayRunDown) {
  EXPECT_EQ(terragrid::parseFrameList("9-7,2-0"), (std::vector<int>{9, 8, 7, 2, 1, 0}));
  EXPECT_EQ(terragrid::parseFrameList("0-2"), (std::vector<int>{0, 1, 2}));
  EXPECT_EQ(terragrid::parseFrameList("5,3"), (std::vector<int>{5, 3}));
  EXPECT_THROW(terragrid::parseFrameList("1,,2"), std::invalid_argument);
  EXPECT_THROW(terragrid::parseFrameList("a-2"), std::invalid_argument);
  EXPECT_THROW(terragrid::parseFrameList("-3"), std::invalid_argument);
  EXPECT_THROW(terragrid::parseFrameList(""), std::invalid_argument);
}

TEST(KittiSequence, ReadsTheSharedSequence) {
  TERRAGRID_REQUIRE_KITTI();
  KittiSequence seq(terragrid::test::sharedSequence());
  EXPECT_EQ(seq.scans().size(), 10u);
  EXPECT_TRUE(seq.hasLabels(2));
  EXPECT_FALSE(seq.hasLabels(3));
  const auto cloud = seq.readScan(0);
  EXPECT_EQ(cloud.size(), 124668u);
  EXPECT_EQ(seq.readLabels(0, cloud.size()).size(), cloud.size());
  // Scan 0 is the origin; the LiDAR frame's x is the driving direction (~0.86 m per scan).
  EXPECT_NEAR(seq.pose(0).translation().norm(), 0.0, 0.05);
  const Eigen::Vector3d p9 = seq.pose(9).translation();
  EXPECT_NEAR(p9.x(), 9 * 0.86, 1.0);
  EXPECT_NEAR(p9.z(), 0.0, 0.3);
  EXPECT_NEAR(seq.time(1), 0.1037359, 1e-6);
}

TEST(KittiSequence, ConvertsPosesWithTheSequencesOwnCalibration) {
  TempSequence t;
  t.writePoints("velodyne/000000.bin", {1, 2, 3, 0});
  t.write("calib.txt", kCalib);
  // Camera moves 2 m along its z (forward) axis.
  t.write("poses.txt", "1 0 0 0 0 1 0 0 0 0 1 2\n");
  KittiSequence seq(t.path());
  const Eigen::Vector3d p = seq.pose(0).translation();
  EXPECT_NEAR(p.x(), 2.0, 1e-12);  // camera z is velodyne x with this Tr
  EXPECT_NEAR(p.y(), 0.0, 1e-12);
  EXPECT_NEAR(p.z(), 0.0, 1e-12);
}

TEST(KittiSequence, BrokenFilesAreNamedErrors) {
  TempSequence t;
  t.write("velodyne/000000.bin", std::string(20, '\0'));  // not a multiple of 16
  t.writePoints("velodyne/000001.bin", {1, 2, 3, 0, 4, 5, 6, 0});
  t.write("labels/000001.label", std::string(4, '\0'));  // 1 label for 2 points
  KittiSequence seq(t.path());
  auto msg = errorOf([&] { seq.readScan(0); });
  EXPECT_NE(msg.find("000000.bin"), std::string::npos) << msg;
  EXPECT_NE(msg.find("multiple of 16"), std::string::npos) << msg;
  msg = errorOf([&] { seq.readLabels(1, seq.readScan(1).size()); });
  EXPECT_NE(msg.find("000001.label"), std::string::npos) << msg;
  EXPECT_EQ(seq.pose(1).matrix(), Eigen::Matrix4d::Identity()) << "no poses.txt: identity";
}

TEST(KittiSequence, MalformedPoseLineIsNamed) {
  TempSequence t;
  t.writePoints("velodyne/000000.bin", {1, 2, 3, 0});
  t.write("calib.txt", kCalib);
  t.write("poses.txt", "1 0 0 0 0 1 0 0 0 0 1 nan\n");
  auto msg = errorOf([&] { KittiSequence seq(t.path()); });
  EXPECT_NE(msg.find("poses.txt: line 1"), std::string::npos) << msg;
  t.write("poses.txt", "1 0 0 0 0 1 0 0 0 0 1\n");
  msg = errorOf([&] { KittiSequence seq(t.path()); });
  EXPECT_NE(msg.find("12 finite numbers"), std::string::npos) << msg;
  t.write("calib.txt", "P0: 1 0 0 0 0 1 0 0 0 0 1 0\n");
  t.write("poses.txt", "1 0 0 0 0 1 0 0 0 0 1 0\n");
  msg = errorOf([&] { KittiSequence seq(t.path()); });
  EXPECT_NE(msg.find("no Tr:"), std::string::npos) << msg;
}

TEST(KittiSequence, MissingPosesForScansAreAnError) {
  TempSequence t;
  t.writePoints("velodyne/000000.bin", {1, 2, 3, 0});
  t.writePoints("velodyne/000001.bin", {1, 2, 3, 0});
  t.write("calib.txt", kCalib);
  t.write("poses.txt", "1 0 0 0 0 1 0 0 0 0 1 0\n");
  const auto msg = errorOf([&] { KittiSequence seq(t.path()); });
  EXPECT_NE(msg.find("1 poses"), std::string::npos) << msg;
}

TEST(KittiSequence, NonFinitePointsAreUnclassifiedNotCrashes) {
  TempSequence t;
  const float nan = std::nanf("");
  t.writePoints("velodyne/000000.bin", {nan, 1, 1, 0, 5, 0, -1.7f, 0, 1, INFINITY, 0, 0});
  KittiSequence seq(t.path());
  terragrid::GroundSegmenter seg{terragrid::Config{}};
  std::vector<std::uint8_t> labels;
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
  seg.process(seq.readScan(0), pose, labels);
  ASSERT_EQ(labels.size(), 3u);
  EXPECT_EQ(labels[0], 0);
  EXPECT_NE(labels[1], 0);
  EXPECT_EQ(labels[2], 0);
}

TEST(KittiSequence, NotASequenceFolder) {
  const auto msg = errorOf([] { KittiSequence seq("/nonexistent/seq"); });
  EXPECT_NE(msg.find("velodyne"), std::string::npos) << msg;
}
