#include "terragrid/sliding_grid.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace terragrid {

namespace {
int wrap(int i, int n) {
  const int m = i % n;
  return m < 0 ? m + n : m;
}
}  // namespace

Eigen::Vector2d GridSnapshot::cellCentre(int r, int c) const {
  const double half = 0.5 * length();
  return {position.x() + half - (r + 0.5) * resolution,
          position.y() + half - (c + 0.5) * resolution};
}

bool GridSnapshot::cellOf(double x, double y, int& r, int& c) const {
  const double half = 0.5 * length();
  const double u = position.x() + half - x;
  const double v = position.y() + half - y;
  if (!(u >= 0.0 && v >= 0.0 && u < length() && v < length())) return false;
  r = static_cast<int>(u / resolution);
  c = static_cast<int>(v / resolution);
  return r < cells && c < cells;
}

SlidingGrid::SlidingGrid(int cells, double resolution, PlaneArena* arena)
    : cells_(cells), resolution_(resolution), length_(cells * resolution), arena_(arena) {
  if (cells < 5) throw std::invalid_argument("SlidingGrid needs at least 5 cells per side");
  if (!(resolution > 0.0)) throw std::invalid_argument("SlidingGrid resolution must be > 0");
  rebuildLookup();
}

int SlidingGrid::addLayer(const std::string& name, float initial) {
  if (layerId(name) >= 0) throw std::invalid_argument("SlidingGrid layer exists: " + name);
  names_.push_back(name);
  initial_.push_back(initial);
  layers_.emplace_back(static_cast<std::size_t>(cells_) * cells_, initial,
                       PlaneAllocator<float>(arena_));
  return static_cast<int>(names_.size()) - 1;
}

int SlidingGrid::layerId(const std::string& name) const {
  for (std::size_t i = 0; i < names_.size(); ++i) {
    if (names_[i] == name) return static_cast<int>(i);
  }
  return -1;
}

void SlidingGrid::forget() {
  initialized_ = false;
  position_ = Eigen::Vector2d::Zero();
  r0_ = c0_ = 0;
  rebuildLookup();
  for (std::size_t i = 0; i < layers_.size(); ++i) {
    std::fill(layers_[i].begin(), layers_[i].end(), initial_[i]);
  }
}

void SlidingGrid::place(double x, double y) {
  position_ = {x, y};
  r0_ = c0_ = 0;
  rebuildLookup();
  for (std::size_t i = 0; i < layers_.size(); ++i) {
    std::fill(layers_[i].begin(), layers_[i].end(), initial_[i]);
  }
  initialized_ = true;
}

void SlidingGrid::fill(int layer_id, float value) {
  auto& layer = layers_[static_cast<std::size_t>(layer_id)];
  std::fill(layer.begin(), layer.end(), value);
}

Eigen::Vector2d SlidingGrid::shiftFor(double x, double y) const {
  // Appendix A.2: the displacement rounded to whole cells, halves away from zero (std::trunc is
  // the int conversion of before, without its overflow on a far jump).
  auto cellsOf = [this](double d) {
    const double k = d / resolution_;
    return std::trunc(k + 0.5 * (k > 0 ? 1 : -1));
  };
  return {cellsOf(x - position_.x()), cellsOf(y - position_.y())};
}

void SlidingGrid::applyShift(const Eigen::Vector2d& shift) {
  position_ += shift * resolution_;
  // The same map point moves from logical row r to r + k; its storage must not move. fmod of a
  // whole double is exact and below cells_, so this is the integer remainder of any shift.
  r0_ = wrap(r0_ - static_cast<int>(std::fmod(shift.x(), cells_)), cells_);
  c0_ = wrap(c0_ - static_cast<int>(std::fmod(shift.y(), cells_)), cells_);
  rebuildLookup();
}

void SlidingGrid::rebuildLookup() {
  row_offset_.resize(static_cast<std::size_t>(cells_));
  col_index_.resize(static_cast<std::size_t>(cells_));
  for (int i = 0; i < cells_; ++i) {
    row_offset_[static_cast<std::size_t>(i)] = wrap(i + r0_, cells_) * cells_;
    col_index_[static_cast<std::size_t>(i)] = wrap(i + c0_, cells_);
  }
}

bool SlidingGrid::cellOf(double x, double y, int& r, int& c) const {
  // As grid_map computes it: inside when 0 <= X + L/2 - x < L, index by truncation.
  const double half = 0.5 * length_;
  const double u = -((x - position_.x()) - half);
  const double v = -((y - position_.y()) - half);
  if (!(u >= 0.0 && v >= 0.0 && u < length_ && v < length_)) return false;
  r = static_cast<int>(-(((x - half) - position_.x()) / resolution_));
  c = static_cast<int>(-(((y - half) - position_.y()) / resolution_));
  return r >= 0 && c >= 0 && r < cells_ && c < cells_;
}

Eigen::Vector2d SlidingGrid::cellCentre(int r, int c) const {
  const double half = 0.5 * length_;
  return {position_.x() + half - (r + 0.5) * resolution_,
          position_.y() + half - (c + 0.5) * resolution_};
}

GridSnapshot SlidingGrid::snapshot(const std::string& height_layer,
                                   const std::string& confidence_layer,
                                   const std::string& obstacle_layer,
                                   const std::string& observed_layer) const {
  GridSnapshot s;
  s.cells = cells_;
  s.resolution = resolution_;
  s.position = position_;
  s.initialized = initialized_;
  auto copy = [this](const std::string& name, std::vector<float>& out) {
    const int id = layerId(name);
    if (id < 0) return;
    const float* src = layer(id);
    out.resize(static_cast<std::size_t>(cells_) * cells_);
    for (int r = 0; r < cells_; ++r) {
      const float* row = src + row_offset_[static_cast<std::size_t>(r)];
      float* dst = out.data() + static_cast<std::size_t>(r) * cells_;
      for (int c = 0; c < cells_; ++c) dst[c] = row[col_index_[static_cast<std::size_t>(c)]];
    }
  };
  copy(height_layer, s.height);
  copy(confidence_layer, s.confidence);
  copy(obstacle_layer, s.obstacles);
  copy(observed_layer, s.observed);
  return s;
}

std::size_t SlidingGrid::memoryBytes() const {
  std::size_t bytes = sizeof(*this);
  for (const auto& l : layers_) bytes += heapBytes(l);  // in an arena: its owner counts it
  bytes += (row_offset_.capacity() + col_index_.capacity()) * sizeof(int);
  return bytes;
}

}  // namespace terragrid
