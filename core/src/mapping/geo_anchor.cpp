#include "terragrid/geo_anchor.hpp"

#include <proj.h>
#include <proj_experimental.h>

#include <cmath>
#include <cstdio>
#include <limits>
#include <mutex>

namespace terragrid {

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180.0;

std::string number(double v) {
  char buf[40];
  std::snprintf(buf, sizeof(buf), "%.12g", v);
  return buf;
}

// A PROJ context of its own (PROJ contexts and objects are not thread-safe); no network: the
// grids a transformation may want are not fetched from a request thread.
PJ_CONTEXT* newContext() {
  PJ_CONTEXT* ctx = proj_context_create();
  proj_context_set_enable_network(ctx, 0);
  proj_log_level(ctx, PJ_LOG_NONE);
  return ctx;
}

std::string lastError(PJ_CONTEXT* ctx) {
  const char* text = proj_context_errno_string(ctx, proj_context_errno(ctx));
  return text ? text : "unknown PROJ error";
}

// src → the projected CRS, normalized so that x is longitude / easting and y latitude / northing
// whatever the CRS's own axis order.
PJ* normalizedTransform(PJ_CONTEXT* ctx, const char* source, const std::string& target) {
  PJ* raw = proj_create_crs_to_crs(ctx, source, target.c_str(), nullptr);
  if (!raw) return nullptr;
  PJ* normalized = proj_normalize_for_visualization(ctx, raw);
  proj_destroy(raw);
  return normalized;
}

}  // namespace

// One thread's PROJ objects: WGS84 → CRS and EPSG:3857 → CRS.
struct GeoAnchor::Transformer {
  PJ_CONTEXT* ctx = nullptr;
  PJ* geographic = nullptr;
  PJ* mercator = nullptr;
  ~Transformer() {
    proj_destroy(geographic);
    proj_destroy(mercator);
    proj_context_destroy(ctx);
  }
};

struct GeoAnchor::Pool {
  std::mutex mutex;
  std::vector<std::unique_ptr<Transformer>> idle;
};

std::unique_ptr<GeoAnchor> GeoAnchor::fromConfig(const GeoConfig& config) {
  if (config.mode == "none") return nullptr;
  return std::make_unique<GeoAnchor>(config);
}

GeoAnchor::GeoAnchor(const GeoConfig& config)
    : mode_(config.mode), pool_(std::make_unique<Pool>()) {
  if (mode_ == "origin") {
    definition_ = "+proj=tmerc +lat_0=" + number(config.origin_lat_deg) +
                  " +lon_0=" + number(config.origin_lon_deg) +
                  " +k=1 +x_0=0 +y_0=0 +datum=WGS84 +units=m +no_defs +type=crs";
    const double h = config.origin_heading_deg * kDeg;
    // cos(90°) is 6e-17 in doubles: exact zeros for the axis-aligned headings.
    auto exact = [](double v) { return std::abs(v) < 1e-15 ? 0.0 : v; };
    const double s = exact(std::sin(h)), c = exact(std::cos(h));
    affine_ = {0.0, s, -c, 0.0, c, s};
    height_offset_ = config.origin_alt_m;
  } else if (mode_ == "epsg") {
    definition_ = "EPSG:" + std::to_string(config.epsg);
    affine_ = {config.offset_easting_m, 1.0, 0.0, config.offset_northing_m, 0.0, 1.0};
    height_offset_ = config.offset_up_m;
  } else {
    throw GeoAnchorError("map.geo.mode must be origin or epsg for an anchor, got '" + mode_ + "'");
  }

  PJ_CONTEXT* ctx = newContext();
  PJ* crs = proj_create(ctx, definition_.c_str());
  auto fail = [&](const std::string& why) {
    const std::string message = "map.geo: " + definition_ + ": " + why;
    proj_destroy(crs);
    proj_context_destroy(ctx);
    throw GeoAnchorError(message);
  };
  if (!crs) fail("PROJ does not know it (" + lastError(ctx) + ")");
  if (proj_get_type(crs) != PJ_TYPE_PROJECTED_CRS)
    fail("not a projected CRS (the map frame is metric: give a projected CRS, e.g. UTM)");
  // Both horizontal axes in metres.
  PJ* cs = proj_crs_get_coordinate_system(ctx, crs);
  bool metres = cs != nullptr;
  for (int axis = 0; metres && axis < 2; ++axis) {
    double factor = 0.0;
    metres = proj_cs_get_axis_info(ctx, cs, axis, nullptr, nullptr, nullptr, &factor, nullptr,
                                   nullptr, nullptr) &&
             std::abs(factor - 1.0) < 1e-12;
  }
  proj_destroy(cs);
  if (!metres) fail("its axes are not in metres");
  if (mode_ == "origin") {
    PJ* named =
        proj_alter_name(ctx, crs,
                        ("terragrid map frame: transverse Mercator at " +
                         number(config.origin_lat_deg) + ", " + number(config.origin_lon_deg))
                            .c_str());
    if (named) proj_destroy(crs), crs = named;
  }
  const char* wkt = proj_as_wkt(ctx, crs, PJ_WKT1_GDAL, nullptr);
  if (!wkt) fail("PROJ cannot write it as WKT");
  wkt_ = wkt;
  const char* name = proj_get_name(crs);
  name_ = name ? name : definition_;
  proj_destroy(crs);
  proj_context_destroy(ctx);
  giveBack(makeTransformer());  // fails here, at start-up, if a transformation is missing
}

GeoAnchor::~GeoAnchor() = default;

std::unique_ptr<GeoAnchor::Transformer> GeoAnchor::makeTransformer() const {
  auto t = std::make_unique<Transformer>();
  t->ctx = newContext();
  t->geographic = normalizedTransform(t->ctx, "EPSG:4326", definition_);
  t->mercator = normalizedTransform(t->ctx, "EPSG:3857", definition_);
  if (!t->geographic || !t->mercator)
    throw GeoAnchorError("map.geo: PROJ has no transformation from WGS84 / Web Mercator to " +
                         definition_ + " (" + lastError(t->ctx) + ")");
  return t;
}

std::unique_ptr<GeoAnchor::Transformer> GeoAnchor::borrow() const {
  {
    std::lock_guard<std::mutex> lock(pool_->mutex);
    if (!pool_->idle.empty()) {
      auto t = std::move(pool_->idle.back());
      pool_->idle.pop_back();
      return t;
    }
  }
  return makeTransformer();  // as many as threads transform at once
}

void GeoAnchor::giveBack(std::unique_ptr<Transformer> t) const {
  std::lock_guard<std::mutex> lock(pool_->mutex);
  pool_->idle.push_back(std::move(t));
}

void GeoAnchor::mapToCrs(std::vector<double>& x, std::vector<double>& y) const {
  const auto& a = affine_;
  for (std::size_t i = 0; i < x.size(); ++i) {
    const double e = a[0] + a[1] * x[i] + a[2] * y[i];
    const double n = a[3] + a[4] * x[i] + a[5] * y[i];
    x[i] = e, y[i] = n;
  }
}

void GeoAnchor::crsToMap(std::vector<double>& e, std::vector<double>& n) const {
  // The inverse of the affine: its 2 × 2 part is a rotation (origin) or the identity (epsg).
  const auto& a = affine_;
  const double det = a[1] * a[5] - a[2] * a[4];
  for (std::size_t i = 0; i < e.size(); ++i) {
    const double de = e[i] - a[0], dn = n[i] - a[3];
    e[i] = (a[5] * de - a[2] * dn) / det;
    n[i] = (-a[4] * de + a[1] * dn) / det;
  }
}

namespace {

// PROJ marks failed points with HUGE_VAL; NaN is what the callers test.
void transformInPlace(PJ* p, PJ_DIRECTION direction, std::vector<double>& x,
                      std::vector<double>& y) {
  if (x.empty()) return;
  proj_trans_generic(p, direction, x.data(), sizeof(double), x.size(), y.data(), sizeof(double),
                     y.size(), nullptr, 0, 0, nullptr, 0, 0);
  for (std::size_t i = 0; i < x.size(); ++i)
    if (!std::isfinite(x[i]) || !std::isfinite(y[i]) || std::abs(x[i]) > 1e20 ||
        std::abs(y[i]) > 1e20)
      x[i] = y[i] = std::numeric_limits<double>::quiet_NaN();
}

}  // namespace

void GeoAnchor::mapToLonLat(std::vector<double>& x, std::vector<double>& y) const {
  mapToCrs(x, y);
  auto t = borrow();
  transformInPlace(t->geographic, PJ_INV, x, y);
  giveBack(std::move(t));
}

void GeoAnchor::webMercatorToMap(std::vector<double>& x, std::vector<double>& y) const {
  auto t = borrow();
  transformInPlace(t->mercator, PJ_FWD, x, y);
  giveBack(std::move(t));
  crsToMap(x, y);
}

void GeoAnchor::lonLatToWebMercator(double lon, double lat, double& x, double& y) {
  x = kEarthRadius * lon * kDeg;
  y = kEarthRadius * std::log(std::tan(kPi / 4.0 + lat * kDeg / 2.0));
}

void GeoAnchor::webMercatorToLonLat(double x, double y, double& lon, double& lat) {
  lon = x / kEarthRadius / kDeg;
  lat = (2.0 * std::atan(std::exp(y / kEarthRadius)) - kPi / 2.0) / kDeg;
}

}  // namespace terragrid
