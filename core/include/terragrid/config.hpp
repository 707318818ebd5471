#pragma once
// The whole configuration of terragrid as one plain struct with defaults, mirrored by
// config/default.json. Every key is named by its dotted path (e.g. "segmentation.thread_count").
// Loading validates: an unknown key, a wrong type or a value out of range is a ConfigError naming
// the key and the allowed range.
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

namespace terragrid {

struct GridConfig {
  double size_m = 120.0;       // side of the square sliding grid (ALGORITHM 2)
  double resolution_m = 0.33;  // cell side
};

struct SensorConfig {
  double height_m = 1.73;  // sensor above the vehicle base (ALGORITHM 1)
  // Elevation step between lasers; sets the expected points per cell (ALGORITHM 3.2).
  double vertical_angular_step = 0.0034906585;
  double min_distance_m = 3.4641016151377544;  // sqrt(12): closer points are self-hits, ignored
  // The rest of the sensor→base extrinsic (sensor_mount.hpp): with height_m the sensor's
  // position in the base frame (x forward, y left, z up), and its rotation as roll, pitch, yaw
  // (URDF order: R = Rz(yaw)·Ry(pitch)·Rx(roll)). All zero: the sensor sits height_m straight
  // above the base, axes aligned (KITTI, and every configuration before these keys).
  double x_m = 0.0;
  double y_m = 0.0;
  double roll_deg = 0.0;
  double pitch_deg = 0.0;
  double yaw_deg = 0.0;
};

// Every parameter of ALGORITHM 4, with the reference's defaults, plus its hard constants.
struct SegmentationConfig {
  int point_count_cell_variance_threshold = 10;
  int max_ring = 1024;
  double distance_factor = 0.0001;
  double minimum_distance_factor = 0.0005;
  double minimum_point_height_threshold = 0.3;
  double minimum_point_height_obstacle_threshold = 0.1;
  double outlier_tolerance = 0.1;
  double ground_patch_detection_minimum_point_count_threshold = 0.25;
  double patch_size_change_distance = 20.0;
  double occupied_cells_decrease_factor = 5.0;
  double occupied_cells_point_count_factor = 20.0;
  double min_outlier_detection_ground_confidence = 1.25;
  int thread_count = 2;
  // Hard constants of the reference, exposed.
  double outlier_precheck_m = 0.2;        // only points this far below ground are ray-tested
  double outlier_ray_start_m = 3.0;       // the ray walk starts here ...
  double outlier_ray_step_m = 1.0;        // ... in steps of this
  double outlier_ray_min_descent = 0.01;  // ... and only for rays with u_z < −this
  double upward_block_confidence = 0.5;   // step 6: confident ground does not jump up
  double fallback_confidence_step = 0.1;  // step 8: c += this ...
  double fallback_confidence_cap = 0.5;   // ... capped here
  double confidence_floor = 0.001;        // decay never goes below
  int minimum_patch_points = 3;           // step 1: at least this many points per patch
  double initial_confidence = 1e-7;       // confidence of every cell of a new grid
  // Where a new grid's heights start: "sensor" (the reference: the first pose's z) or "base"
  // (the vehicle base, 1 sensor height lower).
  std::string initial_height = "sensor";

  // Which segmenter: "terragrid" (default: plane fit per patch, elevated-surface bound, vehicle
  // prior; core/src/terrain_patch_fit.hpp) or "groundgrid" (the reference, label for label).
  std::string mode = "terragrid";
  // terragrid mode only.
  double terrain_max_slope_deg = 32.0;    // steeper cell planes are not flat ground; cone slope
  double terrain_max_step_m = 0.3;        // a flat patch this far above the cone is elevated
  double vehicle_prior_confidence = 1.0;  // confidence that the base plane is ground at d = 0 ...
  double vehicle_prior_radius_m = 4.0;    // ... falling as exp(−(d / radius)²); 0: no prior
  // A cell whose points spread in z by more than this (standard deviation, m) holds an object's
  // side: a non-flat patch there moves down to the block's lowest point, not the cell's own.
  double terrain_object_spread_m = 0.1;
  // ... unless the cell's old ground is at least this confident and the cell's own low point is
  // not above it by more than outlier_tolerance: then its lowest points are that ground (rough
  // ground with a bush or a rock) and the block's lowest is only the terrain's relief.
  double terrain_known_ground_confidence = 0.05;
  // A second exception: the cell's points lie in two layers, (max − mean) · (mean − min) of its
  // z less than this many times its variance (1: two thin layers, ground under a crown or a
  // bush top; 3: points spread evenly, a wall from the ground up); 1 or less: never.
  double terrain_overhang_layers = 2.0;
  // The reach through cells without points (TerrainPatchFit::buildCone, cone_sweeps.cpp): it
  // follows the trend of the ground seen before the gap, at most this much above it (m) ...
  double terrain_gap_rise_m = 0.4;
  // ... in a gap up to this long (m, counted in cells); a longer gap rises at the slope limit.
  double terrain_gap_length_m = 5.0;
  // A flat 5 × 5 patch (beyond patch_size_change_distance) whose ground level stands more than
  // this above the cone moves its centre's height but earns no confidence: the block's cells do
  // not lie on the lowest reachable ground (a far bush top or crown in it). 5: never.
  double terrain_far_level_step_m = 0.1;
  // A far cell's height (beyond patch_size_change_distance) stands at most this much above the
  // lowest point any scan has seen in it, or in its 5 × 5 block rising at the slope limit per
  // cell (m): ground cannot lie above a point seen on it (SeenLowBound). 5: never.
  double terrain_seen_low_margin_m = 0.0;

  // The shadow rule (ray_shadows.hpp, cone_sweeps.cpp): the reach takes no long-gap rise
  // through an unseen cell whose lowest ray is grazing (slope above −terrain_shadow_ray_slope),
  // ends more than terrain_shadow_depth_m below the ray over the cell, passes more than
  // terrain_shadow_over_m above the path's anchor and ends on ground no higher than the anchor +
  // terrain_gap_rise_m: the shadow behind a dock top's far edge. 0 for terrain_shadow_over_m:
  // the rule is off (no ray table).
  double terrain_shadow_over_m = 0.7;
  double terrain_shadow_ray_slope = 0.06;
  double terrain_shadow_depth_m = 0.2;
};

struct OctreeConfig {
  bool enabled = true;
  double resolution_m = 0.2;
  double prob_hit = 0.7;
  double prob_miss = 0.4;
  double clamping_min = 0.1192;
  double clamping_max = 0.971;
  double max_range_m = 80.0;     // rays longer than this only clear (0: no limit)
  bool ground_clears = true;     // ground points clear the cells along their rays
  bool ray_casting = true;       // false: obstacle end points only, no free space
  double keep_radius_m = 150.0;  // nodes farther from the vehicle are deleted (0: keep all)
  int queue_capacity = 8;        // scans waiting for insertion before they are merged
  // Nice steps the insertion worker (ray casting) runs below the process (background_thread.hpp).
  int worker_nice = 10;
};

struct TilesConfig {
  int native_zoom = 20;  // at it one tile pixel is one grid cell (TileJSON maxzoom)
  int min_zoom = 14;
  std::string frame = "map";
  // Tiles, the heightmap and /terrain/height treat cells below this confidence as unknown
  // unless the request gives min_confidence=.
  double min_confidence = 1e-4;
};

struct ServerConfig {
  std::string bind = "127.0.0.1";
  int port = 8080;
  std::string api_token;  // empty: no token (TERRAGRID_TOKEN in the environment also sets it)
  std::int64_t max_body_bytes = 64ll * 1024 * 1024;
  int ingest_queue_capacity = 16;
  double read_timeout_s = 10.0;  // no byte of a request for this long: it fails
  // The connection layer (server/buffered_http_server.hpp): a thread per open connection.
  int max_connections = 512;          // more at once are answered 503 and closed
  double request_timeout_s = 30.0;    // head + body of one request (408 for a late head)
  double keep_alive_timeout_s = 5.0;  // an idle kept-alive connection is closed after this
  int max_header_count = 64;          // header lines per request (431 beyond)
  int max_header_bytes = 16384;       // request line + headers (431 beyond)
  // Request policy (server/request_policy.hpp), comma-separated lists.
  std::string cors_allowed_origins;  // e.g. "https://a.example,http://localhost:3000"; "*": any
  std::string allowed_hosts;         // Host names accepted; empty: automatic (see configuration.md)
  std::string data_dir = "data";
  std::string web_dir = "";
  // stderr log: error | warn | info (a line per request and per scan) | debug (with queries).
  std::string log_level = "info";  // empty: <source>/web, found next to the binary's build tree
};

// Bounds on the poses clients send (issue 11 item 4, issue 14 item 4).
struct PoseConfig {
  // A pose farther than this from the map origin is a 400 (beyond it the grid and octree
  // arithmetic lose meaning; 1e6 m is far past any drive in one map frame).
  double max_translation_m = 1e6;
  // A scan whose pose comes from /poses (interpolated, nearest or latest) more than this many
  // seconds from the pose(s) it uses is refused (400 stale_pose); 0: no limit.
  double max_age_s = 1.0;
  // Whose poses clients send (pose= and /poses): "sensor" (sensor→map, as KITTI) or "base"
  // (base→map, as odometry and TF give them); a base pose becomes the sensor pose through the
  // sensor→base extrinsic (sensor.x_m … sensor.yaw_deg, sensor.height_m).
  std::string frame = "sensor";
};

// The map store (store/): the map that outlives the window and the process.
struct StoreConfig {
  bool enabled = true;                 // the map outlives the window and the process (issue 12)
  std::string backend = "sqlite";      // "sqlite" | "postgresql"
  std::string path;                    // empty: <server.data_dir>/map.sqlite
  std::string url;                     // postgresql: postgresql://user@host:port/database
  std::string writer;                  // postgresql: this server's rows; empty: host:data_dir
  int chunk_cells = 32;                // terrain chunk side in grid cells (32 × 0.33 m = 10.56 m)
  double region_size_m = 51.2;         // obstacle region side; octree.resolution_m · 2^k
  double checkpoint_interval_s = 5.0;  // the live window is written this often
  double prefetch_margin_m = 30.0;     // chunks this far beyond the window are read ahead
  int max_backlog_chunks = 65536;      // dirty chunks kept while the store fails (~1 GiB)
  // Nice steps the map keeper's thread (checkpoints, store writes, prefetch, regions) runs below
  // the process (background_thread.hpp). 0: a lowered keeper misses checkpoint_interval_s
  // under load (docs/configuration.md).
  int keeper_nice = 0;
};

// The map frame's place on the Earth (map.geo.*, docs/configuration.md "map.geo"): none (a
// local metric frame), a geodetic origin with the heading of the map x axis, or a projected CRS
// by EPSG code minus an offset. GeoAnchor (geo_anchor.hpp) turns it into transforms.
struct GeoConfig {
  std::string mode = "none";  // none | origin | epsg
  // mode origin: the map origin (WGS84) and the compass bearing of the map +x axis (90: east).
  double origin_lat_deg = 0.0, origin_lon_deg = 0.0, origin_alt_m = 0.0;
  double origin_heading_deg = 90.0;
  // mode epsg: map x, y, z = easting − offset_easting, northing − offset_northing, h − offset_up.
  int epsg = 0;
  double offset_easting_m = 0.0, offset_northing_m = 0.0, offset_up_m = 0.0;
};

struct MapConfig {
  GeoConfig geo;
};

// Several vehicles on one server (POST /scans?vehicle=ID): each has its own grid (~15–22 MB of
// state at the defaults), segmenter, pose history and path; all share the obstacle map and store.
struct FleetConfig {
  // Named vehicles at once, besides the default one (no `vehicle=`); one more is refused (503).
  int max_vehicles = 8;
  // A named vehicle that sent nothing (scan or pose) for this long is freed: its window goes to
  // the store (when on), its grid and path are dropped. 0: never.
  double vehicle_idle_timeout_s = 600.0;
  // Scans one vehicle may hold in the ingest queue (queued or being segmented); one more is
  // refused (429), so a vehicle posting as fast as it can does not starve the others.
  int vehicle_queue_scans = 4;
};

// Navigation outputs (issue 16): the 2-D occupancy grid a navigation stack loads. A cell is
// occupied when an occupied octree voxel reaches into the band of heights above the terrain
// under it (not absolute z, so a slope does not become a wall).
struct OccupancyConfig {
  double min_height_above_ground_m = 0.3;  // lower edge of the band (curbs below are steps)
  double max_height_above_ground_m = 2.0;  // upper edge (a canopy above is no obstacle)
};

// Terrain analysis (issue 16): slope, roughness and step height over a radius, and the
// traversability 0-1 from them with these limits (core/include/terragrid/terrain_analysis.hpp).
struct TraversabilityConfig {
  double radius_m = 1.4;         // neighbourhood of a cell's plane fit
  double step_radius_m = 2.0;    // half the line along which a step is looked for
  double max_slope_deg = 30.0;   // steeper: traversability 0
  double max_step_m = 0.2;       // a higher step: 0
  double max_roughness_m = 0.1;  // rougher (RMS about the plane): 0
};

struct Config {
  GridConfig grid;
  SensorConfig sensor;
  SegmentationConfig segmentation;
  OctreeConfig octree;
  TilesConfig tiles;
  ServerConfig server;
  PoseConfig pose;
  StoreConfig store;
  MapConfig map;
  FleetConfig fleet;
  OccupancyConfig occupancy;
  TraversabilityConfig traversability;

  // Cells per side of the grid: round(size / resolution) (ALGORITHM 2).
  int gridCells() const;
};

class ConfigError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// Reads a JSON file (comments allowed) over the defaults; keys not in the file keep their
// default. Then applies `overrides`, each "dotted.key=value" (value parsed as JSON, else taken
// as a string). Throws ConfigError.
Config loadConfig(const std::string& path, const std::vector<std::string>& overrides = {});

// The defaults with overrides only (no file).
Config configWithOverrides(const std::vector<std::string>& overrides);

// Applies one JSON text (an object, comments allowed) over `config`. Throws ConfigError.
void applyConfigJson(Config& config, const std::string& json_text, const std::string& origin);

// Applies one "dotted.key=value". Throws ConfigError.
void applyConfigOverride(Config& config, const std::string& assignment);

// The configuration as a JSON object text (nested by section), e.g. for /status.
std::string configToJson(const Config& config, int indent = 2);

}  // namespace terragrid
