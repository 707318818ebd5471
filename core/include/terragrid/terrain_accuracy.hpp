#pragma once
// Terrain accuracy: how close the grid's height layer is to the true ground.
//
// The truth is a TerrainRaster (written by terragrid-sim as terrain_gt.bin): a regular grid of
// float32 heights with a one-line JSON header. TerrainAccuracy compares a GridSnapshot with it
// after every scored scan: every cell whose confidence is at least `min_confidence` and whose
// centre lies within the outermost band edge of the vehicle is an observed cell; its error is
// height − truth(cell centre) (bilinear in the raster). Statistics are pooled over all scans:
// RMSE, mean absolute error, the 95th percentile of |error| (1 mm histogram bins), the signed
// mean, and coverage = observed cells / cells with truth, overall within `coverage_radius_m`
// and per distance band.
//
// terrain_gt.bin layout: line 1 is a JSON object terminated by '\n':
//   {"format": "terragrid-terrain-gt", "version": 1, "origin": [x0, y0], "resolution": r,
//    "cols": C, "rows": R, "dtype": "float32-le"}
// then R·C little-endian float32, row-major: sample (j, i) (row j, column i) is the height at
// map (x0 + i·r, y0 + j·r). NaN marks no truth.
#include <Eigen/Core>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "terragrid/sliding_grid.hpp"

namespace terragrid {

class TerrainRasterError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct TerrainRaster {
  double origin_x = 0.0;  // map x of column 0
  double origin_y = 0.0;  // map y of row 0
  double resolution = 0.0;
  int cols = 0;
  int rows = 0;
  std::vector<float> height;  // rows · cols, row-major

  // Bilinear height at a map position; NaN outside the raster or next to a NaN sample.
  double heightAt(double x, double y) const;
  float& at(int row, int col) { return height[static_cast<std::size_t>(row) * cols + col]; }
};

// Throws TerrainRasterError naming the file and what is wrong.
TerrainRaster readTerrainRaster(const std::string& path);
void writeTerrainRaster(const std::string& path, const TerrainRaster& raster);

struct TerrainAccuracyOptions {
  double min_confidence = 0.1;      // a cell counts as observed at or above this confidence
  double coverage_radius_m = 40.0;  // the overall coverage is measured within this radius
  double off_threshold_m = 0.3;     // within() counts observed cells more than this off
  std::vector<double> band_edges_m = {0.0, 10.0, 20.0, 40.0, 60.0};
};

struct TerrainErrorStats {
  std::uint64_t observed = 0;  // cell comparisons (pooled over scans)
  std::uint64_t cells = 0;     // cells with truth in the area (pooled over scans)
  double rmse_m = 0.0;
  double mae_m = 0.0;
  double p95_m = 0.0;
  double bias_m = 0.0;  // mean signed error (grid − truth)
  double coverage = 0.0;
  double off_share = 0.0;  // within(): observed cells more than off_threshold_m off / observed
};

struct TerrainBandStats {
  double from_m = 0.0, to_m = 0.0;
  TerrainErrorStats stats;
};

class TerrainAccuracy {
 public:
  explicit TerrainAccuracy(TerrainAccuracyOptions options = {});

  // Compares one snapshot with the truth; `vehicle_xy` is the centre the distances are taken
  // from (the vehicle's map position).
  void addSnapshot(const GridSnapshot& grid, const Eigen::Vector2d& vehicle_xy,
                   const TerrainRaster& truth);

  std::size_t snapshots() const { return snapshots_; }
  // Errors of every observed cell within the outermost band edge; coverage within
  // coverage_radius_m.
  TerrainErrorStats overall() const;
  std::vector<TerrainBandStats> bands() const;
  // Errors of the observed cells within coverage_radius_m only, with their off_share (issue 13
  // measures the terrain there: RMSE ≤ 0.2 m, ≤ 1 % of the confident cells > 0.3 m off).
  TerrainErrorStats within() const;
  const TerrainAccuracyOptions& options() const { return options_; }

 private:
  struct Accumulator {
    std::uint64_t observed = 0, cells = 0;
    double sum = 0.0, sum_abs = 0.0, sum_sq = 0.0;
    std::vector<std::uint64_t> histogram;  // |error| in 1 mm bins, the last bin open-ended
    void add(double error);
    TerrainErrorStats stats() const;
  };
  TerrainAccuracyOptions options_;
  std::vector<Accumulator> bands_;
  Accumulator overall_, within_;
  std::uint64_t coverage_cells_ = 0, coverage_observed_ = 0, within_off_ = 0;
  std::size_t snapshots_ = 0;
};

}  // namespace terragrid
