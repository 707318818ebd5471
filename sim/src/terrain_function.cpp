#include "terragrid/sim/terrain_function.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <numbers>

namespace terragrid::sim {

namespace {

double smoothstep(double u) {
  u = std::clamp(u, 0.0, 1.0);
  return u * u * (3.0 - 2.0 * u);
}

constexpr double kTwoPi = 2.0 * std::numbers::pi;
constexpr double kRound = 6755399441055744.0;  // 1.5 · 2^52: x + kRound − kRound rounds x

// sin(2π a) for a in [-1/4, 1/4] turns: the odd Taylor polynomial of sin to the 13th power
// (~4e-8 absolute), its coefficients scaled to turns, in Estrin's scheme (7 dependent
// operations instead of Horner's 14). For doubles and for lanes of them.
template <class T>
[[gnu::always_inline]] inline T sinTurnsPolynomial(T a) {
  constexpr double k1 = kTwoPi, k2 = k1 * k1;
  constexpr double c1 = k1, c3 = -c1 * k2 / 6, c5 = -c3 * k2 / 20, c7 = -c5 * k2 / 42;
  constexpr double c9 = -c7 * k2 / 72, c11 = -c9 * k2 / 110, c13 = -c11 * k2 / 156;
  const T w = a * a, w2 = w * w, w4 = w2 * w2;
  const T p01 = c1 + w * c3;
  const T p23 = c5 + w * c7;
  const T p45 = c9 + w * c11;
  return a * ((p01 + w2 * p23) + w4 * (p45 + w2 * c13));
}

// sin of u turns (2π u radians) to ~4e-8 absolute; the waves are the definition of the terrain,
// so this is exact by construction, and 4x faster than std::sin. Branch-free, so the wave sums
// vectorize: reduce to [-1/2, 1/2] turns, fold into [-1/4, 1/4] (sin(π − x) = sin x).
double sinTurns(double u) {
  u -= (u + kRound) - kRound;
  const double a = 0.25 - std::abs(0.25 - std::abs(u));
  return sinTurnsPolynomial(std::copysign(a, u));
}

double fastSin(double x) { return sinTurns(x * (1.0 / kTwoPi)); }

double waves(const std::vector<PlaneWave>& ws, double x, double y) {
  double z = 0.0;
  for (const PlaneWave& w : ws) z += w.amplitude * fastSin(w.k.x() * x + w.k.y() * y + w.phase);
  return z;
}

// Ramp height at road coordinates, 0 outside it.
double rampHeight(const Ramp& r, double s, double n) {
  if (std::abs(n - r.offset_m) > 0.5 * r.width_m) return 0.0;
  const double u = std::abs(s - r.s) - 0.5 * r.top_m;  // distance beyond the top's end
  if (u <= 0.0) return r.height_m;
  if (u >= r.length_m) return 0.0;
  return r.height_m * (1.0 - u / r.length_m);
}

}  // namespace

void TerrainFunction::finalize() {
  const double a = slope_azimuth_deg * std::numbers::pi / 180.0;
  const double g = std::tan(slope_deg * std::numbers::pi / 180.0);
  slope_gradient_ = g * Eigen::Vector2d(std::cos(a), std::sin(a));
  band_ = road.enabled ? road.band() : 0.0;
  wave_amp_.clear(), wave_kx_.clear(), wave_ky_.clear(), wave_phase_.clear();
  // In turns (cycles per metre, cycles): the sum needs no conversion to radians.
  auto add = [&](const PlaneWave& w) {
    wave_amp_.push_back(w.amplitude);
    wave_kx_.push_back(w.k.x() * (1.0 / kTwoPi));
    wave_ky_.push_back(w.k.y() * (1.0 / kTwoPi));
    wave_phase_.push_back(w.phase * (1.0 / kTwoPi));
  };
  if (base_kind == BaseKind::kHills)
    for (const PlaneWave& w : hills) add(w);
  for (const PlaneWave& w : roughness) add(w);
  // Padded with silent waves (0 · sin 0 adds an exact 0) to whole groups of lanes.
  while (wave_amp_.size() % kWaveLanes != 0)
    wave_amp_.push_back(0.0), wave_kx_.push_back(0.0), wave_ky_.push_back(0.0),
        wave_phase_.push_back(0.0);
  centre_z_.clear();
  if (!path.empty()) {
    for (std::size_t i = 0; i < path.vertexCount(); ++i) {
      const Eigen::Vector2d c = path.vertex(i);
      double z = base_z;
      if (base_kind == BaseKind::kSlope) z += slope_gradient_.dot(c);
      if (base_kind == BaseKind::kHills) z += waves(hills, c.x(), c.y());
      centre_z_.push_back(z);
    }
  }
  for (const Ditch& d : ditches) band_ = std::max(band_, std::abs(d.offset_m) + 0.5 * d.width_m);
  for (const Ramp& r : ramps) band_ = std::max(band_, std::abs(r.offset_m) + 0.5 * r.width_m);
  slope_bound_ = slopeBoundOfParts();
}

double TerrainFunction::slopeBoundOfParts() const {
  // The base: |∇ Σ a sin(k·x + φ)| <= Σ |a| |k|.
  double base = slope_gradient_.norm();
  for (std::size_t i = 0; i < wave_amp_.size(); ++i)
    base += std::abs(wave_amp_[i]) * kTwoPi * std::hypot(wave_kx_[i], wave_ky_[i]);
  double bound = base;
  if (road.enabled && centre_z_.size() >= 2) {
    // Along the road: the centre line's grade, doubled for |∇s| beside the line on bends
    // (radii exceed the band); across it: the crown, the curb face, the sidewalk.
    double grade = 0.0;
    for (std::size_t i = 0; i + 1 < centre_z_.size(); ++i)
      grade = std::max(grade, std::abs(centre_z_[i + 1] - centre_z_[i]) /
                                  (path.vertex(i + 1) - path.vertex(i)).norm());
    double across = 2.0 * road.cross_slope;
    if (road.curb_face_m > 0.0) across = std::max(across, road.curb_height_m / road.curb_face_m);
    across = std::max(across, std::abs(road.sidewalk_slope));
    // The verge blends the road's outer height into the base: |w'| <= 1.5 / verge times the
    // largest difference between them (sampled at every vertex, plus what the base can change
    // between the samples), plus both slopes.
    double blend = 0.0;
    if (road.verge_m > 0.0) {
      const double outer =
          road.curb_height_m + road.sidewalk_slope * (road.outerEdge() - road.halfWidth());
      double diff = 0.0;
      for (std::size_t i = 0; i < centre_z_.size(); ++i) {
        const Eigen::Vector2d c = path.vertex(i);
        const Eigen::Vector2d l = path.left(static_cast<double>(i) * path.step());
        for (int side = -1; side <= 1; side += 2)
          for (int k = 0; k <= 4; ++k) {
            const Eigen::Vector2d q = c + side * (road.outerEdge() + 0.25 * k * road.verge_m) * l;
            diff = std::max(diff, std::abs(centre_z_[i] + outer - baseHeight(q.x(), q.y())));
          }
      }
      diff += base * (0.125 * road.verge_m + path.step()) + grade * path.step();
      blend = 1.5 / road.verge_m * diff;
    }
    bound += 2.0 * grade + across + blend;
  }
  for (const Ditch& d : ditches) bound += std::numbers::pi * d.depth_m / d.width_m;
  for (const Ramp& r : ramps) bound += std::abs(r.height_m) / r.length_m;
  return bound;
}

double TerrainFunction::featureBand() const { return band_; }

// height() and label() fall back to the base exactly where project() fails.
bool TerrainFunction::baseOnly(const Eigen::Vector2d& lo, const Eigen::Vector2d& hi) const {
  return band_ <= 0.0 || path.empty() || !path.mayReach(lo, hi);
}

// The wave sum is most of the cost of a height. It is defined lane-wise: wave i goes to lane
// i mod 4, each lane adds its waves in order, the lanes are added pairwise at the end. So it is
// written on 4-wide vectors (GCC vector extensions: lane-wise IEEE operations, two SSE2 halves
// where AVX is missing), without a serial chain of additions, and compiled also for AVX2
// (chosen at load time). Same operations in the same order, and this file is built without FMA
// contraction: every CPU gets the same bits.
namespace {
using Lanes = double __attribute__((vector_size(32)));
using LaneBits = std::int64_t __attribute__((vector_size(32)));
static_assert(sizeof(Lanes) == TerrainFunction::kWaveLanes * sizeof(double));

[[gnu::always_inline]] inline Lanes loadLanes(const double* p) {
  Lanes v;
  std::memcpy(&v, p, sizeof v);
  return v;
}

// sinTurns, lane by lane (the same operations).
[[gnu::always_inline]] inline Lanes sinTurnsLanes(Lanes u) {
  const LaneBits sign = {INT64_MIN, INT64_MIN, INT64_MIN, INT64_MIN};
  auto abs = [&](Lanes v) {
    return reinterpret_cast<Lanes>(reinterpret_cast<LaneBits>(v) & ~sign);
  };
  u -= (u + kRound) - kRound;
  const Lanes a = 0.25 - abs(0.25 - abs(u));
  return sinTurnsPolynomial(reinterpret_cast<Lanes>(reinterpret_cast<LaneBits>(a) |
                                                    (reinterpret_cast<LaneBits>(u) & sign)));
}
}  // namespace

__attribute__((target_clones("avx2", "default"))) double TerrainFunction::baseHeight(
    double x, double y) const {
  double z = base_z;
  if (base_kind == BaseKind::kSlope) z += slope_gradient_.x() * x + slope_gradient_.y() * y;
  // Hills and roughness in one flat loop (finalize() lays them out, padded to whole groups).
  const std::size_t n = wave_amp_.size();
  const double* a = wave_amp_.data();
  const double* kx = wave_kx_.data();
  const double* ky = wave_ky_.data();
  const double* ph = wave_phase_.data();
  Lanes lane = {0.0, 0.0, 0.0, 0.0};
  for (std::size_t i = 0; i < n; i += kWaveLanes)
    lane += loadLanes(a + i) *
            sinTurnsLanes(loadLanes(kx + i) * x + loadLanes(ky + i) * y + loadLanes(ph + i));
  return z + ((lane[0] + lane[1]) + (lane[2] + lane[3]));
}

// Height of the road features at (s, n); weight_base says how much of the base terrain shows
// through (1 outside the road's band, 0 on the road).
double TerrainFunction::featureHeight(double x, double y, double s, double n) const {
  double z;
  const double a = std::abs(n);
  if (road.enabled && a < road.band()) {
    // The road is level across: its reference is the smooth base (no roughness) on the centre
    // line, sampled at the path's vertices and linear between them (by definition).
    const double u = std::clamp(s / path.step(), 0.0, static_cast<double>(centre_z_.size() - 1));
    const std::size_t i = std::min(static_cast<std::size_t>(u), centre_z_.size() - 2);
    const double centre =
        centre_z_[i] + (u - static_cast<double>(i)) * (centre_z_[i + 1] - centre_z_[i]);
    const double hw = road.halfWidth();
    const double crown = road.cross_slope * hw;
    double profile;  // relative to the road edge
    if (a < hw) {
      const double v = a / hw;
      profile = crown * (1.0 - v * v);
    } else if (a < hw + road.curb_face_m) {
      profile = road.curb_height_m * (a - hw) / road.curb_face_m;
    } else {
      profile = road.curb_height_m + road.sidewalk_slope * (std::min(a, road.outerEdge()) - hw);
    }
    z = centre + profile;
    if (a > road.outerEdge()) {
      // The verge blends back to the base terrain.
      const double w = smoothstep((a - road.outerEdge()) / road.verge_m);
      z = (1.0 - w) * z + w * baseHeight(x, y);
    }
  } else {
    z = baseHeight(x, y);
  }
  for (const Ditch& d : ditches) {
    if (s < d.from_s || s > d.to_s) continue;
    const double v = std::abs(n - d.offset_m) / (0.5 * d.width_m);
    if (v < 1.0) z -= d.depth_m * 0.5 * (1.0 + fastSin(std::numbers::pi * (v + 0.5)));
  }
  for (const Ramp& r : ramps) z += rampHeight(r, s, n);
  return z;
}

double TerrainFunction::height(double x, double y, RoadPath::Cursor* cursor) const {
  double s = 0.0, n = 0.0;
  if (band_ <= 0.0 || path.empty() || !path.project({x, y}, s, n, cursor) || std::abs(n) >= band_)
    return baseHeight(x, y);
  return featureHeight(x, y, s, n);
}

std::uint16_t TerrainFunction::label(double x, double y, RoadPath::Cursor* cursor) const {
  double s = 0.0, n = 0.0;
  if (band_ <= 0.0 || path.empty() || !path.project({x, y}, s, n, cursor)) return base_label;
  for (const Ramp& r : ramps) {
    if (rampHeight(r, s, n) > 0.0) return r.label;
  }
  const double a = std::abs(n);
  if (road.enabled) {
    if (a < road.halfWidth()) {
      for (const Ditch& d : ditches)
        if (s >= d.from_s && s <= d.to_s && std::abs(n - d.offset_m) < 0.5 * d.width_m)
          return base_label;
      return road.road_label;
    }
    if (a < road.outerEdge()) return road.sidewalk_label;
  }
  return base_label;
}

}  // namespace terragrid::sim
