#include <gtest/gtest.h>

#include "terragrid/segmentation_metrics.hpp"

using terragrid::SegmentationMetrics;

TEST(SegmentationMetrics, PooledCountsFollowTheProtocol) {
  SegmentationMetrics m;
  // road (ground), car (non-ground), vegetation (excluded), unclassified points skipped.
  const std::vector<std::uint8_t> labels = {1, 3, 2, 1, 2, 1, 2, 0, 0};
  const std::vector<std::uint16_t> classes = {40, 48, 40, 10, 10, 70, 70, 40, 10};
  m.addScan(labels, classes);
  const auto& p = m.pooled();
  EXPECT_EQ(p.tp, 2u);  // road→ground, sidewalk→outlier(ground)
  EXPECT_EQ(p.fn, 1u);  // road→obstacle
  EXPECT_EQ(p.fp, 1u);  // car→ground
  EXPECT_EQ(p.tn, 1u);  // car→obstacle
  EXPECT_DOUBLE_EQ(p.precision(), 2.0 / 3.0);
  EXPECT_DOUBLE_EQ(p.recall(), 2.0 / 3.0);
  EXPECT_DOUBLE_EQ(p.f1(), 4.0 / 6.0);
  EXPECT_DOUBLE_EQ(p.accuracy(), 3.0 / 5.0);
  EXPECT_DOUBLE_EQ(p.iouGround(), 2.0 / 4.0);
  EXPECT_EQ(m.perClass().at(70).ground, 1u);
  EXPECT_EQ(m.perClass().at(70).obstacle, 1u);
  EXPECT_EQ(m.perClass().at(40).total(), 2u);  // the unclassified road point is not counted
}

TEST(SegmentationMetrics, PerScanAveragesDifferFromPooled) {
  SegmentationMetrics m;
  m.addScan(std::vector<std::uint8_t>{1, 1}, std::vector<std::uint16_t>{40, 10});  // P = 0.5
  m.addScan(std::vector<std::uint8_t>{1, 1, 1, 1},
            std::vector<std::uint16_t>{40, 40, 40, 40});  // P = 1
  EXPECT_DOUBLE_EQ(m.perScanPrecision(), 0.75);
  EXPECT_DOUBLE_EQ(m.pooled().precision(), 5.0 / 6.0);
  EXPECT_EQ(m.scans(), 2u);
}

TEST(SegmentationMetrics, LengthMismatchIsAnError) {
  SegmentationMetrics m;
  EXPECT_THROW(m.addScan(std::vector<std::uint8_t>{1}, std::vector<std::uint16_t>{}),
               std::invalid_argument);
}
