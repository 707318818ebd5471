#include "terragrid/segmentation_metrics.hpp"

#include <stdexcept>

#include "terragrid/label.hpp"

namespace terragrid {

namespace {
double ratio(double num, double den) { return den > 0.0 ? num / den : 0.0; }
}  // namespace

GroundTruthKind groundTruthKind(std::uint16_t c) {
  switch (c) {
    case 40:
    case 44:
    case 48:
    case 49:
    case 60:
    case 72:
      return GroundTruthKind::kGround;
    case 0:
    case 1:
    case 70:
      return GroundTruthKind::kExcluded;
    default:
      return GroundTruthKind::kNonGround;
  }
}

const char* semanticClassName(std::uint16_t c) {
  switch (c) {
    case 0:
      return "unlabeled";
    case 1:
      return "outlier";
    case 10:
      return "car";
    case 11:
      return "bicycle";
    case 13:
      return "bus";
    case 15:
      return "motorcycle";
    case 16:
      return "on-rails";
    case 18:
      return "truck";
    case 20:
      return "other-vehicle";
    case 30:
      return "person";
    case 31:
      return "bicyclist";
    case 32:
      return "motorcyclist";
    case 40:
      return "road";
    case 44:
      return "parking";
    case 48:
      return "sidewalk";
    case 49:
      return "other-ground";
    case 50:
      return "building";
    case 51:
      return "fence";
    case 52:
      return "other-structure";
    case 60:
      return "lane-marking";
    case 70:
      return "vegetation";
    case 71:
      return "trunk";
    case 72:
      return "terrain";
    case 80:
      return "pole";
    case 81:
      return "traffic-sign";
    case 99:
      return "other-object";
    case 252:
      return "moving-car";
    case 253:
      return "moving-bicyclist";
    case 254:
      return "moving-person";
    case 255:
      return "moving-motorcyclist";
    case 256:
      return "moving-on-rails";
    case 257:
      return "moving-bus";
    case 258:
      return "moving-truck";
    case 259:
      return "moving-other-vehicle";
    default:
      return "unknown";
  }
}

double ConfusionCounts::precision() const { return ratio(tp, tp + fp); }
double ConfusionCounts::recall() const { return ratio(tp, tp + fn); }
double ConfusionCounts::f1() const { return ratio(2.0 * tp, 2.0 * tp + fp + fn); }
double ConfusionCounts::accuracy() const { return ratio(tp + tn, tp + tn + fp + fn); }
double ConfusionCounts::iouGround() const { return ratio(tp, tp + fp + fn); }

void SegmentationMetrics::addScan(std::span<const std::uint8_t> labels,
                                  std::span<const std::uint16_t> classes) {
  if (labels.size() != classes.size()) {
    throw std::invalid_argument("addScan: " + std::to_string(labels.size()) + " labels for " +
                                std::to_string(classes.size()) + " ground-truth classes");
  }
  ConfusionCounts scan;
  for (std::size_t i = 0; i < labels.size(); ++i) {
    // ALGORITHM 5: only points inside the grid (we leave the others unclassified) count.
    if (labels[i] == static_cast<std::uint8_t>(Label::kUnclassified)) continue;
    const bool predicted_ground = isGroundLabel(labels[i]);
    ClassCounts& per_class = per_class_[classes[i]];
    (predicted_ground ? per_class.ground : per_class.obstacle) += 1;
    switch (groundTruthKind(classes[i])) {
      case GroundTruthKind::kGround:
        (predicted_ground ? scan.tp : scan.fn) += 1;
        break;
      case GroundTruthKind::kNonGround:
        (predicted_ground ? scan.fp : scan.tn) += 1;
        break;
      case GroundTruthKind::kExcluded:
        break;
    }
  }
  pooled_.tp += scan.tp;
  pooled_.fp += scan.fp;
  pooled_.fn += scan.fn;
  pooled_.tn += scan.tn;
  precision_sum_ += scan.precision();
  recall_sum_ += scan.recall();
  ++scans_;
}

double SegmentationMetrics::perScanPrecision() const { return ratio(precision_sum_, scans_); }
double SegmentationMetrics::perScanRecall() const { return ratio(recall_sum_, scans_); }

}  // namespace terragrid
