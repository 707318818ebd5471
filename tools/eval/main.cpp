// terragrid-eval: runs the segmenter over a SemanticKITTI sequence and scores it (ALGORITHM 5).
//   terragrid-eval --sequence DIR [--frames LIST] [--eval LIST] [--config FILE]
//                  [--set key=value]... [--json] [--predictions-out DIR]
//                  [--terrain-gt FILE [--terrain-min-confidence C]]
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <vector>

#include "terragrid/config.hpp"
#include "terragrid/frame_list.hpp"
#include "terragrid/ground_segmenter.hpp"
#include "terragrid/kitti_sequence.hpp"
#include "terragrid/segmentation_metrics.hpp"
#include "terragrid/terrain_accuracy.hpp"

namespace {

struct Options {
  std::string sequence;
  std::string frames;
  std::string eval;
  std::string config;
  std::vector<std::string> overrides;
  bool json = false;
  std::string predictions_out;
  std::string terrain_gt;               // terrain truth raster (terragrid-sim's terrain_gt.bin)
  double terrain_min_confidence = 0.1;  // a cell counts as observed at or above this
};

const char* kUsage =
    "usage: terragrid-eval --sequence DIR [--frames LIST] [--eval LIST] [--config FILE]\n"
    "                      [--set key=value]... [--json] [--predictions-out DIR]\n"
    "                      [--terrain-gt FILE [--terrain-min-confidence C]]\n"
    "Segments a SemanticKITTI sequence offline and scores the labels (and, with --terrain-gt,\n"
    "the terrain heights) against its ground truth.\n"
    "  --sequence DIR          the sequence folder (velodyne/, labels/, poses.txt, calib.txt)\n"
    "  --frames LIST           scans to process, in order (default: all)\n"
    "  --eval LIST             scans to score (default: every processed scan with labels)\n"
    "  --config FILE           a configuration file (default: the built-in defaults, which\n"
    "                          equal config/default.json)\n"
    "  --set key=value         overrides one configuration key (repeatable)\n"
    "  --json                  prints one JSON object instead of the table\n"
    "  --predictions-out DIR   writes DIR/NNNNNN.label, one label byte per point\n"
    "  --terrain-gt FILE       scores the grid's heights against a terrain_gt.bin (terragrid-sim)\n"
    "  --terrain-min-confidence C  cells below this confidence are not scored (default 0.1)\n"
    "  --help, -h              this text\n"
    "  LIST: comma list of scan numbers and ranges, ranges may run down (9-3,2-0)\n";

Options parseArgs(int argc, char** argv) {
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) throw std::invalid_argument(a + " needs a value");
      return argv[++i];
    };
    if (a == "--sequence")
      o.sequence = value();
    else if (a == "--frames")
      o.frames = value();
    else if (a == "--eval")
      o.eval = value();
    else if (a == "--config")
      o.config = value();
    else if (a == "--set")
      o.overrides.push_back(value());
    else if (a == "--json")
      o.json = true;
    else if (a == "--predictions-out")
      o.predictions_out = value();
    else if (a == "--terrain-gt")
      o.terrain_gt = value();
    else if (a == "--terrain-min-confidence") {
      const std::string v = value();
      std::size_t used = 0;
      double c = -1.0;
      try {
        c = std::stod(v, &used);
      } catch (const std::exception&) {
      }
      if (used != v.size() || !(c >= 0.0 && c <= 1.0))
        throw std::invalid_argument("--terrain-min-confidence: \"" + v +
                                    "\" is not a number in [0, 1]");
      o.terrain_min_confidence = c;
    } else if (a == "--help" || a == "-h") {
      std::cout << kUsage;
      std::exit(0);
    } else {
      throw std::invalid_argument("unknown argument " + a);
    }
  }
  if (o.sequence.empty()) throw std::invalid_argument("--sequence DIR is required");
  return o;
}

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const double pos = q * (static_cast<double>(v.size()) - 1.0);
  const auto lo = static_cast<std::size_t>(pos);
  const std::size_t hi = std::min(lo + 1, v.size() - 1);
  return v[lo] + (pos - static_cast<double>(lo)) * (v[hi] - v[lo]);
}

std::string scanFileName(int scan) {
  char name[32];
  std::snprintf(name, sizeof name, "%06d.label", scan);
  return name;
}

int run(const Options& o) {
  using namespace terragrid;
  const Config config =
      o.config.empty() ? configWithOverrides(o.overrides) : loadConfig(o.config, o.overrides);
  const KittiSequence seq(o.sequence);
  const std::vector<int> frames = o.frames.empty() ? seq.scans() : parseFrameList(o.frames);
  for (int f : frames) {
    if (!seq.hasScan(f)) throw KittiError(seq.scanPath(f) + ": no such scan in the sequence");
  }
  std::vector<int> evaluated;
  if (o.eval.empty()) {
    std::set<int> seen;
    for (int f : frames) {
      if (seq.hasLabels(f) && seen.insert(f).second) evaluated.push_back(f);
    }
  } else {
    evaluated = parseFrameList(o.eval);
    for (int f : evaluated) {
      if (std::find(frames.begin(), frames.end(), f) == frames.end()) {
        throw std::invalid_argument("--eval scan " + std::to_string(f) + " is not in --frames");
      }
      if (!seq.hasLabels(f)) throw KittiError(seq.labelPath(f) + ": missing (needed by --eval)");
    }
  }
  const std::set<int> to_score(evaluated.begin(), evaluated.end());
  if (!o.predictions_out.empty()) std::filesystem::create_directories(o.predictions_out);

  // Terrain truth (optional): the grid's height layer is compared with it after every scored scan.
  TerrainRaster terrain_truth;
  TerrainAccuracyOptions terrain_options;
  terrain_options.min_confidence = o.terrain_min_confidence;
  TerrainAccuracy terrain(terrain_options);
  if (!o.terrain_gt.empty()) terrain_truth = readTerrainRaster(o.terrain_gt);

  GroundSegmenter segmenter(config);
  SegmentationMetrics metrics;
  std::vector<double> times;
  std::map<std::string, std::vector<double>> stage_times;
  // The label buffer is ours (the caller's), held across scans like the server's: faulted in
  // before the first scan, as the segmenter faults in its own per-point buffers. A fresh page
  // cost about 15 us of CPU on the team's VM, and a 124 k-point scan's labels are 30 pages: they
  // were 0.5 ms of the first scan's timing_ms (bench_segmentation's BM_FirstScan reuses its
  // buffer, so it never paid them). Non-zero: a zero fill of fresh memory may become calloc.
  constexpr std::size_t kTypicalPoints = 160000;
  std::vector<std::uint8_t> labels(kTypicalPoints, 1);
  // A scan processed more than once is scored at its last processing.
  std::map<int, std::size_t> last_index;
  for (std::size_t k = 0; k < frames.size(); ++k) last_index[frames[k]] = k;
  for (std::size_t k = 0; k < frames.size(); ++k) {
    const int f = frames[k];
    const PointCloud cloud = seq.readScan(f);
    segmenter.process(cloud, seq.pose(f), labels);
    const SegmentationTiming& t = segmenter.lastTiming();
    times.push_back(t.total_ms);
    forEachStage(t, [&](const char* stage, double ms) { stage_times[stage].push_back(ms); });
    if (!o.predictions_out.empty()) {
      const auto path = std::filesystem::path(o.predictions_out) / scanFileName(f);
      std::ofstream out(path, std::ios::binary);
      out.write(reinterpret_cast<const char*>(labels.data()),
                static_cast<std::streamsize>(labels.size()));
      if (!out) throw std::runtime_error(path.string() + ": write failed");
    }
    if (to_score.count(f) && last_index[f] == k) {
      metrics.addScan(labels, seq.readLabels(f, cloud.size()));
      if (!o.terrain_gt.empty()) {
        terrain.addSnapshot(segmenter.snapshot(), seq.pose(f).translation().head<2>(),
                            terrain_truth);
      }
    }
  }

  const auto& p = metrics.pooled();
  nlohmann::json j;
  j["sequence"] = o.sequence;
  j["frames"] = frames;
  j["evaluated"] = evaluated;
  j["tp"] = p.tp;
  j["fp"] = p.fp;
  j["fn"] = p.fn;
  j["tn"] = p.tn;
  j["precision"] = p.precision();
  j["recall"] = p.recall();
  j["f1"] = p.f1();
  j["accuracy"] = p.accuracy();
  j["iou_ground"] = p.iouGround();
  j["per_scan_precision"] = metrics.perScanPrecision();
  j["per_scan_recall"] = metrics.perScanRecall();
  nlohmann::json classes = nlohmann::json::object();
  for (const auto& [id, counts] : metrics.perClass()) {
    classes[std::to_string(id)] = {{"name", semanticClassName(id)},
                                   {"ground", counts.ground},
                                   {"obstacle", counts.obstacle},
                                   {"total", counts.total()}};
  }
  j["per_class"] = classes;
  j["timing_ms"] = {{"median", percentile(times, 0.5)},
                    {"p90", percentile(times, 0.9)},
                    {"max", times.empty() ? 0.0 : *std::max_element(times.begin(), times.end())}};
  j["thread_count"] = config.segmentation.thread_count;
  nlohmann::json stages = nlohmann::json::object();
  for (const auto& [name, values] : stage_times) stages[name] = percentile(values, 0.5);
  j["stage_ms_median"] = stages;
  if (!o.terrain_gt.empty()) {
    const TerrainErrorStats t = terrain.overall();
    j["terrain_rmse_m"] = t.rmse_m;
    j["terrain_mae_m"] = t.mae_m;
    j["terrain_p95_m"] = t.p95_m;
    j["terrain_bias_m"] = t.bias_m;
    j["terrain_coverage"] = t.coverage;
    j["terrain_min_confidence"] = o.terrain_min_confidence;
    j["terrain_coverage_radius_m"] = terrain_options.coverage_radius_m;
    // Within the coverage radius only: RMSE and the share of observed cells > 0.3 m off.
    const TerrainErrorStats w = terrain.within();
    j["terrain_rmse_within_m"] = w.rmse_m;
    j["terrain_off_share_within"] = w.off_share;
    j["terrain_off_threshold_m"] = terrain_options.off_threshold_m;
    nlohmann::json bands = nlohmann::json::array();
    for (const TerrainBandStats& b : terrain.bands()) {
      bands.push_back({{"from_m", b.from_m},
                       {"to_m", b.to_m},
                       {"rmse_m", b.stats.rmse_m},
                       {"mae_m", b.stats.mae_m},
                       {"p95_m", b.stats.p95_m},
                       {"bias_m", b.stats.bias_m},
                       {"coverage", b.stats.coverage},
                       {"observed_cells", b.stats.observed}});
    }
    j["terrain_by_band"] = bands;
  }

  if (o.json) {
    std::cout << j.dump() << "\n";
    return 0;
  }
  std::printf("terragrid-eval: %s, %zu scans processed, %zu scored\n", o.sequence.c_str(),
              frames.size(), evaluated.size());
  std::printf("  precision %.4f  recall %.4f  F1 %.4f  accuracy %.4f  IoU_ground %.4f\n",
              p.precision(), p.recall(), p.f1(), p.accuracy(), p.iouGround());
  std::printf("  TP %llu  FP %llu  FN %llu  TN %llu  (pooled over the scored scans)\n",
              static_cast<unsigned long long>(p.tp), static_cast<unsigned long long>(p.fp),
              static_cast<unsigned long long>(p.fn), static_cast<unsigned long long>(p.tn));
  std::printf("  per scan (Patchwork++ protocol): precision %.4f  recall %.4f\n",
              metrics.perScanPrecision(), metrics.perScanRecall());
  std::printf("  segmentation ms per scan: median %.2f  p90 %.2f  max %.2f  (%d threads)\n",
              j["timing_ms"]["median"].get<double>(), j["timing_ms"]["p90"].get<double>(),
              j["timing_ms"]["max"].get<double>(), config.segmentation.thread_count);
  std::printf("  %-20s %9s %10s %10s\n", "class", "ground%", "obstacle%", "points");
  for (const auto& [id, counts] : metrics.perClass()) {
    const double total = static_cast<double>(counts.total());
    std::printf("  %-20s %9.2f %10.2f %10llu\n", semanticClassName(id),
                total > 0 ? 100.0 * counts.ground / total : 0.0,
                total > 0 ? 100.0 * counts.obstacle / total : 0.0,
                static_cast<unsigned long long>(counts.total()));
  }
  if (!o.terrain_gt.empty()) {
    const TerrainErrorStats t = terrain.overall();
    std::printf(
        "  terrain height vs truth (cells with confidence >= %.2f, pooled over scored scans):\n",
        o.terrain_min_confidence);
    std::printf("  %-10s %8s %8s %8s %8s %9s\n", "band", "RMSE m", "MAE m", "p95 m", "bias m",
                "coverage");
    std::printf("  %-10s %8.3f %8.3f %8.3f %+8.3f %9.3f  (coverage within %.0f m)\n", "all",
                t.rmse_m, t.mae_m, t.p95_m, t.bias_m, t.coverage,
                terrain_options.coverage_radius_m);
    for (const TerrainBandStats& b : terrain.bands()) {
      char name[32];
      std::snprintf(name, sizeof name, "%.0f-%.0f m", b.from_m, b.to_m);
      std::printf("  %-10s %8.3f %8.3f %8.3f %+8.3f %9.3f\n", name, b.stats.rmse_m, b.stats.mae_m,
                  b.stats.p95_m, b.stats.bias_m, b.stats.coverage);
    }
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    return run(parseArgs(argc, argv));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "terragrid-eval: %s\n", e.what());
    return 1;
  }
}
