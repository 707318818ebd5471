#pragma once
// RoadPath: the centre line of the road the vehicle drives along, built from straight and
// circular segments and kept as a dense polyline (0.5 m chords: under 2 mm off a 20 m arc).
// It answers "where along the road and how far to the side is this point" (projection), which
// the terrain uses for the road profile and the scene for placing objects.
// A closed path (a circuit) ends where it starts, with the same heading: arclengths wrap
// (s and s + length are the same place) and the projection is continuous across the seam, so a
// drive can go round it lap after lap.
#include <Eigen/Core>
#include <algorithm>
#include <vector>

namespace terragrid::sim {

struct PathSegment {
  double length_m = 0.0;
  double curvature = 0.0;  // 1 / radius, positive turning left; 0 for a straight
};

class RoadPath {
 public:
  RoadPath() = default;
  // `band_m` is the widest lateral offset project() must answer for. `closed`: the segments
  // must end within 1 cm of the start, heading the same way within 0.01° (else
  // std::invalid_argument saying how far off they end).
  RoadPath(const Eigen::Vector2d& start, double heading_rad,
           const std::vector<PathSegment>& segments, double band_m, double step_m = 0.5,
           bool closed = false);

  bool empty() const { return points_.size() < 2; }
  bool closed() const { return closed_; }
  double length() const { return length_; }
  double step() const { return step_; }
  std::size_t vertexCount() const { return points_.size(); }
  const Eigen::Vector2d& vertex(std::size_t i) const { return points_[i]; }
  // Position and heading (rad) at arclength s, clamped to [0, length] (closed: wrapped).
  Eigen::Vector2d point(double s) const;
  double heading(double s) const;
  // Unit vector to the left of the direction of travel at s.
  Eigen::Vector2d left(double s) const;
  // Position at arclength s and lateral offset n (left positive).
  Eigen::Vector2d at(double s, double n) const { return point(s) + n * left(s); }

  // Where a projection landed: a caller projecting many nearby points (the samples along one
  // ray) keeps one and passes it back, and the next projection within a metre starts from
  // there instead of the index. Empty until a projection succeeds.
  struct Cursor {
    int chord = -1;
    Eigen::Vector2d at = Eigen::Vector2d::Zero();
  };

  // Arclength s and signed lateral offset n (left positive) of the nearest centre-line point;
  // false if the point is farther than band_m from the line. Assumes curve radii exceed the
  // band by a metre. On a closed path s is in [0, length).
  bool project(const Eigen::Vector2d& p, double& s, double& n, Cursor* cursor = nullptr) const;

  // Whether project() can succeed anywhere in the box [lo, hi]: false when every point of it is
  // known to be farther than band_m from the line (from the index, so cheap, and conservative).
  bool mayReach(const Eigen::Vector2d& lo, const Eigen::Vector2d& hi) const;

  Eigen::Vector2d boundsMin() const { return min_; }
  Eigen::Vector2d boundsMax() const { return max_; }

 private:
  std::vector<Eigen::Vector2d> points_;  // samples every step_ metres
  struct Chord {
    Eigen::Vector2d a, d;  // start, and end − start
    double inv_len2;       // 1 / |d|²
    double inv_len;        // 1 / |d|
    // Normal of the bisector at a (the sum of this and the previous chord's unit directions):
    // points p with (p − a) · start_normal < 0 are nearer the previous chord.
    Eigen::Vector2d start_normal;
  };
  std::vector<Chord> chords_;
  double step_ = 0.5;
  double length_ = 0.0;
  double band_ = 0.0;
  bool closed_ = false;
  Eigen::Vector2d min_ = Eigen::Vector2d::Zero(), max_ = Eigen::Vector2d::Zero();
  // Uniform 0.5 m grid over the bounds (+ band): per cell the chord nearest to its centre (−1 if
  // none within the band + kHintMargin). project() starts there and walks along the polyline.
  // Stored sparsely, in tiles of kTile × kTile cells only where the band reaches: a circuit of
  // 10 km round a 4 × 1.5 km box needs ~10 MB instead of ~120 MB for the whole box.
  static constexpr double index_cell_ = 0.5;
  static constexpr double kHintMargin = 0.5;      // beyond the band, > the half diagonal of a cell
  static constexpr double inv_index_cell_ = 2.0;  // exact, so u = (x − x0) · 2 is (x − x0) / 0.5
  static constexpr int kTileBits = 6, kTile = 1 << kTileBits;  // 32 m tiles
  Eigen::Vector2d index_origin_ = Eigen::Vector2d::Zero();
  int index_cols_ = 0, index_rows_ = 0;
  int tile_cols_ = 0;
  std::vector<int> tile_of_;  // per tile: offset of its kTile² hints in hints_, −1 for none
  std::vector<int> hints_;
  // The hint of index cell (c, r), inside the index.
  int hint(int c, int r) const {
    const int t =
        tile_of_[static_cast<std::size_t>(r >> kTileBits) * tile_cols_ + (c >> kTileBits)];
    return t < 0 ? -1
                 : hints_[static_cast<std::size_t>(t) + ((r & (kTile - 1)) << kTileBits) +
                          (c & (kTile - 1))];
  }
  double wrap(double s) const;  // s into [0, length) on a closed path, clamped otherwise
  // Squared distance from p to chord i, and the fraction along it of the nearest point.
  double chordDistance2(std::size_t i, const Eigen::Vector2d& p, double& f) const {
    const Chord& c = chords_[i];
    f = std::clamp((p - c.a).dot(c.d) * c.inv_len2, 0.0, 1.0);
    return (p - (c.a + f * c.d)).squaredNorm();
  }
};

}  // namespace terragrid::sim
