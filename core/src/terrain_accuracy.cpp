#include "terragrid/terrain_accuracy.hpp"

#include <bit>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <sstream>

namespace terragrid {

namespace {

constexpr std::size_t kHistogramBins = 20001;  // 1 mm bins up to 20 m, then one open bin
constexpr double kBinWidth = 0.001;
static_assert(std::endian::native == std::endian::little,
              "terrain_gt.bin is little-endian float32");

}  // namespace

double TerrainRaster::heightAt(double x, double y) const {
  if (cols < 2 || rows < 2 || resolution <= 0.0) return std::numeric_limits<double>::quiet_NaN();
  const double u = (x - origin_x) / resolution, v = (y - origin_y) / resolution;
  if (!(u >= 0.0 && v >= 0.0 && u <= cols - 1 && v <= rows - 1))
    return std::numeric_limits<double>::quiet_NaN();
  const int i = std::min(static_cast<int>(u), cols - 2),
            j = std::min(static_cast<int>(v), rows - 2);
  const double fu = u - i, fv = v - j;
  const float* r0 = &height[static_cast<std::size_t>(j) * cols + i];
  const float* r1 = r0 + cols;
  return (1 - fv) * ((1 - fu) * r0[0] + fu * r0[1]) + fv * ((1 - fu) * r1[0] + fu * r1[1]);
}

TerrainRaster readTerrainRaster(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw TerrainRasterError(path + ": cannot open the terrain raster");
  std::string header;
  if (!std::getline(in, header))
    throw TerrainRasterError(path + ": empty file, expected a JSON header line");
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(header);
  } catch (const nlohmann::json::parse_error& e) {
    throw TerrainRasterError(path + ": the first line is not a JSON header: " + e.what());
  }
  TerrainRaster r;
  try {
    if (j.value("format", "") != "terragrid-terrain-gt")
      throw TerrainRasterError(path + ": header format is not \"terragrid-terrain-gt\"");
    if (j.value("version", 0) != 1)
      throw TerrainRasterError(path + ": unsupported version (expected 1)");
    if (j.value("dtype", "") != "float32-le")
      throw TerrainRasterError(path + ": dtype must be \"float32-le\"");
    const auto& o = j.at("origin");
    if (!o.is_array() || o.size() != 2) throw TerrainRasterError(path + ": origin must be [x, y]");
    r.origin_x = o[0].get<double>();
    r.origin_y = o[1].get<double>();
    r.resolution = j.at("resolution").get<double>();
    r.cols = j.at("cols").get<int>();
    r.rows = j.at("rows").get<int>();
  } catch (const nlohmann::json::exception& e) {
    throw TerrainRasterError(path + ": bad header: " + e.what());
  }
  if (!(r.resolution > 0.0) || !std::isfinite(r.origin_x) || !std::isfinite(r.origin_y))
    throw TerrainRasterError(path + ": resolution must be > 0 and the origin finite");
  if (r.cols < 2 || r.rows < 2 || static_cast<double>(r.cols) * r.rows > 4e8)
    throw TerrainRasterError(path + ": cols and rows must be at least 2 (and at most 4e8 samples)");
  const std::size_t n = static_cast<std::size_t>(r.cols) * static_cast<std::size_t>(r.rows);
  r.height.resize(n);
  in.read(reinterpret_cast<char*>(r.height.data()),
          static_cast<std::streamsize>(n * sizeof(float)));
  if (static_cast<std::size_t>(in.gcount()) != n * sizeof(float))
    throw TerrainRasterError(path + ": truncated: expected " + std::to_string(n) +
                             " float32 samples");
  if (in.peek() != std::char_traits<char>::eof())
    throw TerrainRasterError(path + ": trailing bytes after " + std::to_string(n) + " samples");
  return r;
}

void writeTerrainRaster(const std::string& path, const TerrainRaster& r) {
  if (static_cast<std::size_t>(r.cols) * static_cast<std::size_t>(r.rows) != r.height.size() ||
      r.cols < 2 || r.rows < 2 || !(r.resolution > 0.0))
    throw TerrainRasterError(path +
                             ": inconsistent raster (cols · rows != samples, or resolution <= 0)");
  nlohmann::json j;
  j["format"] = "terragrid-terrain-gt";
  j["version"] = 1;
  j["origin"] = {r.origin_x, r.origin_y};
  j["resolution"] = r.resolution;
  j["cols"] = r.cols;
  j["rows"] = r.rows;
  j["dtype"] = "float32-le";
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) throw TerrainRasterError(path + ": cannot write");
  out << j.dump() << '\n';
  out.write(reinterpret_cast<const char*>(r.height.data()),
            static_cast<std::streamsize>(r.height.size() * sizeof(float)));
  if (!out) throw TerrainRasterError(path + ": write failed");
}

void TerrainAccuracy::Accumulator::add(double error) {
  ++observed;
  sum += error;
  sum_abs += std::abs(error);
  sum_sq += error * error;
  if (histogram.empty()) histogram.assign(kHistogramBins, 0);
  const double b = std::abs(error) / kBinWidth;
  ++histogram[b >= kHistogramBins - 1 ? kHistogramBins - 1 : static_cast<std::size_t>(b)];
}

TerrainErrorStats TerrainAccuracy::Accumulator::stats() const {
  TerrainErrorStats s;
  s.observed = observed;
  s.cells = cells;
  s.coverage = cells > 0 ? static_cast<double>(observed) / static_cast<double>(cells) : 0.0;
  if (observed == 0) return s;
  const double n = static_cast<double>(observed);
  s.rmse_m = std::sqrt(sum_sq / n);
  s.mae_m = sum_abs / n;
  s.bias_m = sum / n;
  // The upper edge of the bin holding the 95th percentile.
  const std::uint64_t rank = static_cast<std::uint64_t>(std::ceil(0.95 * n));
  std::uint64_t seen = 0;
  for (std::size_t b = 0; b < histogram.size(); ++b) {
    seen += histogram[b];
    if (seen >= rank) {
      s.p95_m = (static_cast<double>(b) + 1.0) * kBinWidth;
      break;
    }
  }
  return s;
}

TerrainAccuracy::TerrainAccuracy(TerrainAccuracyOptions options) : options_(std::move(options)) {
  const auto& e = options_.band_edges_m;
  if (e.size() < 2)
    throw std::invalid_argument("TerrainAccuracy: at least two band edges are needed");
  for (std::size_t i = 1; i < e.size(); ++i)
    if (!(e[i] > e[i - 1]))
      throw std::invalid_argument("TerrainAccuracy: band edges must increase");
  if (!(options_.min_confidence >= 0.0 && options_.min_confidence <= 1.0))
    throw std::invalid_argument("TerrainAccuracy: min_confidence must be in [0, 1]");
  bands_.resize(e.size() - 1);
}

void TerrainAccuracy::addSnapshot(const GridSnapshot& grid, const Eigen::Vector2d& vehicle_xy,
                                  const TerrainRaster& truth) {
  if (!grid.initialized || grid.cells <= 0) return;
  const std::size_t n = static_cast<std::size_t>(grid.cells) * static_cast<std::size_t>(grid.cells);
  if (grid.height.size() != n || grid.confidence.size() != n)
    throw std::invalid_argument(
        "TerrainAccuracy: the snapshot needs its height and confidence layers");
  ++snapshots_;
  const auto& edges = options_.band_edges_m;
  const double outer = edges.back();
  const double cov2 = options_.coverage_radius_m * options_.coverage_radius_m;
  for (int r = 0; r < grid.cells; ++r) {
    for (int c = 0; c < grid.cells; ++c) {
      const Eigen::Vector2d p = grid.cellCentre(r, c);
      const double d2 = (p - vehicle_xy).squaredNorm();
      if (d2 >= outer * outer || d2 < edges.front() * edges.front()) continue;
      const double truth_z = truth.heightAt(p.x(), p.y());
      if (!std::isfinite(truth_z)) continue;
      const double d = std::sqrt(d2);
      std::size_t band = 0;
      while (band + 1 < bands_.size() && d >= edges[band + 1]) ++band;
      const std::size_t k = static_cast<std::size_t>(r) * grid.cells + c;
      const bool observed =
          grid.confidence[k] >= options_.min_confidence && std::isfinite(grid.height[k]);
      ++bands_[band].cells;
      ++overall_.cells;
      if (d2 < cov2) {
        ++coverage_cells_;
        if (observed) ++coverage_observed_;
      }
      if (!observed) continue;
      const double error = static_cast<double>(grid.height[k]) - truth_z;
      bands_[band].add(error);
      overall_.add(error);
      if (d2 < cov2) {
        within_.add(error);
        within_off_ += std::abs(error) > options_.off_threshold_m;
      }
    }
  }
}

TerrainErrorStats TerrainAccuracy::overall() const {
  TerrainErrorStats s = overall_.stats();
  s.cells = coverage_cells_;
  s.coverage = coverage_cells_ > 0
                   ? static_cast<double>(coverage_observed_) / static_cast<double>(coverage_cells_)
                   : 0.0;
  return s;
}

TerrainErrorStats TerrainAccuracy::within() const {
  TerrainErrorStats s = overall();
  const TerrainErrorStats w = within_.stats();
  s.observed = w.observed;
  s.rmse_m = w.rmse_m;
  s.mae_m = w.mae_m;
  s.p95_m = w.p95_m;
  s.bias_m = w.bias_m;
  s.off_share =
      w.observed > 0 ? static_cast<double>(within_off_) / static_cast<double>(w.observed) : 0.0;
  return s;
}

std::vector<TerrainBandStats> TerrainAccuracy::bands() const {
  std::vector<TerrainBandStats> out;
  for (std::size_t i = 0; i < bands_.size(); ++i)
    out.push_back({options_.band_edges_m[i], options_.band_edges_m[i + 1], bands_[i].stats()});
  return out;
}

}  // namespace terragrid
