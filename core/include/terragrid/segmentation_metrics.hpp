#pragma once
// Scoring against SemanticKITTI labels (ALGORITHM 5): pooled counts over a sequence, the
// per-scan averages of the Patchwork++ papers, and a per-class table.
#include <cstdint>
#include <map>
#include <span>
#include <string>

namespace terragrid {

enum class GroundTruthKind { kGround, kNonGround, kExcluded };

// Ground: road, parking, sidewalk, other-ground, lane-marking, terrain. Excluded: unlabeled,
// outlier, vegetation. Everything else is non-ground.
GroundTruthKind groundTruthKind(std::uint16_t semantic_class);
const char* semanticClassName(std::uint16_t semantic_class);

struct ConfusionCounts {
  std::uint64_t tp = 0, fp = 0, fn = 0, tn = 0;
  double precision() const;
  double recall() const;
  double f1() const;
  double accuracy() const;
  double iouGround() const;
};

struct ClassCounts {
  std::uint64_t ground = 0;    // predicted ground (incl. outliers)
  std::uint64_t obstacle = 0;  // predicted obstacle
  std::uint64_t total() const { return ground + obstacle; }
};

class SegmentationMetrics {
 public:
  // Scores one scan: `labels` are our Label codes, `classes` the semantic ids, same length.
  // Points we left unclassified (outside the grid) are not counted.
  void addScan(std::span<const std::uint8_t> labels, std::span<const std::uint16_t> classes);

  const ConfusionCounts& pooled() const { return pooled_; }
  std::size_t scans() const { return scans_; }
  double perScanPrecision() const;  // mean over scans
  double perScanRecall() const;
  const std::map<std::uint16_t, ClassCounts>& perClass() const { return per_class_; }

 private:
  ConfusionCounts pooled_;
  std::size_t scans_ = 0;
  double precision_sum_ = 0.0;
  double recall_sum_ = 0.0;
  std::map<std::uint16_t, ClassCounts> per_class_;
};

}  // namespace terragrid
