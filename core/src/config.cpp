#include "terragrid/config.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <functional>
#include <limits>
#include <nlohmann/json.hpp>
#include <sstream>
#include <variant>

namespace terragrid {

namespace {

using json = nlohmann::json;

// One configuration key: where it lives in Config and what it may hold.
struct Param {
  std::string key;
  std::variant<double*, int*, std::int64_t*, bool*, std::string*> target;
  double min = -std::numeric_limits<double>::infinity();
  double max = std::numeric_limits<double>::infinity();
  std::vector<std::string> choices;  // for strings; empty = any
};

std::vector<Param> paramsOf(Config& c) {
  auto& s = c.segmentation;
  // clang-format off
  return {
      {"grid.size_m", &c.grid.size_m, 5.0, 1000.0, {}},
      {"grid.resolution_m", &c.grid.resolution_m, 0.01, 10.0, {}},
      {"sensor.height_m", &c.sensor.height_m, -10.0, 10.0, {}},
      {"sensor.vertical_angular_step", &c.sensor.vertical_angular_step, 1e-5, 0.5, {}},
      {"sensor.min_distance_m", &c.sensor.min_distance_m, 0.0, 50.0, {}},
      // The sensor→base extrinsic beyond the height (sensor_mount.hpp).
      {"sensor.x_m", &c.sensor.x_m, -100.0, 100.0, {}},
      {"sensor.y_m", &c.sensor.y_m, -100.0, 100.0, {}},
      {"sensor.roll_deg", &c.sensor.roll_deg, -180.0, 180.0, {}},
      {"sensor.pitch_deg", &c.sensor.pitch_deg, -90.0, 90.0, {}},
      {"sensor.yaw_deg", &c.sensor.yaw_deg, -180.0, 180.0, {}},
      {"segmentation.point_count_cell_variance_threshold", &s.point_count_cell_variance_threshold, 0, 30, {}},
      {"segmentation.max_ring", &s.max_ring, 0, 1024, {}},
      {"segmentation.distance_factor", &s.distance_factor, 0.0, 0.01, {}},
      {"segmentation.minimum_distance_factor", &s.minimum_distance_factor, 0.0, 0.01, {}},
      {"segmentation.minimum_point_height_threshold", &s.minimum_point_height_threshold, 0.0, 1.0, {}},
      {"segmentation.minimum_point_height_obstacle_threshold", &s.minimum_point_height_obstacle_threshold, 0.0, 0.2, {}},
      {"segmentation.outlier_tolerance", &s.outlier_tolerance, -0.5, 0.5, {}},
      {"segmentation.ground_patch_detection_minimum_point_count_threshold", &s.ground_patch_detection_minimum_point_count_threshold, 0.01, 1.0, {}},
      {"segmentation.patch_size_change_distance", &s.patch_size_change_distance, 0.0, 50.0, {}},
      {"segmentation.occupied_cells_decrease_factor", &s.occupied_cells_decrease_factor, 1.0, 100.0, {}},
      {"segmentation.occupied_cells_point_count_factor", &s.occupied_cells_point_count_factor, 1.0, 50.0, {}},
      {"segmentation.min_outlier_detection_ground_confidence", &s.min_outlier_detection_ground_confidence, 0.0, 5.0, {}},
      {"segmentation.thread_count", &s.thread_count, 1, 64, {}},
      {"segmentation.outlier_precheck_m", &s.outlier_precheck_m, 0.0, 5.0, {}},
      {"segmentation.outlier_ray_start_m", &s.outlier_ray_start_m, 0.0, 50.0, {}},
      {"segmentation.outlier_ray_step_m", &s.outlier_ray_step_m, 0.05, 10.0, {}},
      {"segmentation.outlier_ray_min_descent", &s.outlier_ray_min_descent, 0.0, 1.0, {}},
      {"segmentation.upward_block_confidence", &s.upward_block_confidence, 0.0, 1.0, {}},
      {"segmentation.fallback_confidence_step", &s.fallback_confidence_step, 0.0, 1.0, {}},
      {"segmentation.fallback_confidence_cap", &s.fallback_confidence_cap, 0.0, 1.0, {}},
      {"segmentation.confidence_floor", &s.confidence_floor, 0.0, 1.0, {}},
      {"segmentation.minimum_patch_points", &s.minimum_patch_points, 0, 1000, {}},
      {"segmentation.initial_confidence", &s.initial_confidence, 0.0, 1.0, {}},
      {"segmentation.initial_height", &s.initial_height, 0, 0, {"sensor", "base"}},
      {"segmentation.mode", &s.mode, 0, 0, {"terragrid", "groundgrid"}},
      {"segmentation.terrain_max_slope_deg", &s.terrain_max_slope_deg, 5.0, 60.0, {}},
      {"segmentation.terrain_max_step_m", &s.terrain_max_step_m, 0.05, 5.0, {}},
      {"segmentation.vehicle_prior_confidence", &s.vehicle_prior_confidence, 0.0, 1.0, {}},
      {"segmentation.vehicle_prior_radius_m", &s.vehicle_prior_radius_m, 0.0, 60.0, {}},
      {"segmentation.terrain_object_spread_m", &s.terrain_object_spread_m, 0.0, 10.0, {}},
      {"segmentation.terrain_known_ground_confidence", &s.terrain_known_ground_confidence, 0.0, 2.0, {}},
      {"segmentation.terrain_overhang_layers", &s.terrain_overhang_layers, 0.0, 3.0, {}},
      {"segmentation.terrain_gap_rise_m", &s.terrain_gap_rise_m, 0.0, 5.0, {}},
      {"segmentation.terrain_gap_length_m", &s.terrain_gap_length_m, 0.0, 120.0, {}},
      {"segmentation.terrain_far_level_step_m", &s.terrain_far_level_step_m, 0.0, 5.0, {}},
      {"segmentation.terrain_seen_low_margin_m", &s.terrain_seen_low_margin_m, 0.0, 5.0, {}},
      {"segmentation.terrain_shadow_over_m", &s.terrain_shadow_over_m, 0.0, 10.0, {}},
      {"segmentation.terrain_shadow_ray_slope", &s.terrain_shadow_ray_slope, 0.0, 1.0, {}},
      {"segmentation.terrain_shadow_depth_m", &s.terrain_shadow_depth_m, 0.0, 5.0, {}},
      {"octree.enabled", &c.octree.enabled, 0, 0, {}},
      {"octree.resolution_m", &c.octree.resolution_m, 0.01, 10.0, {}},
      {"octree.prob_hit", &c.octree.prob_hit, 0.5, 1.0, {}},
      {"octree.prob_miss", &c.octree.prob_miss, 0.0, 0.5, {}},
      {"octree.clamping_min", &c.octree.clamping_min, 0.0, 0.5, {}},
      {"octree.clamping_max", &c.octree.clamping_max, 0.5, 1.0, {}},
      {"octree.max_range_m", &c.octree.max_range_m, 0.0, 1000.0, {}},
      {"octree.ground_clears", &c.octree.ground_clears, 0, 0, {}},
      {"octree.ray_casting", &c.octree.ray_casting, 0, 0, {}},
      {"octree.keep_radius_m", &c.octree.keep_radius_m, 0.0, 100000.0, {}},
      {"octree.queue_capacity", &c.octree.queue_capacity, 1, 1024, {}},
      {"octree.worker_nice", &c.octree.worker_nice, 0, 19, {}},
      {"tiles.native_zoom", &c.tiles.native_zoom, 0, 30, {}},
      {"tiles.min_zoom", &c.tiles.min_zoom, 0, 30, {}},
      {"tiles.frame", &c.tiles.frame, 0, 0, {}},
      {"tiles.min_confidence", &c.tiles.min_confidence, 0.0, 1.0, {}},
      {"server.bind", &c.server.bind, 0, 0, {}},
      {"server.port", &c.server.port, 0, 65535, {}},
      {"server.api_token", &c.server.api_token, 0, 0, {}},
      {"server.max_body_bytes", &c.server.max_body_bytes, 1024.0, 4294967296.0, {}},
      {"server.ingest_queue_capacity", &c.server.ingest_queue_capacity, 1, 4096, {}},
      {"server.read_timeout_s", &c.server.read_timeout_s, 0.1, 3600.0, {}},
      {"server.max_connections", &c.server.max_connections, 1, 10000, {}},
      {"server.request_timeout_s", &c.server.request_timeout_s, 0.1, 3600.0, {}},
      {"server.keep_alive_timeout_s", &c.server.keep_alive_timeout_s, 0.1, 3600.0, {}},
      {"server.max_header_count", &c.server.max_header_count, 1, 1000, {}},
      {"server.max_header_bytes", &c.server.max_header_bytes, 256, 1048576, {}},
      {"server.cors_allowed_origins", &c.server.cors_allowed_origins, 0, 0, {}},
      {"server.allowed_hosts", &c.server.allowed_hosts, 0, 0, {}},
      {"server.data_dir", &c.server.data_dir, 0, 0, {}},
      {"server.web_dir", &c.server.web_dir, 0, 0, {}},
      {"server.log_level", &c.server.log_level, 0, 0, {"error", "warn", "info", "debug"}},
      {"pose.max_translation_m", &c.pose.max_translation_m, 1.0, 1e9, {}},
      {"pose.max_age_s", &c.pose.max_age_s, 0.0, 1e9, {}},
      {"pose.frame", &c.pose.frame, 0, 0, {"sensor", "base"}},
      {"store.enabled", &c.store.enabled, 0, 0, {}},
      {"store.backend", &c.store.backend, 0, 0, {"sqlite", "postgresql"}},
      {"store.url", &c.store.url, 0, 0, {}},
      {"store.writer", &c.store.writer, 0, 0, {}},
      {"store.path", &c.store.path, 0, 0, {}},
      {"store.chunk_cells", &c.store.chunk_cells, 4, 256, {}},
      {"store.region_size_m", &c.store.region_size_m, 1.0, 2000.0, {}},
      {"store.checkpoint_interval_s", &c.store.checkpoint_interval_s, 0.1, 86400.0, {}},
      {"store.prefetch_margin_m", &c.store.prefetch_margin_m, 0.0, 1000.0, {}},
      {"store.max_backlog_chunks", &c.store.max_backlog_chunks, 16, 10000000, {}},
      {"store.keeper_nice", &c.store.keeper_nice, 0, 19, {}},
      // map.geo: the map frame's geodetic anchor (geo_anchor.hpp); |lat| ≤ 85°, Web Mercator's reach
      {"map.geo.mode", &c.map.geo.mode, 0, 0, {"none", "origin", "epsg"}},
      {"map.geo.origin.lat_deg", &c.map.geo.origin_lat_deg, -85.0, 85.0, {}},
      {"map.geo.origin.lon_deg", &c.map.geo.origin_lon_deg, -180.0, 180.0, {}},
      {"map.geo.origin.alt_m", &c.map.geo.origin_alt_m, -1000.0, 10000.0, {}},
      {"map.geo.origin.heading_deg", &c.map.geo.origin_heading_deg, 0.0, 360.0, {}},
      {"map.geo.epsg", &c.map.geo.epsg, 0, 999999, {}},
      {"map.geo.offset.easting_m", &c.map.geo.offset_easting_m, -1e8, 1e8, {}},
      {"map.geo.offset.northing_m", &c.map.geo.offset_northing_m, -1e8, 1e8, {}},
      {"map.geo.offset.up_m", &c.map.geo.offset_up_m, -1e4, 1e4, {}},
      {"fleet.max_vehicles", &c.fleet.max_vehicles, 0, 1000, {}},
      {"fleet.vehicle_idle_timeout_s", &c.fleet.vehicle_idle_timeout_s, 0.0, 1e7, {}},
      {"fleet.vehicle_queue_scans", &c.fleet.vehicle_queue_scans, 1, 4096, {}},
      {"occupancy.min_height_above_ground_m", &c.occupancy.min_height_above_ground_m, -1.0, 10.0, {}},
      {"occupancy.max_height_above_ground_m", &c.occupancy.max_height_above_ground_m, 0.0, 50.0, {}},
      {"traversability.radius_m", &c.traversability.radius_m, 0.05, 5.0, {}},
      {"traversability.step_radius_m", &c.traversability.step_radius_m, 0.05, 10.0, {}},
      {"traversability.max_slope_deg", &c.traversability.max_slope_deg, 1.0, 89.0, {}},
      {"traversability.max_step_m", &c.traversability.max_step_m, 0.01, 5.0, {}},
      {"traversability.max_roughness_m", &c.traversability.max_roughness_m, 0.001, 5.0, {}},
  };
  // clang-format on
}

std::string rangeText(const Param& p) {
  std::ostringstream out;
  std::visit(
      [&](auto* ptr) {
        using T = std::remove_pointer_t<decltype(ptr)>;
        if constexpr (std::is_same_v<T, bool>) {
          out << "true or false";
        } else if constexpr (std::is_same_v<T, std::string>) {
          if (p.choices.empty()) {
            out << "a string";
          } else {
            out << "one of";
            for (const auto& ch : p.choices) out << " \"" << ch << "\"";
          }
        } else {
          out << (std::is_same_v<T, double> ? "a number" : "an integer") << " in [" << p.min << ", "
              << p.max << "]";
        }
      },
      p.target);
  return out.str();
}

void assign(const Param& p, const json& value, const std::string& origin) {
  auto fail = [&]() {
    throw ConfigError(origin + ": " + p.key + " = " + value.dump() + " is invalid: expected " +
                      rangeText(p));
  };
  std::visit(
      [&](auto* ptr) {
        using T = std::remove_pointer_t<decltype(ptr)>;
        if constexpr (std::is_same_v<T, bool>) {
          if (!value.is_boolean()) fail();
          *ptr = value.get<bool>();
        } else if constexpr (std::is_same_v<T, std::string>) {
          if (!value.is_string()) fail();
          const auto text = value.get<std::string>();
          if (!p.choices.empty() &&
              std::find(p.choices.begin(), p.choices.end(), text) == p.choices.end()) {
            fail();
          }
          *ptr = text;
        } else {
          if (!value.is_number() || value.is_boolean()) fail();
          const double d = value.get<double>();
          if (!std::isfinite(d) || d < p.min || d > p.max) fail();
          if constexpr (!std::is_same_v<T, double>) {
            if (!value.is_number_integer() && !value.is_number_unsigned() && d != std::floor(d)) {
              fail();
            }
            *ptr = static_cast<T>(d);
          } else {
            *ptr = d;
          }
        }
      },
      p.target);
}

const Param* findParam(const std::vector<Param>& params, const std::string& key) {
  for (const auto& p : params) {
    if (p.key == key) return &p;
  }
  return nullptr;
}

// Keys that existed and were taken out: a configuration still setting one gets why, not only
// "unknown key".
const char* removedKeyReason(const std::string& key) {
  if (key == "server.malloc_arenas")
    return "was removed: the server runs on jemalloc, whose arenas are set at its start "
           "(docs/configuration.md, \"The server's allocator\"); delete the key";
  return nullptr;
}

std::string unknownKey(const std::string& origin, const std::string& key) {
  if (const char* reason = removedKeyReason(key)) return origin + ": key \"" + key + "\" " + reason;
  return origin + ": unknown key \"" + key + "\"";
}

void applyObject(Config& config, const json& object, const std::string& prefix,
                 const std::string& origin, const std::vector<Param>& params) {
  for (auto it = object.begin(); it != object.end(); ++it) {
    const std::string key = prefix.empty() ? it.key() : prefix + "." + it.key();
    if (const Param* p = findParam(params, key)) {
      assign(*p, it.value(), origin);
    } else if (it.value().is_object()) {
      bool known_section = false;
      for (const auto& q : params) known_section |= q.key.rfind(key + ".", 0) == 0;
      if (!known_section) throw ConfigError(unknownKey(origin, key));
      applyObject(config, it.value(), key, origin, params);
    } else {
      throw ConfigError(unknownKey(origin, key));
    }
  }
}

void checkConsistency(const Config& c) {
  if (c.tiles.min_zoom > c.tiles.native_zoom) {
    throw ConfigError("tiles.min_zoom must not exceed tiles.native_zoom");
  }
  if (c.octree.clamping_min >= c.octree.clamping_max) {
    throw ConfigError("octree.clamping_min must be below octree.clamping_max");
  }
  // A region is one octree node: its side in voxels must be a power of two (≥ 4, the coarse
  // free-space leaves), so that regions cut the tree at node boundaries.
  const double voxels = c.store.region_size_m / c.octree.resolution_m;
  const long v = std::lround(voxels);
  if (std::abs(voxels - static_cast<double>(v)) > 1e-6 || v < 4 || (v & (v - 1)) != 0) {
    throw ConfigError(
        "store.region_size_m / octree.resolution_m must be a power of two >= 4 (got " +
        std::to_string(voxels) + "); e.g. 51.2 m at 0.2 m (256 voxels)");
  }
  // The PostgreSQL store's URL (its host, database and user are checked when the server
  // connects; an empty one with store.backend = "postgresql" stops the start there, since
  // --set applies one key at a time).
  const std::string& u = c.store.url;
  if (!u.empty() && u.rfind("postgresql://", 0) != 0 && u.rfind("postgres://", 0) != 0)
    throw ConfigError("store.url = \"" + u +
                      "\" is invalid: expected postgresql://[user@]host[:port]/database[?...]");
  if (c.store.writer.size() > 200)
    throw ConfigError("store.writer is invalid: at most 200 characters (got " +
                      std::to_string(c.store.writer.size()) + ")");
  // map.geo: the keys of one mode only, so that no key is set without effect.
  const GeoConfig& geo = c.map.geo;
  const GeoConfig unset;
  const bool origin_set =
      geo.origin_lat_deg != unset.origin_lat_deg || geo.origin_lon_deg != unset.origin_lon_deg ||
      geo.origin_alt_m != unset.origin_alt_m || geo.origin_heading_deg != unset.origin_heading_deg;
  const bool epsg_set = geo.epsg != unset.epsg || geo.offset_easting_m != unset.offset_easting_m ||
                        geo.offset_northing_m != unset.offset_northing_m ||
                        geo.offset_up_m != unset.offset_up_m;
  if (origin_set && geo.mode != "origin")
    throw ConfigError("map.geo.origin.* is set but map.geo.mode is \"" + geo.mode +
                      "\": set map.geo.mode to \"origin\" (or remove the origin)");
  if (epsg_set && geo.mode != "epsg")
    throw ConfigError("map.geo.epsg / map.geo.offset.* is set but map.geo.mode is \"" + geo.mode +
                      "\": set map.geo.mode to \"epsg\" (or remove them)");
  if (geo.mode == "epsg" && geo.epsg < 1024)
    throw ConfigError(
        "map.geo.mode \"epsg\" needs map.geo.epsg, the code of a projected CRS "
        "in metres (e.g. 32632 for UTM zone 32N)");
  if (!(c.occupancy.min_height_above_ground_m < c.occupancy.max_height_above_ground_m)) {
    throw ConfigError(
        "occupancy.min_height_above_ground_m must be below occupancy.max_height_above_ground_m");
  }
  const int cells = c.gridCells();
  if (cells < 16 || cells > 8192) {
    throw ConfigError("grid.size_m / grid.resolution_m gives " + std::to_string(cells) +
                      " cells per side; allowed [16, 8192]");
  }
}

}  // namespace

int Config::gridCells() const {
  return static_cast<int>(std::lround(grid.size_m / grid.resolution_m));
}

namespace {

// The keys of one JSON text / one "key=value" over `config`, without the consistency checks:
// a file and its --set overrides are checked once, together (so that the order of --set
// options, e.g. map.geo.mode before map.geo.epsg, does not matter).
void assignJson(Config& config, const std::string& json_text, const std::string& origin) {
  json doc;
  try {
    doc = json::parse(json_text, nullptr, true, /*ignore_comments=*/true);
  } catch (const json::parse_error& e) {
    throw ConfigError(origin + ": not valid JSON: " + e.what());
  }
  if (!doc.is_object()) throw ConfigError(origin + ": the configuration must be a JSON object");
  const auto params = paramsOf(config);
  applyObject(config, doc, "", origin, params);
}

void assignOverride(Config& config, const std::string& assignment) {
  const auto eq = assignment.find('=');
  if (eq == std::string::npos || eq == 0) {
    throw ConfigError("--set " + assignment + ": expected key=value");
  }
  const std::string key = assignment.substr(0, eq);
  const std::string text = assignment.substr(eq + 1);
  const auto params = paramsOf(config);
  const Param* p = findParam(params, key);
  if (!p) throw ConfigError(unknownKey("--set", key));
  json value;
  try {
    value = json::parse(text);
  } catch (const json::parse_error&) {
    value = text;  // a bare word is a string
  }
  assign(*p, value, "--set");
}

}  // namespace

void applyConfigJson(Config& config, const std::string& json_text, const std::string& origin) {
  Config updated = config;
  assignJson(updated, json_text, origin);
  checkConsistency(updated);
  config = updated;
}

void applyConfigOverride(Config& config, const std::string& assignment) {
  Config updated = config;
  assignOverride(updated, assignment);
  checkConsistency(updated);
  config = updated;
}

Config configWithOverrides(const std::vector<std::string>& overrides) {
  Config config;
  for (const auto& o : overrides) assignOverride(config, o);
  checkConsistency(config);
  return config;
}

Config loadConfig(const std::string& path, const std::vector<std::string>& overrides) {
  std::ifstream in(path);
  if (!in) throw ConfigError(path + ": cannot open the configuration file");
  std::stringstream text;
  text << in.rdbuf();
  Config config;
  assignJson(config, text.str(), path);
  for (const auto& o : overrides) assignOverride(config, o);
  checkConsistency(config);
  return config;
}

std::string configToJson(const Config& config, int indent) {
  Config copy = config;
  json out = json::object();
  for (const auto& p : paramsOf(copy)) {
    // "a.b.c" → out["a"]["b"]["c"], the nesting of the configuration file.
    std::string pointer = "/" + p.key;
    std::replace(pointer.begin(), pointer.end(), '.', '/');
    std::visit([&](auto* ptr) { out[json::json_pointer(pointer)] = *ptr; }, p.target);
  }
  // Never echo a secret.
  if (!config.server.api_token.empty()) out["server"]["api_token"] = "(set)";
  return out.dump(indent);
}

}  // namespace terragrid
