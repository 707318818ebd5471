#include "terragrid/sim/scene.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <numbers>
#include <random>
#include <set>
#include <sstream>
#include <unordered_map>

namespace terragrid::sim {

namespace {

using nlohmann::json;
constexpr double kDeg = std::numbers::pi / 180.0;

// A JSON object whose keys are checked: every get names the key it reads, and done() rejects
// the keys nobody read (a typo in a scene file is an error, not a silent default).
class Section {
 public:
  Section(const json& j, std::string where) : j_(j), where_(std::move(where)) {
    if (!j_.is_object()) throw SceneError(where_ + ": must be an object");
  }
  ~Section() = default;

  bool has(const std::string& key) const { return j_.contains(key); }
  const std::string& where() const { return where_; }

  double number(const std::string& key, double def, double lo, double hi) {
    seen_.insert(key);
    if (!j_.contains(key)) return def;
    const json& v = j_.at(key);
    if (!v.is_number()) throw SceneError(name(key) + ": must be a number");
    return checked(key, v.get<double>(), lo, hi);
  }
  int integer(const std::string& key, int def, int lo, int hi) {
    seen_.insert(key);
    if (!j_.contains(key)) return def;
    const json& v = j_.at(key);
    if (!v.is_number_integer()) throw SceneError(name(key) + ": must be an integer");
    return static_cast<int>(checked(key, v.get<double>(), lo, hi));
  }
  std::string text(const std::string& key, const std::string& def) {
    seen_.insert(key);
    if (!j_.contains(key)) return def;
    if (!j_.at(key).is_string()) throw SceneError(name(key) + ": must be a string");
    return j_.at(key).get<std::string>();
  }
  bool boolean(const std::string& key, bool def) {
    seen_.insert(key);
    if (!j_.contains(key)) return def;
    if (!j_.at(key).is_boolean()) throw SceneError(name(key) + ": must be true or false");
    return j_.at(key).get<bool>();
  }
  // A [min, max] pair (or one number for both).
  std::pair<double, double> range(const std::string& key, std::pair<double, double> def, double lo,
                                  double hi) {
    seen_.insert(key);
    if (!j_.contains(key)) return def;
    const json& v = j_.at(key);
    if (v.is_number()) {
      const double x = checked(key, v.get<double>(), lo, hi);
      return {x, x};
    }
    if (!v.is_array() || v.size() != 2 || !v[0].is_number() || !v[1].is_number())
      throw SceneError(name(key) + ": must be a number or [min, max]");
    const double a = checked(key, v[0].get<double>(), lo, hi);
    const double b = checked(key, v[1].get<double>(), lo, hi);
    if (a > b) throw SceneError(name(key) + ": min is larger than max");
    return {a, b};
  }
  std::vector<std::string> sides(const std::string& key) {
    seen_.insert(key);
    std::vector<std::string> out = {"left", "right"};
    if (!j_.contains(key)) return out;
    const json& v = j_.at(key);
    if (!v.is_array()) throw SceneError(name(key) + R"(: must be a list of "left"/"right")");
    out.clear();
    for (const json& e : v) {
      if (!e.is_string() || (e != "left" && e != "right"))
        throw SceneError(name(key) + R"(: must be a list of "left"/"right")");
      out.push_back(e.get<std::string>());
    }
    return out;
  }
  const json& raw(const std::string& key) {
    seen_.insert(key);
    return j_.at(key);
  }
  Section child(const std::string& key) {
    seen_.insert(key);
    return Section(j_.at(key), name(key));
  }
  void done() const {
    for (const auto& item : j_.items())
      if (!seen_.count(item.key())) throw SceneError(name(item.key()) + ": unknown key");
  }
  std::string name(const std::string& key) const { return where_ + "." + key; }

 private:
  double checked(const std::string& key, double x, double lo, double hi) const {
    if (!std::isfinite(x) || x < lo || x > hi) {
      std::ostringstream m;
      m << name(key) << ": " << x << " is outside [" << lo << ", " << hi << "]";
      throw SceneError(m.str());
    }
    return x;
  }
  const json& j_;
  std::string where_;
  std::set<std::string> seen_;
};

std::uint16_t labelValue(Section& s, const std::string& key, std::uint16_t def) {
  return static_cast<std::uint16_t>(s.integer(key, def, 0, 259));
}

// 2-D footprint of an object (an oriented rectangle), to keep objects from overlapping.
struct Footprint {
  Eigen::Vector2d c;
  Eigen::Vector2d half;
  double yaw;
};

bool overlaps(const Footprint& a, const Footprint& b) {
  const Eigen::Vector2d d = b.c - a.c;
  if (d.norm() > a.half.norm() + b.half.norm()) return false;
  const Eigen::Vector2d axes[4] = {{std::cos(a.yaw), std::sin(a.yaw)},
                                   {-std::sin(a.yaw), std::cos(a.yaw)},
                                   {std::cos(b.yaw), std::sin(b.yaw)},
                                   {-std::sin(b.yaw), std::cos(b.yaw)}};
  auto extent = [](const Footprint& f, const Eigen::Vector2d& axis) {
    const Eigen::Vector2d u(std::cos(f.yaw), std::sin(f.yaw)), v(-std::sin(f.yaw), std::cos(f.yaw));
    return f.half.x() * std::abs(u.dot(axis)) + f.half.y() * std::abs(v.dot(axis));
  };
  for (const auto& axis : axes)
    if (std::abs(d.dot(axis)) > extent(a, axis) + extent(b, axis)) return false;
  return true;
}

// The placed footprints, bucketed by the boxes round their bounding circles, so a test for
// overlap looks at the neighbours only (a 20 km road holds tens of thousands of objects). Two
// footprints can overlap only when their circles meet, and then their boxes share a bucket.
class FootprintIndex {
 public:
  void add(const Footprint& f) {
    const int id = static_cast<int>(all_.size());
    all_.push_back(f);
    forBuckets(f, [&](std::int64_t key) {
      buckets_[key].push_back(id);
      return false;
    });
  }
  bool overlapsAny(const Footprint& f) const {
    return forBuckets(f, [&](std::int64_t key) {
      const auto it = buckets_.find(key);
      if (it == buckets_.end()) return false;
      for (int id : it->second)
        if (overlaps(f, all_[static_cast<std::size_t>(id)])) return true;
      return false;
    });
  }

 private:
  static constexpr double kBucket = 16.0;
  // Calls visit(key) for every bucket the box round f's circle touches, until one returns true.
  template <class Visit>
  static bool forBuckets(const Footprint& f, Visit&& visit) {
    const double r = f.half.norm();
    const auto lo = [](double v) { return static_cast<std::int64_t>(std::floor(v / kBucket)); };
    for (std::int64_t j = lo(f.c.y() - r); j <= lo(f.c.y() + r); ++j)
      for (std::int64_t i = lo(f.c.x() - r); i <= lo(f.c.x() + r); ++i)
        if (visit((j << 32) ^ (i & 0xffffffff))) return true;
    return false;
  }
  std::vector<Footprint> all_;
  std::unordered_map<std::int64_t, std::vector<int>> buckets_;
};

// The path sampled every metre (t = 0, 1, 2, … ≤ length), bucketed, for the nearest sample to a
// point beyond the band: the first sample of least distance, the same one as trying them all
// in order, found by searching rings of buckets outwards.
class PathSamples {
 public:
  explicit PathSamples(const RoadPath& path) {
    for (double t = 0.0; t <= path.length(); t += 1.0) points_.push_back(path.point(t));
    lo_ = hi_ = points_.front();
    for (const auto& q : points_) lo_ = lo_.cwiseMin(q), hi_ = hi_.cwiseMax(q);
    cols_ = static_cast<int>(std::floor((hi_.x() - lo_.x()) / kBucket)) + 1;
    rows_ = static_cast<int>(std::floor((hi_.y() - lo_.y()) / kBucket)) + 1;
    buckets_.resize(static_cast<std::size_t>(cols_) * rows_);
    for (std::size_t t = 0; t < points_.size(); ++t) {
      int c = 0, r = 0;
      bucketOf(points_[t], c, r);
      buckets_[static_cast<std::size_t>(r) * cols_ + c].push_back(static_cast<int>(t));
    }
  }
  // The index t of the nearest sample (ties: the smallest t).
  int nearest(const Eigen::Vector2d& p) const {
    int pc = 0, pr = 0;
    bucketOf(p, pc, pr);  // may lie outside the grid
    double best = 1e300;
    int best_t = 0;
    const int reach = std::max({pc, cols_ - 1 - pc, pr, rows_ - 1 - pr, 0});
    for (int k = 0; k <= reach; ++k) {
      // Every sample in ring k + 1 or beyond is at least k buckets away from p.
      for (int r = pr - k; r <= pr + k; ++r) {
        if (r < 0 || r >= rows_) continue;
        const bool edge = r == pr - k || r == pr + k;
        for (int c = pc - k; c <= pc + k; c += edge ? 1 : 2 * k) {
          if (c >= 0 && c < cols_)
            for (int t : buckets_[static_cast<std::size_t>(r) * cols_ + c]) {
              const double d = (points_[static_cast<std::size_t>(t)] - p).squaredNorm();
              if (d < best || (d == best && t < best_t)) best = d, best_t = t;
            }
          if (k == 0) break;
        }
      }
      const double bound = k * kBucket - 1e-6;
      if (bound > 0.0 && best < bound * bound) break;
    }
    return best_t;
  }

 private:
  static constexpr double kBucket = 8.0;
  void bucketOf(const Eigen::Vector2d& p, int& c, int& r) const {
    c = static_cast<int>(std::floor((p.x() - lo_.x()) / kBucket));
    r = static_cast<int>(std::floor((p.y() - lo_.y()) / kBucket));
    if (c < 0 || c >= cols_ || r < 0 || r >= rows_) {
      // Outside: rings from the clamped bucket still reach every sample (reach covers the grid),
      // the distance bound only from the point's own bucket, so search from the clamped one.
      c = std::clamp(c, 0, cols_ - 1), r = std::clamp(r, 0, rows_ - 1);
    }
  }
  std::vector<Eigen::Vector2d> points_;
  Eigen::Vector2d lo_ = Eigen::Vector2d::Zero(), hi_ = Eigen::Vector2d::Zero();
  int cols_ = 0, rows_ = 0;
  std::vector<std::vector<int>> buckets_;
};

class Builder {
 public:
  Builder(Scene& scene, std::uint64_t seed) : scene_(scene), rng_(seed) {}

  double uniform(std::pair<double, double> r) {
    if (r.second <= r.first) return r.first;
    return std::uniform_real_distribution<double>(r.first, r.second)(rng_);
  }
  double uniform(double a, double b) { return uniform({a, b}); }
  bool chance(double p) { return std::uniform_real_distribution<double>(0.0, 1.0)(rng_) < p; }
  double normal(double sigma) { return std::normal_distribution<double>(0.0, sigma)(rng_); }

  const TerrainFunction& terrain() const { return scene_.terrain; }
  const RoadPath& path() const { return scene_.terrain.path; }

  // Lowest terrain under a footprint (corners and centre), so objects never float.
  double groundUnder(const Footprint& f) const {
    double z = terrain().height(f.c.x(), f.c.y());
    const Eigen::Vector2d u(std::cos(f.yaw), std::sin(f.yaw)), v(-std::sin(f.yaw), std::cos(f.yaw));
    for (double a : {-1.0, 1.0})
      for (double b : {-1.0, 1.0}) {
        const Eigen::Vector2d p = f.c + a * f.half.x() * u + b * f.half.y() * v;
        z = std::min(z, terrain().height(p.x(), p.y()));
      }
    return z;
  }

  // Whether a footprint is free: no overlap with placed objects, clear of the drive corridor.
  bool free(const Footprint& f) const { return !placed_.overlapsAny(f) && !inCorridor(f); }
  bool inCorridor(const Footprint& f) const {
    if (corridor_half_ <= 0.0) return false;
    const Eigen::Vector2d u(std::cos(f.yaw), std::sin(f.yaw)), v(-std::sin(f.yaw), std::cos(f.yaw));
    // Sample the rectangle; any sample within the corridor counts.
    for (double a = -1.0; a <= 1.0001; a += 0.25)
      for (double b = -1.0; b <= 1.0001; b += 0.25) {
        const Eigen::Vector2d p = f.c + a * f.half.x() * u + b * f.half.y() * v;
        double s = 0.0, n = 0.0;
        if (nearest(p, s, n) && std::abs(n - scene_.drive.lane_offset_m) < corridor_half_)
          return true;
      }
    return false;
  }
  // Nearest centre-line point by brute force (generation only, any distance).
  bool nearest(const Eigen::Vector2d& p, double& s, double& n) const {
    if (path().empty()) return false;
    if (path().project(p, s, n)) return true;
    if (!samples_) samples_ = std::make_unique<PathSamples>(path());
    s = samples_->nearest(p);
    const Eigen::Vector2d l = path().left(s);
    n = (p - path().point(s)).dot(l);
    return true;
  }
  void place(const Footprint& f) { placed_.add(f); }
  void add(const Primitive& p) { scene_.primitives.push_back(p); }
  void setCorridor(double half) { corridor_half_ = half; }

 private:
  Scene& scene_;
  std::mt19937_64 rng_;
  FootprintIndex placed_;
  mutable std::unique_ptr<PathSamples> samples_;  // built on the first point beyond the band
  double corridor_half_ = 0.0;
};

// ---------- terrain ----------

std::vector<PlaneWave> randomWaves(Builder& b, int count, double amplitude,
                                   std::pair<double, double> wavelength) {
  std::vector<PlaneWave> ws;
  for (int i = 0; i < count; ++i) {
    PlaneWave w;
    w.amplitude = amplitude * b.uniform(0.6, 1.0);
    const double lambda = b.uniform(wavelength);
    const double dir = b.uniform(0.0, 2.0 * std::numbers::pi);
    w.k = (2.0 * std::numbers::pi / lambda) * Eigen::Vector2d(std::cos(dir), std::sin(dir));
    w.phase = b.uniform(0.0, 2.0 * std::numbers::pi);
    ws.push_back(w);
  }
  return ws;
}

void readTerrain(Section s, Builder& b, TerrainFunction& t) {
  t.base_label = labelValue(s, "label", semantic::kTerrain);
  if (s.has("base")) {
    Section base = s.child("base");
    const std::string type = base.text("type", "flat");
    t.base_z = base.number("z_m", 0.0, -1000.0, 1000.0);
    if (type == "flat") {
      t.base_kind = TerrainFunction::BaseKind::kFlat;
    } else if (type == "slope") {
      t.base_kind = TerrainFunction::BaseKind::kSlope;
      t.slope_deg = base.number("angle_deg", 10.0, -35.0, 35.0);
      t.slope_azimuth_deg = base.number("azimuth_deg", 0.0, -360.0, 360.0);
    } else if (type == "hills") {
      t.base_kind = TerrainFunction::BaseKind::kHills;
      const int waves = base.integer("waves", 4, 1, 16);
      const double amp = base.number("amplitude_m", 2.0, 0.0, 50.0);
      const auto wl = base.range("wavelength_m", {60.0, 200.0}, 5.0, 5000.0);
      t.hills = randomWaves(b, waves, amp, wl);
    } else {
      throw SceneError(base.name("type") + R"(: must be "flat", "slope" or "hills")");
    }
    base.done();
  }
  if (s.has("roughness")) {
    Section r = s.child("roughness");
    const int waves = r.integer("waves", 6, 1, 32);
    const double amp = r.number("amplitude_m", 0.03, 0.0, 1.0);
    const auto wl = r.range("wavelength_m", {1.0, 4.0}, 0.3, 100.0);
    t.roughness = randomWaves(b, waves, amp, wl);
    r.done();
  }
  s.done();
}

void readRoad(Section s, RoadProfile& r) {
  r.enabled = s.boolean("enabled", true);
  r.width_m = s.number("width_m", 7.0, 2.0, 40.0);
  r.cross_slope = s.number("cross_slope", 0.02, 0.0, 0.1);
  r.curb_height_m = s.number("curb_height_m", 0.15, 0.0, 0.4);
  r.curb_face_m = s.number("curb_face_m", 0.05, 0.01, 0.5);
  r.sidewalk_width_m = s.number("sidewalk_width_m", 3.0, 0.0, 10.0);
  r.sidewalk_slope = s.number("sidewalk_slope", 0.02, -0.1, 0.1);
  r.verge_m = s.number("verge_m", 5.0, 0.0, 30.0);
  r.road_label = labelValue(s, "road_label", semantic::kRoad);
  r.sidewalk_label = labelValue(s, "sidewalk_label", semantic::kSidewalk);
  s.done();
}

RoadPath readPath(Section s, double band) {
  std::vector<PathSegment> segs;
  Eigen::Vector2d start = Eigen::Vector2d::Zero();
  if (s.has("start")) {
    const json& v = s.raw("start");
    if (!v.is_array() || v.size() != 2 || !v[0].is_number() || !v[1].is_number())
      throw SceneError(s.name("start") + ": must be [x, y]");
    start = {v[0].get<double>(), v[1].get<double>()};
  }
  const double heading = s.number("heading_deg", 0.0, -360.0, 360.0) * kDeg;
  const bool closed = s.boolean("closed", false);
  if (!s.has("segments")) throw SceneError(s.name("segments") + ": missing");
  const json& list = s.raw("segments");
  if (!list.is_array() || list.empty())
    throw SceneError(s.name("segments") + ": must be a non-empty list");
  for (std::size_t i = 0; i < list.size(); ++i) {
    Section seg(list[i], s.name("segments") + "[" + std::to_string(i) + "]");
    PathSegment p;
    if (seg.has("straight")) {
      p.length_m = seg.number("straight", 100.0, 0.5, 100000.0);
    } else {
      const double radius = seg.number("arc_radius", 50.0, 15.0, 100000.0);
      // The road projection (RoadPath::project) needs every point of the band nearer the arc
      // than its centre, with a metre to spare.
      if (radius < band + 1.0)
        throw SceneError(seg.name("arc_radius") + ": must be at least the road's band + 1 m (" +
                         std::to_string(band + 1.0) +
                         " m: half the width, sidewalk, verge, ditches and ramps)");
      const double angle = seg.number("angle_deg", 90.0, -360.0, 360.0);
      if (angle == 0.0) throw SceneError(seg.name("angle_deg") + ": must not be 0");
      p.length_m = radius * std::abs(angle) * kDeg;
      p.curvature = (angle > 0.0 ? 1.0 : -1.0) / radius;
    }
    seg.done();
    segs.push_back(p);
  }
  s.done();
  try {
    return RoadPath(start, heading, segs, band, 0.5, closed);
  } catch (const std::invalid_argument& e) {
    throw SceneError(s.where() + ": " + e.what());
  }
}

// ---------- objects ----------

// A parked car: body, cabin and four wheels, with the gap under the body a real car has.
void addCar(Builder& b, const Eigen::Vector2d& c, double yaw, double length, double width,
            double height) {
  const Footprint f{c, {0.5 * length, 0.5 * width}, yaw};
  const double z = b.groundUnder(f);
  const Eigen::Vector2d u(std::cos(yaw), std::sin(yaw)), v(-std::sin(yaw), std::cos(yaw));
  const double clearance = 0.25, body_top = 0.95;
  b.add(Primitive::box({c.x(), c.y(), z + 0.5 * (clearance + body_top)},
                       {0.5 * length, 0.5 * width, 0.5 * (body_top - clearance)}, yaw,
                       semantic::kCar));
  const Eigen::Vector2d cabin = c - 0.08 * length * u;
  b.add(Primitive::box({cabin.x(), cabin.y(), z + 0.5 * (body_top + height)},
                       {0.28 * length, 0.45 * width, 0.5 * (height - body_top)}, yaw,
                       semantic::kCar));
  for (double a : {-1.0, 1.0})
    for (double s : {-1.0, 1.0}) {
      const Eigen::Vector2d w = c + a * 0.33 * length * u + s * (0.5 * width - 0.12) * v;
      b.add(Primitive::box({w.x(), w.y(), z + 0.32}, {0.32, 0.11, 0.32}, yaw, semantic::kCar));
    }
  b.place(f);
}

// Walks along the road on one side, calling place(s) at random gaps; place returns the length
// it used along the road (0: nothing placed).
void walkAlong(Builder& b, std::pair<double, double> gap, double start,
               const std::function<double(double)>& place) {
  double s = start + b.uniform(0.0, gap.second);
  while (s < b.path().length()) {
    const double used = place(s);
    s += used + b.uniform(gap);
  }
}

double sideSign(const std::string& side) { return side == "left" ? 1.0 : -1.0; }

void readCars(Section s, Builder& b, const RoadProfile& road, bool traffic) {
  const double per100 = s.number("per_100m", 8.0, 0.0, 40.0);
  const auto length = s.range("length_m", {3.9, 4.9}, 2.0, 20.0);
  const auto width = s.range("width_m", {1.7, 1.9}, 1.0, 3.0);
  const auto height = s.range("height_m", {1.4, 1.65}, 1.0, 4.0);
  const double default_offset = traffic ? 1.75 : road.halfWidth() - 1.2;
  const double offset = s.number("offset_m", default_offset, 0.0, 40.0);
  const auto sides = s.sides("sides");
  s.done();
  if (per100 <= 0.0) return;
  const double spacing = 100.0 / per100;
  for (const std::string& side : sides) {
    walkAlong(b, {0.2 * spacing, 1.8 * spacing}, 0.0, [&](double at) {
      const double len = b.uniform(length), wid = b.uniform(width), hei = b.uniform(height);
      const double sc = at + 0.5 * len;
      const double yaw = b.path().heading(sc) +
                         (side == "left" && traffic ? std::numbers::pi : 0.0) +
                         b.normal(2.0 * kDeg);
      const Eigen::Vector2d c = b.path().at(sc, sideSign(side) * offset);
      const Footprint f{c, {0.5 * len + 0.3, 0.5 * wid + 0.2}, yaw};
      if (!b.free(f)) return 0.0;
      addCar(b, c, yaw, len, wid, hei);
      return len;
    });
  }
}

void readBuildings(Section s, Builder& b, const RoadProfile& road) {
  const auto setback = s.range("setback_m", {1.0, 4.0}, 0.0, 100.0);
  const auto length = s.range("length_m", {10.0, 30.0}, 2.0, 200.0);
  const auto depth = s.range("depth_m", {8.0, 16.0}, 2.0, 100.0);
  const auto height = s.range("height_m", {6.0, 18.0}, 2.0, 200.0);
  const auto gap = s.range("gap_m", {0.0, 8.0}, 0.0, 500.0);
  const double probability = s.number("probability", 1.0, 0.0, 1.0);
  const auto sides = s.sides("sides");
  const std::uint16_t label = labelValue(s, "label", semantic::kBuilding);
  s.done();
  const double edge = road.enabled ? road.outerEdge() : 0.0;
  for (const std::string& side : sides) {
    walkAlong(b, gap, 0.0, [&](double at) {
      const double len = b.uniform(length), dep = b.uniform(depth), hei = b.uniform(height);
      if (!b.chance(probability)) return len;
      const double sc = at + 0.5 * len;
      const double n = sideSign(side) * (edge + b.uniform(setback) + 0.5 * dep);
      const double yaw = b.path().heading(sc);
      const Eigen::Vector2d c = b.path().at(sc, n);
      const Footprint f{c, {0.5 * len, 0.5 * dep}, yaw};
      // On curves a long block can reach back over the road: keep its corners off the sidewalk.
      const Eigen::Vector2d u(std::cos(yaw), std::sin(yaw)), v(-std::sin(yaw), std::cos(yaw));
      for (double a : {-1.0, 1.0})
        for (double bb : {-1.0, 1.0}) {
          double ps = 0.0, pn = 0.0;
          const Eigen::Vector2d p = c + a * f.half.x() * u + bb * f.half.y() * v;
          if (b.nearest(p, ps, pn) && std::abs(pn) < edge + 0.5) return 2.0;
        }
      if (!b.free(f)) return 2.0;
      const double z = b.groundUnder(f) - 0.3;  // foundations reach below the lowest corner
      b.add(Primitive::box({c.x(), c.y(), z + 0.5 * (hei + 0.3)},
                           {0.5 * len, 0.5 * dep, 0.5 * (hei + 0.3)}, yaw, label));
      b.place(f);
      return len;
    });
  }
}

// Fences and walls: thin boxes in runs along the road.
void readFences(Section s, Builder& b, const RoadProfile& road) {
  const auto offset = s.range("offset_m", {0.3, 1.0}, -5.0, 100.0);  // from the sidewalk's edge
  const auto run = s.range("run_m", {10.0, 40.0}, 1.0, 500.0);
  const auto gap = s.range("gap_m", {10.0, 60.0}, 0.0, 1000.0);
  const auto height = s.range("height_m", {1.0, 1.8}, 0.2, 10.0);
  const double thickness = s.number("thickness_m", 0.08, 0.02, 2.0);
  const auto sides = s.sides("sides");
  const std::uint16_t label = labelValue(s, "label", semantic::kFence);
  s.done();
  const double edge = road.enabled ? road.outerEdge() : 0.0;
  for (const std::string& side : sides) {
    walkAlong(b, gap, 0.0, [&](double at) {
      const double total = b.uniform(run), hei = b.uniform(height);
      const double n = sideSign(side) * (edge + b.uniform(offset));
      // Pieces of at most 4 m follow curves.
      double used = 0.0;
      while (used < total && at + used < b.path().length()) {
        const double piece = std::min(4.0, total - used);
        const double sc = at + used + 0.5 * piece;
        const double yaw = b.path().heading(sc);
        const Eigen::Vector2d c = b.path().at(sc, n);
        const Footprint f{c, {0.5 * piece, 0.5 * thickness}, yaw};
        if (b.free(f)) {
          const double z = b.groundUnder(f) - 0.1;
          b.add(Primitive::box({c.x(), c.y(), z + 0.5 * (hei + 0.1)},
                               {0.5 * piece + 0.01, 0.5 * thickness, 0.5 * (hei + 0.1)}, yaw,
                               label));
          b.place(f);
        }
        used += piece;
      }
      return total;
    });
  }
}

void addPole(Builder& b, const Eigen::Vector2d& c, double height, double radius, double yaw,
             bool sign) {
  const double z = b.terrain().height(c.x(), c.y()) - 0.2;
  b.add(Primitive::cylinder(c, z, height + 0.2, radius, semantic::kPole));
  if (sign) {
    const Eigen::Vector2d u(std::cos(yaw), std::sin(yaw));
    const Eigen::Vector2d p = c + (radius + 0.03) * Eigen::Vector2d(-u.y(), u.x());
    b.add(Primitive::box({p.x(), p.y(), z + 0.2 + 0.75 * height}, {0.02, 0.35, 0.35}, yaw,
                         semantic::kTrafficSign));
  }
  b.place({c, {radius + 0.1, radius + 0.1}, 0.0});
}

void readPoles(Section s, Builder& b, const RoadProfile& road) {
  const auto spacing = s.range("spacing_m", {20.0, 35.0}, 2.0, 1000.0);
  const auto height = s.range("height_m", {5.0, 9.0}, 0.5, 40.0);
  const auto radius = s.range("radius_m", {0.08, 0.15}, 0.02, 1.0);
  const double offset = s.number("offset_m", 0.5, -5.0, 100.0);  // beyond the curb
  const double sign = s.number("sign_probability", 0.2, 0.0, 1.0);
  const auto sides = s.sides("sides");
  s.done();
  const double edge = road.enabled ? road.halfWidth() : 0.0;
  for (const std::string& side : sides) {
    walkAlong(b, spacing, 0.0, [&](double at) {
      const Eigen::Vector2d c = b.path().at(at, sideSign(side) * (edge + offset));
      const double r = b.uniform(radius);
      if (!b.free({c, {r + 0.1, r + 0.1}, 0.0})) return 0.0;
      addPole(b, c, b.uniform(height), r, b.path().heading(at), b.chance(sign));
      return 0.0;
    });
  }
}

void addTree(Builder& b, const Eigen::Vector2d& c, double trunk_r, double trunk_h, double crown_r,
             double crown_h) {
  const double z = b.terrain().height(c.x(), c.y()) - 0.2;
  // The trunk reaches into the crown.
  b.add(Primitive::cylinder(c, z, trunk_h + 0.2 + 0.5 * crown_h, trunk_r, semantic::kTrunk));
  b.add(Primitive::ellipsoid({c.x(), c.y(), z + 0.2 + trunk_h + crown_h},
                             {crown_r, crown_r * b.uniform(0.8, 1.0), crown_h}, b.uniform(0.0, 3.1),
                             semantic::kVegetation));
  b.place({c, {trunk_r + 0.2, trunk_r + 0.2}, 0.0});
}

void addBush(Builder& b, const Eigen::Vector2d& c, double r) {
  const double z = b.terrain().height(c.x(), c.y());
  const double rz = r * b.uniform(0.6, 0.9);
  b.add(Primitive::ellipsoid({c.x(), c.y(), z + 0.6 * rz}, {r, r * b.uniform(0.7, 1.0), rz},
                             b.uniform(0.0, 3.1), semantic::kVegetation));
  b.place({c, {r, r}, 0.0});
}

void addRock(Builder& b, const Eigen::Vector2d& c, double r) {
  const double z = b.terrain().height(c.x(), c.y());
  const double rz = r * b.uniform(0.4, 0.8);
  b.add(Primitive::ellipsoid({c.x(), c.y(), z + 0.3 * rz}, {r, r * b.uniform(0.6, 1.0), rz},
                             b.uniform(0.0, 3.1), semantic::kOtherObject));
  b.place({c, {r, r}, 0.0});
}

void readTrees(Section s, Builder& b, const RoadProfile& road) {
  const auto spacing = s.range("spacing_m", {8.0, 20.0}, 1.0, 1000.0);
  const auto offset = s.range("offset_m", {1.2, 2.0}, -5.0, 100.0);  // beyond the curb
  const auto trunk_r = s.range("trunk_radius_m", {0.12, 0.25}, 0.03, 2.0);
  const auto trunk_h = s.range("trunk_height_m", {1.8, 3.0}, 0.3, 20.0);
  const auto crown_r = s.range("crown_radius_m", {1.5, 3.0}, 0.3, 15.0);
  const auto sides = s.sides("sides");
  s.done();
  const double edge = road.enabled ? road.halfWidth() : 0.0;
  for (const std::string& side : sides) {
    walkAlong(b, spacing, 0.0, [&](double at) {
      const Eigen::Vector2d c = b.path().at(at, sideSign(side) * (edge + b.uniform(offset)));
      const double tr = b.uniform(trunk_r);
      if (!b.free({c, {tr + 0.2, tr + 0.2}, 0.0})) return 0.0;
      const double cr = b.uniform(crown_r);
      addTree(b, c, tr, b.uniform(trunk_h), cr, cr * b.uniform(0.7, 1.1));
      return 0.0;
    });
  }
}

void readBushes(Section s, Builder& b, const RoadProfile& road) {
  const double per100 = s.number("per_100m", 5.0, 0.0, 200.0);
  const auto offset = s.range("offset_m", {1.0, 6.0}, -5.0, 100.0);
  const auto radius = s.range("radius_m", {0.4, 1.2}, 0.1, 5.0);
  const auto sides = s.sides("sides");
  s.done();
  if (per100 <= 0.0) return;
  const double edge = road.enabled ? road.outerEdge() : 0.0;
  const double spacing = 100.0 / per100;
  for (const std::string& side : sides) {
    walkAlong(b, {0.2 * spacing, 1.8 * spacing}, 0.0, [&](double at) {
      const double r = b.uniform(radius);
      const Eigen::Vector2d c = b.path().at(at, sideSign(side) * (edge + b.uniform(offset) + r));
      if (b.free({c, {r, r}, 0.0})) addBush(b, c, r);
      return 0.0;
    });
  }
}

// Trees, bushes and rocks scattered over the whole area, off the road.
void readScatter(Section s, Builder& b, Scene& scene) {
  const double margin = s.number("margin_m", 60.0, 0.0, 500.0);
  const double clear = s.number("keep_clear_m", 4.0, 0.0, 100.0);  // from the centre line
  const double trees = s.number("trees_per_ha", 20.0, 0.0, 2000.0);
  const double bushes = s.number("bushes_per_ha", 60.0, 0.0, 5000.0);
  const double rocks = s.number("rocks_per_ha", 10.0, 0.0, 5000.0);
  const auto crown_r = s.range("crown_radius_m", {1.5, 3.5}, 0.3, 15.0);
  const auto bush_r = s.range("bush_radius_m", {0.3, 1.2}, 0.1, 5.0);
  const auto rock_r = s.range("rock_radius_m", {0.2, 0.6}, 0.05, 5.0);
  s.done();
  const Eigen::Vector2d lo = b.path().boundsMin() - Eigen::Vector2d::Constant(margin);
  const Eigen::Vector2d hi = b.path().boundsMax() + Eigen::Vector2d::Constant(margin);
  const double hectares = (hi - lo).prod() / 1e4;
  auto scatter = [&](double per_ha, const std::function<void(const Eigen::Vector2d&)>& put) {
    const int count = static_cast<int>(std::round(per_ha * hectares));
    for (int i = 0; i < count; ++i) {
      const Eigen::Vector2d c(b.uniform(lo.x(), hi.x()), b.uniform(lo.y(), hi.y()));
      double ps = 0.0, pn = 0.0;
      if (b.nearest(c, ps, pn) && std::abs(pn) < clear) continue;
      put(c);
    }
  };
  scatter(trees, [&](const Eigen::Vector2d& c) {
    const double tr = b.uniform(0.1, 0.3);
    if (!b.free({c, {tr + 0.2, tr + 0.2}, 0.0})) return;
    const double cr = b.uniform(crown_r);
    addTree(b, c, tr, b.uniform(1.5, 3.5), cr, cr * b.uniform(0.8, 1.4));
  });
  scatter(bushes, [&](const Eigen::Vector2d& c) {
    const double r = b.uniform(bush_r);
    if (b.free({c, {r, r}, 0.0})) addBush(b, c, r);
  });
  scatter(rocks, [&](const Eigen::Vector2d& c) {
    const double r = b.uniform(rock_r);
    if (b.free({c, {r, r}, 0.0})) addRock(b, c, r);
  });
  (void)scene;
}

// One overhang across the road: a bridge (deck on two piers) or a canopy (a roof on posts).
void readOverhang(Section s, Builder& b, const RoadProfile& road) {
  const std::string type = s.text("type", "bridge");
  if (type != "bridge" && type != "canopy")
    throw SceneError(s.name("type") + R"(: must be "bridge" or "canopy")");
  const bool bridge = type == "bridge";
  const double at = s.number("s", 100.0, 0.0, 100000.0);
  const double clearance = s.number("clearance_m", bridge ? 5.0 : 4.5, 2.5, 50.0);
  const double thickness = s.number("thickness_m", bridge ? 1.2 : 0.3, 0.05, 10.0);
  const double along = s.number("length_m", bridge ? 12.0 : 8.0, 1.0, 200.0);  // along the road
  const double span =
      s.number("span_m", road.enabled ? 2.0 * road.outerEdge() + 8.0 : 24.0, 2.0, 500.0);
  const std::uint16_t label =
      labelValue(s, "label", bridge ? semantic::kOtherStructure : semantic::kBuilding);
  s.done();
  if (at > b.path().length()) throw SceneError(s.name("s") + ": beyond the end of the path");
  const Eigen::Vector2d c = b.path().point(at);
  const double yaw = b.path().heading(at);
  // The underside is `clearance` above the highest ground under the deck's centre line.
  double ground = -1e300;
  for (double n = -0.5 * span; n <= 0.5 * span; n += 0.5) {
    const Eigen::Vector2d p = b.path().at(at, n);
    ground = std::max(ground, b.terrain().height(p.x(), p.y()));
  }
  const double z0 = ground + clearance;
  b.add(Primitive::box({c.x(), c.y(), z0 + 0.5 * thickness},
                       {0.5 * along, 0.5 * span, 0.5 * thickness}, yaw, label));
  for (double side : {-1.0, 1.0}) {
    const Eigen::Vector2d p = b.path().at(at, side * (0.5 * span - 1.0));
    const double zg = b.terrain().height(p.x(), p.y()) - 0.3;
    if (bridge) {
      b.add(Primitive::box({p.x(), p.y(), 0.5 * (zg + z0)},
                           {0.5 * along - 0.5, 0.6, 0.5 * (z0 - zg)}, yaw, label));
    } else {
      for (double a : {-1.0, 1.0}) {
        const Eigen::Vector2d q =
            p + a * (0.5 * along - 0.3) * Eigen::Vector2d(std::cos(yaw), std::sin(yaw));
        b.add(Primitive::cylinder(q, zg, z0 - zg, 0.15, semantic::kPole));
      }
    }
  }
  b.place({c, {0.5 * along, 0.5 * span}, yaw});  // nothing else under or beside it
}

// Objects at given places along the road ("placed": a list), to build one situation on purpose
// (a car and a van beside the vehicle at the first scan, a loading platform): "car" is the
// parked-car model, "box" a plain box of a class (default other-structure, 52) standing on the
// lowest ground under it. Placed before every generator, so they win the space.
void readPlaced(const json& list, Builder& b) {
  if (!list.is_array()) throw SceneError("objects.placed: must be a list");
  for (std::size_t i = 0; i < list.size(); ++i) {
    Section p(list[i], "objects.placed[" + std::to_string(i) + "]");
    const std::string type = p.text("type", "car");
    if (type != "car" && type != "box")
      throw SceneError(p.name("type") + R"(: must be "car" or "box")");
    const double at = p.number("s", 10.0, 0.0, 100000.0);
    const double offset = p.number("offset_m", 3.0, -100.0, 100.0);
    const double len = p.number("length_m", 4.5, 0.2, 100.0);
    const double wid = p.number("width_m", 1.8, 0.2, 100.0);
    const double hei = p.number("height_m", 1.5, 0.1, 50.0);
    const double yaw = b.path().heading(at) + p.number("yaw_deg", 0.0, -360.0, 360.0) * kDeg;
    const std::uint16_t label = labelValue(p, "label", semantic::kOtherStructure);
    p.done();
    const Eigen::Vector2d c = b.path().at(at, offset);
    const Footprint f{c, {0.5 * len, 0.5 * wid}, yaw};
    if (type == "car") {
      addCar(b, c, yaw, len, wid, hei);  // places its footprint itself
      continue;
    }
    const double z = b.groundUnder(f);
    b.add(Primitive::box({c.x(), c.y(), z + 0.5 * hei}, {0.5 * len, 0.5 * wid, 0.5 * hei}, yaw,
                         label));
    b.place(f);
  }
}

void readObjects(Section s, Builder& b, Scene& scene) {
  const RoadProfile& road = scene.terrain.road;
  // Order matters: what is placed first wins the space.
  if (s.has("placed")) readPlaced(s.raw("placed"), b);
  if (s.has("overhang")) readOverhang(s.child("overhang"), b, road);
  if (s.has("buildings")) readBuildings(s.child("buildings"), b, road);
  if (s.has("parked_cars")) readCars(s.child("parked_cars"), b, road, false);
  if (s.has("traffic_cars")) readCars(s.child("traffic_cars"), b, road, true);
  if (s.has("poles")) readPoles(s.child("poles"), b, road);
  if (s.has("trees")) readTrees(s.child("trees"), b, road);
  if (s.has("fences")) readFences(s.child("fences"), b, road);
  if (s.has("walls")) readFences(s.child("walls"), b, road);
  if (s.has("bushes")) readBushes(s.child("bushes"), b, road);
  if (s.has("scatter")) readScatter(s.child("scatter"), b, scene);
  s.done();
}

void readFeatures(Section& root, Builder& b, TerrainFunction& t) {
  if (root.has("ditches")) {
    const json& list = root.raw("ditches");
    if (!list.is_array()) throw SceneError("ditches: must be a list");
    for (std::size_t i = 0; i < list.size(); ++i) {
      Section d(list[i], "ditches[" + std::to_string(i) + "]");
      Ditch x;
      x.from_s = d.number("from_s", 0.0, 0.0, 100000.0);
      x.to_s = d.number("to_s", 1e9, 0.0, 1e9);
      x.offset_m = d.number("offset_m", 6.0, -100.0, 100.0);
      x.width_m = d.number("width_m", 2.0, 0.2, 20.0);
      x.depth_m = d.number("depth_m", 0.5, 0.0, 5.0);
      d.done();
      t.ditches.push_back(x);
    }
  }
  if (root.has("ramps")) {
    const json& list = root.raw("ramps");
    if (!list.is_array()) throw SceneError("ramps: must be a list");
    for (std::size_t i = 0; i < list.size(); ++i) {
      Section r(list[i], "ramps[" + std::to_string(i) + "]");
      Ramp x;
      x.s = r.number("s", 50.0, 0.0, 100000.0);
      x.offset_m = r.number("offset_m", 0.0, -100.0, 100.0);
      x.length_m = r.number("length_m", 4.0, 0.2, 100.0);
      x.top_m = r.number("top_m", 3.0, 0.0, 100.0);
      x.width_m = r.number("width_m", 3.0, 0.2, 50.0);
      x.height_m = r.number("height_m", 0.3, -5.0, 5.0);
      x.label = labelValue(r, "label", semantic::kRoad);
      r.done();
      t.ramps.push_back(x);
    }
  }
  (void)b;
}

}  // namespace

Scene sceneFromJson(const std::string& text, const std::string& origin, bool has_seed,
                    std::uint64_t seed) {
  json j;
  try {
    j = json::parse(text, nullptr, true, /*ignore_comments=*/true);
  } catch (const json::parse_error& e) {
    throw SceneError(origin + ": not valid JSON: " + e.what());
  }
  Scene scene;
  Section root(j, origin);
  scene.name = root.text("name", "scene");
  scene.description = root.text("description", "");
  const double file_seed = root.number("seed", 1.0, 0.0, 9007199254740991.0);
  scene.seed = has_seed ? seed : static_cast<std::uint64_t>(file_seed);
  Builder b(scene, scene.seed * 0x9E3779B97F4A7C15ull + 0x2545F4914F6CDD1Dull);
  TerrainFunction& t = scene.terrain;

  if (root.has("road")) readRoad(root.child("road"), t.road);
  if (root.has("terrain")) readTerrain(root.child("terrain"), b, t);
  readFeatures(root, b, t);
  {
    // The band the path must project for: the road and every feature beside it.
    TerrainFunction probe = t;
    probe.finalize();
    if (!root.has("path")) throw SceneError(origin + ".path: missing");
    t.path = readPath(root.child("path"), std::max(probe.featureBand(), 1.0));
  }
  t.finalize();

  if (root.has("drive")) {
    Section d = root.child("drive");
    scene.drive.start_s = d.number("start_s", 5.0, 0.0, 1e6);
    scene.drive.lane_offset_m = d.number("lane_offset_m", -1.75, -50.0, 50.0);
    scene.drive.speed_mps = d.number("speed_mps", 8.0, 0.1, 60.0);
    scene.drive.speed_variation = d.number("speed_variation", 0.0, 0.0, 0.9);
    scene.drive.rate_hz = d.number("rate_hz", 10.0, 1.0, 50.0);
    scene.drive.scans = d.integer("scans", 300, 1, 1000000);
    d.done();
  }
  b.setCorridor(1.6);  // half width kept free around the vehicle's lane
  if (root.has("objects")) readObjects(root.child("objects"), b, scene);
  root.done();

  const double margin = 140.0;  // beyond the longest sensor range
  scene.bounds_min = t.path.boundsMin() - Eigen::Vector2d::Constant(margin);
  scene.bounds_max = t.path.boundsMax() + Eigen::Vector2d::Constant(margin);
  return scene;
}

Scene loadScene(const std::string& path, bool has_seed, std::uint64_t seed) {
  std::ifstream in(path);
  if (!in) throw SceneError(path + ": cannot open the scene file");
  std::stringstream ss;
  ss << in.rdbuf();
  return sceneFromJson(ss.str(), path, has_seed, seed);
}

}  // namespace terragrid::sim
