// Every route of the server, in one table (registerRoutes, at the end). A handler parses and
// validates with the helpers of http_util.hpp, calls the core, and serializes; errors are
// HttpError values turned into the same JSON answer everywhere.
#include "routes.hpp"

#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <limits>
#include <span>

#include "conditional_get.hpp"
#include "dem_export.hpp"
#include "fleet_terrain.hpp"
#include "nav_maps.hpp"
#include "pose_json.hpp"
#include "process_memory.hpp"
#include "server_log.hpp"
#include "terragrid/geo_anchor.hpp"
#include "terragrid/label.hpp"
#include "terragrid/mercator_tiles.hpp"
#include "terragrid/occupancy_map_files.hpp"
#include "terragrid/pcd_reader.hpp"
#include "terragrid/pose_history.hpp"
#include "terragrid/scan_decoder.hpp"
#include "terragrid/sensor_mount.hpp"
#include "terragrid/store/sqlite_memory.hpp"
#include "terragrid/tile_renderer.hpp"
// httplib last (its <resolv.h> breaks Eigen).
#include "buffered_http_server.hpp"
#include "http_util.hpp"
#include "registered_scan.hpp"
#include "request_policy.hpp"
#include "scan_body.hpp"
#include "scan_request_timing.hpp"
#include "stored_tile_cache.hpp"
#include "tile_request_timing.hpp"
#include "vehicle_query.hpp"

namespace terragrid::server {
namespace {

using Clock = std::chrono::steady_clock;
using nlohmann::json;
using Handler = std::function<void(const httplib::Request&, httplib::Response&)>;

double msSince(Clock::time_point t) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
}

std::string fixed(double v, int digits = 3) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%.*f", digits, v);
  return buf;
}

bool wantsOctets(const httplib::Request& req) {
  return req.get_header_value("Accept").find("application/octet-stream") != std::string::npos;
}

struct Context {
  MapService& service;
  RouteOptions options;
  TileRenderer renderer;
  // With map.geo: the Web-Mercator tiles (over `renderer`, so set once the context is in place).
  std::unique_ptr<MercatorTiles> mercator;
  NavMaps nav;
  // Map-frame tiles the store alone answers. 64 tiles (~2-4 MB of PNG): a viewer's screen of
  // far tiles and the next zoom's, without growing with the map.
  std::shared_ptr<StoredTileCache> stored_tiles = std::make_shared<StoredTileCache>(64);
  // The obstacle map's downloads (.bt, .ot, per box) last written: tags and versions (getOctree).
  std::shared_ptr<RememberedTags> octree_tags = std::make_shared<RememberedTags>(8);
};

// The vehicle a read is about (?vehicle=; without it the default one); 404 for an unknown ID.
std::shared_ptr<Vehicle> readVehicle(Context& ctx, const Query& q) {
  const auto id = vehicleQuery(q);
  auto vehicle = ctx.service.findVehicle(id);
  if (!vehicle)
    throw HttpError(404, "unknown_vehicle",
                    "no vehicle '" + *id + "' on this server (GET /api/v1/status lists them)");
  return vehicle;
}

// ---- POST /scans, POST /poses ------------------------------------------------------------------

// The pose of a scan: its `pose` query (bounded by pose.max_translation_m), else the posted pose
// for its stamp (or the latest without one) if that is at most pose.max_age_s old, else
// identity when nothing was posted.
PoseLookup scanPose(Context& ctx, const Query& q, std::optional<double> stamp,
                    const std::optional<std::string>& vehicle) {
  const PoseConfig& limits = ctx.service.config().pose;
  PoseLookup used;
  if (const auto text = q.text("pose")) {
    try {
      used.pose = parsePoseList(*text);
      checkPoseTranslation(used.pose, limits.max_translation_m);
    } catch (const std::invalid_argument& e) {
      throw HttpError(400, "bad_pose", e.what());
    }
    used.source = PoseSource::kQuery;
    return used;
  }
  const auto posted = ctx.service.lookupPose(stamp, vehicle);
  if (!posted) return used;  // identity
  if (limits.max_age_s > 0.0 && !(posted->age_s <= limits.max_age_s)) {
    const std::string age = std::isfinite(posted->age_s) ? fixed(posted->age_s) : "inf";
    throw HttpError(400, "stale_pose",
                    std::string("the nearest posted pose (") + poseSourceName(posted->source) +
                        ") is " + age + " s from the scan" +
                        (stamp ? "'s stamp" : " (posted that long ago; no stamp given)") +
                        ", more than pose.max_age_s = " + fixed(limits.max_age_s) +
                        " s: post a pose nearer to the scan, or send the pose with it (pose=)");
  }
  return *posted;
}

// `body` was read by the route wrapper (readBody) straight from the connection.
void postScans(Context& ctx, const httplib::Request& req, std::span<const std::uint8_t> body,
               httplib::Response& res) {
  const auto arrived = Clock::now();
  const Query q(req);
  const auto format = q.text("format");
  std::optional<std::string> error;
  if (format && *format != "pcd" && *format != "raw") {
    throw HttpError(415, "unsupported_media_type",
                    "format '" + *format + "' is not supported (pcd, or raw with fields=)");
  }
  const bool pcd = format && *format == "pcd";
  ScanFields fields = ScanFields::kXyzi;
  if (!pcd) {
    const std::string name = q.text("fields").value_or("xyzi");
    if (!parseScanFields(name, fields))
      throw HttpError(400, "bad_query", "fields must be xyzi, xyz or xyzir, got '" + name + "'");
  }
  const std::optional<double> stamp = q.number("stamp");
  // origin= (registered_scan.hpp): points in the map frame, the sensor origin given apart.
  const auto origin = registeredOrigin(q, ctx.service.config().pose);
  // vehicle= (vehicle_query.hpp): which vehicle's grid, poses and path.
  const std::optional<std::string> vehicle = vehicleQuery(q);
  PoseLookup used = scanPose(ctx, q, stamp, vehicle);
  used.pose = sensorPoseOf(used.pose, ctx.service.config());  // pose.frame (sensor_mount.hpp)
  if (origin) used = registeredPose(*origin, used);
  // The cloud stays with this thread (scan_body.hpp); the ingest thread reads it while this
  // request waits for its labels.
  ScanBody& held = ScanBody::local();
  PointCloud* cloud = &held.decoded();
  if (pcd) {
    const auto limit = static_cast<std::size_t>(ctx.service.config().server.max_body_bytes);
    if (const auto e = decodePcd(body, *cloud, limit))
      throw HttpError(e->too_large ? 413 : 400, e->too_large ? "payload_too_large" : "bad_body",
                      e->message);
  } else if (fields == ScanFields::kXyzi && body.size() % scanPointSize(fields) == 0) {
    cloud = &held.asXyzi();  // the body's bytes are the points: nothing to decode
  } else if ((error = decodeRawScan(body, fields, *cloud))) {
    throw HttpError(400, "bad_length", *error);
  }
  if (cloud->size() == 0) throw HttpError(400, "bad_body", "the scan holds no points");
  if (origin) cloud->frame = PointFrame::kMap;

  const std::size_t points = cloud->size();
  ScanRequestStages stages;
  stages.read_body_ms = scanBodyReadMs();
  stages.decode_ms = msSince(arrived);
  std::optional<std::future<ScanOutcome>> future;
  try {
    future = ctx.service.submitScan(*cloud, used.pose, vehicle,
                                    wantsOctets(req) ? &held.labels() : nullptr);
  } catch (const VehicleQueueFull& e) {
    res.set_header("Retry-After", "1");  // a share frees in a scan's time
    throw HttpError(429, "vehicle_queue_full", e.what());
  }
  if (!future) {
    res.set_header("Retry-After", "1");
    throw HttpError(503, "queue_full", "the ingest queue is full; retry later");
  }
  ScanOutcome outcome = future->get();
  const auto resumed = Clock::now();
  const double total_ms = msSince(arrived);
  ctx.service.observeRequest(total_ms);
  const ScanResult& r = outcome.result;
  const SegmentationTiming& t = r.timing;
  stages.queue_wait_ms = outcome.queue_wait_ms;
  stages.prepare_ms = outcome.prepare_ms;
  stages.segmentation_ms = t.total_ms;
  stages.handoff_ms =
      std::chrono::duration<double, std::milli>(resumed - outcome.labels_ready).count();
  res.set_header("Server-Timing", serverTimingHeader(stages));
  // The answer's own time, once built (its write is timed by the access log hook).
  struct Answered {
    Context& ctx;
    ScanRequestStages& stages;
    Clock::time_point resumed;
    ~Answered() {
      stages.answer_ms = msSince(resumed);
      ctx.service.observeScanRequest(stages);
      markScanAnswered();
    }
  } answered{ctx, stages, resumed};
  res.set_header("X-Scan", std::to_string(r.scan));
  res.set_header("X-Segmentation-Ms", fixed(t.total_ms));
  res.set_header("X-Total-Ms", fixed(total_ms));
  res.set_header("X-Pose-Source", poseSourceName(used.source));
  res.set_header("X-Queue-Wait-Scans", std::to_string(outcome.queue_wait_scans));
  if (vehicle) res.set_header("X-Vehicle", *vehicle);
  if (used.source != PoseSource::kIdentity) res.set_header("X-Pose-Age-S", fixed(used.age_s, 6));
  json warnings = json::array();
  if (r.teleport) {
    res.set_header("X-Teleport-M", fixed(r.jump_m));
    const Config& c = ctx.service.config();
    warnings.push_back("teleport: the sensor moved " + fixed(r.jump_m) +
                       " m since the last scan, at least the grid side (" +
                       fixed(c.gridCells() * c.grid.resolution_m) +
                       " m): the terrain grid was re-seated at the new position, and the octree "
                       "keeps only what lies within octree.keep_radius_m (" +
                       fixed(c.octree.keep_radius_m) + " m) of it");
  }
  noStore(res);
  if (wantsOctets(req)) {
    // Sent from the thread's buffer the ingest thread wrote them into (httplib writes the
    // answer on this thread, before the next request reuses it).
    const std::vector<std::uint8_t>& labels = held.labels();
    res.set_content_provider(
        labels.size(), "application/octet-stream",
        [&labels](std::size_t offset, std::size_t length, httplib::DataSink& sink) {
          return sink.write(reinterpret_cast<const char*>(labels.data()) + offset, length);
        });
    return;
  }
  json timing = {{"queue_wait", outcome.queue_wait_ms}, {"total", total_ms}};
  forEachStage(t, [&](const char* stage, double ms) { timing[stage] = ms; });
  json pose_used = {{"source", poseSourceName(used.source)}, {"age_s", used.age_s}};
  if (used.source == PoseSource::kIdentity) pose_used["age_s"] = nullptr;
  if (origin) pose_used["origin"] = {origin->x(), origin->y(), origin->z()};
  json answer = {{"scan", r.scan},
                 {"points", points},
                 {"pose", pose_used},
                 {"warnings", warnings},
                 {"ground", r.counts.ground},
                 {"obstacle", r.counts.obstacle},
                 {"outlier", r.counts.outlier},
                 {"unclassified", r.counts.unclassified},
                 {"queue_wait_scans", outcome.queue_wait_scans},
                 {"timing_ms", timing}};
  if (vehicle) answer["vehicle"] = *vehicle;
  sendJson(res, answer);
}

void postPoses(Context& ctx, const httplib::Request& req, httplib::Response& res) {
  const std::optional<std::string> vehicle = vehicleQuery(Query(req));
  const std::string type = req.get_header_value("Content-Type");
  if (!type.empty() && type.find("json") == std::string::npos)
    throw HttpError(415, "unsupported_media_type", "poses are JSON, got Content-Type " + type);
  const json j = parseJsonBody(req);
  if (!j.is_object()) throw HttpError(400, "bad_json", "the body must be a JSON object");
  PostedPose posted;
  try {
    posted = parsePoseJson(j, ctx.service.config().pose.max_translation_m);
  } catch (const std::invalid_argument& e) {
    throw HttpError(400, "bad_pose", e.what());
  }
  const std::size_t poses = ctx.service.addPose(posted.stamp, posted.pose, vehicle);
  json answer = {{"poses", poses}};
  if (vehicle) answer["vehicle"] = *vehicle;
  sendJson(res, answer);
}

// ---- terrain -----------------------------------------------------------------------------------

void layerAndEncoding(const Query& q, TileLayer& layer, TileEncoding& encoding) {
  const std::string l = q.text("layer").value_or("height");
  const std::string e = q.text("encoding").value_or("terrarium");
  if (!parseTileLayer(l, layer))
    throw HttpError(400, "bad_query",
                    "layer must be height, confidence, obstacles, occupancy, slope, roughness, "
                    "step or traversability, got '" +
                        l + "'");
  if (!parseTileEncoding(e, encoding))
    throw HttpError(400, "bad_query",
                    "encoding must be terrarium, mapbox, gray16 or color, got '" + e + "'");
}

// min_confidence= (cells below are unknown) and, for encoding=color, min= and max= (the ramp's
// ends in metres, both or neither, so a colour keeps its meaning from tile to tile).
TileOptions tileOptions(const Context& ctx, const Query& q) {
  TileOptions o;
  o.min_confidence = q.number("min_confidence").value_or(ctx.renderer.defaultMinConfidence());
  if (o.min_confidence < 0.0 || o.min_confidence > 1.0)
    throw HttpError(400, "bad_query", "min_confidence must be in [0, 1]");
  o.color_min = q.number("min");
  o.color_max = q.number("max");
  if (o.color_min.has_value() != o.color_max.has_value())
    throw HttpError(400, "bad_query", "give both min and max (the colour range in metres)");
  if (o.color_min && !(*o.color_max > *o.color_min))
    throw HttpError(400, "bad_query", "max must be above min");
  return o;
}

// encoding=color of slope, roughness and step without min/max: the ramp runs from 0 to the
// layer's traversability limit, so its top colour means "not traversable by this measure".
TileOptions navigationColorRange(const Context& ctx, TileLayer layer, TileOptions o) {
  if (o.color_min) return o;
  const TraversabilityConfig& t = ctx.service.config().traversability;
  if (layer == TileLayer::kSlope) o.color_min = 0.0, o.color_max = t.max_slope_deg;
  if (layer == TileLayer::kRoughness) o.color_min = 0.0, o.color_max = t.max_roughness_m;
  if (layer == TileLayer::kStep) o.color_min = 0.0, o.color_max = t.max_step_m;
  return o;
}

// The shortest text that reads back as `v` (0.01, not 0.010000000000000000208).
std::string shortestNumber(double v) {
  char buf[32];
  const auto end = std::to_chars(buf, buf + sizeof(buf), v).ptr;
  return std::string(buf, end);
}

// Whether a tile's answer names its colour ramp's ends (X-Color-Min/Max).
bool namesColorRange(TileLayer layer, TileEncoding encoding) {
  return encoding == TileEncoding::kColor && layer != TileLayer::kObstacles &&
         layer != TileLayer::kOccupancy;
}

// A tile's answer; `color_range` is read only where namesColorRange.
void sendPng(const httplib::Request& req, httplib::Response& res,
             const std::vector<std::uint8_t>& png, TileLayer layer, TileEncoding encoding,
             std::uint64_t scans, std::pair<double, double> color_range,
             const TileOptions& options) {
  sendWithEntityTag(req, res, std::string(png.begin(), png.end()), "image/png");
  res.set_header("X-Terrain-Scans", std::to_string(scans));
  res.set_header("X-Min-Confidence", shortestNumber(options.min_confidence));
  if (encoding == TileEncoding::kGray16) {
    res.set_header("X-Height-Scale", shortestNumber(TileRenderer::valueScale(layer)));
    res.set_header("X-Height-Offset", shortestNumber(TileRenderer::valueOffset(layer)));
  }
  if (namesColorRange(layer, encoding)) {
    res.set_header("X-Color-Min", shortestNumber(color_range.first));
    res.set_header("X-Color-Max", shortestNumber(color_range.second));
  }
}

void sendPng(const httplib::Request& req, httplib::Response& res,
             const std::vector<std::uint8_t>& png, TileLayer layer, TileEncoding encoding,
             const TerrainView& view, const TileOptions& options) {
  sendPng(req, res, png, layer, encoding, view.grid.scan_count,
          namesColorRange(layer, encoding) ? TileRenderer::colorRange(view, layer, options)
                                           : std::pair<double, double>{0.0, 0.0},
          options);
}

void getTileJson(Context& ctx, const httplib::Request& req, httplib::Response& res) {
  const Query q(req);
  TileLayer layer;
  TileEncoding encoding;
  layerAndEncoding(q, layer, encoding);
  const TileOptions options = navigationColorRange(ctx, layer, tileOptions(ctx, q));
  const std::string host = validUtf8(req.get_header_value("Host"));
  const std::string base = host.empty() ? "" : "http://" + host;
  // The template repeats the request's choices, so every tile a client fetches matches.
  std::string url = base + "/api/v1/terrain/tiles/{z}/{x}/{y}.png?layer=" + tileLayerName(layer) +
                    "&encoding=" + tileEncodingName(encoding);
  for (const char* key : {"min_confidence", "min", "max"})
    if (const auto v = q.text(key)) url += std::string("&") + key + "=" + *v;
  std::shared_ptr<const TerrainView> view = ctx.service.mapper().terrain();
  std::optional<std::array<double, 4>> extent;
  const LiveWindows windows = ctx.service.fleetWindows();
  if (!windows.empty()) extent = fleetExtent(windows);  // every vehicle's window
  if (auto* keeper = ctx.service.keeper()) {
    // The extent of the whole map (live window and store), not only the window.
    if (const auto b = keeper->bounds()) {
      std::array<double, 4> e{b->west, b->south, b->east, b->north};
      if (extent)
        e = {std::min(e[0], (*extent)[0]), std::min(e[1], (*extent)[1]),
             std::max(e[2], (*extent)[2]), std::max(e[3], (*extent)[3])};
      extent = e;
    }
  }
  if (extent) {
    auto whole = std::make_shared<TerrainView>(*view);
    if (!whole->grid.initialized && !windows.empty()) whole->grid = windows.front()->grid;
    whole->map_extent = extent;
    view = std::move(whole);
  }
  std::string body = ctx.renderer.tileJson(*view, url, layer, encoding, options);
  if (ctx.mercator) {
    // A geo-anchored map: this TileJSON stays in the map frame (no WGS84 bounds, which would
    // send a GIS client to these tiles with Web-Mercator indices); it names the one that is not.
    json j = json::parse(body);
    j["webmercator_tilejson"] = base + "/api/v1/terrain/mercator/tiles.json";
    body = j.dump();
  }
  res.set_content(body, "application/json");
  noStore(res);
}

// The terrain a tile samples: the live window when the tile lies inside it, else (with a store)
// the tile's pixel grid sampled from the live window first, then the store.
// With several vehicles, the tile's pixel grid sampled from every live window (FleetTerrain's
// rule where they overlap), then the store.
// `source`: whether the view is the committed store's alone (store::SampledSource; never with
// several vehicles' windows).
std::shared_ptr<const TerrainView> tileView(Context& ctx, int z, long x, long y,
                                            const LiveWindows& windows,
                                            store::SampledSource* source) {
  auto live = ctx.service.mapper().terrain();
  store::MapKeeper* keeper = ctx.service.keeper();
  const double pixel = ctx.renderer.pixelSize(z);
  const double span = TileRenderer::kTileSize * pixel;
  const double west = static_cast<double>(x) * span, north = -static_cast<double>(y) * span;
  if (!windows.empty()) {
    const auto base =
        keeper ? keeper->sampledView(west, north, pixel, TileRenderer::kTileSize) : nullptr;
    return fleetTileView(windows, base, west, north, pixel, TileRenderer::kTileSize);
  }
  if (!keeper) return live;
  const GridSnapshot& g = live->grid;
  if (g.initialized) {
    const double w = TileRenderer::windowWest(g), n = TileRenderer::windowNorth(g);
    if (west >= w && west + span <= w + g.length() && north <= n && north - span >= n - g.length())
      return live;
  }
  auto sampled = keeper->sampledView(west, north, pixel, TileRenderer::kTileSize, source);
  return sampled ? sampled : live;
}

// The values of a navigation layer at the samples of `grid`: occupancy 1 occupied, 0 free
// (unknown not known), else the analysis layer.
void navigationValues(Context& ctx, const RasterGrid& grid, TileLayer layer, double min_confidence,
                      std::vector<float>& values, std::vector<std::uint8_t>& known) {
  values.assign(grid.size(), 0.f);
  known.assign(grid.size(), 0);
  if (layer == TileLayer::kOccupancy) {
    const OccupancyRaster occ = ctx.nav.occupancy(grid, min_confidence);
    for (std::size_t k = 0; k < grid.size(); ++k) {
      known[k] = occ.cells[k] != CellOccupancy::kUnknown;
      values[k] = occ.cells[k] == CellOccupancy::kOccupied ? 1.f : 0.f;
    }
    return;
  }
  TerrainAnalysis a = ctx.nav.analysis(grid, min_confidence);
  values = std::move(layer == TileLayer::kSlope       ? a.slope_deg
                     : layer == TileLayer::kRoughness ? a.roughness_m
                     : layer == TileLayer::kStep      ? a.step_m
                                                      : a.traversability);
  known = std::move(a.known);
}

// A tile of a navigation layer (occupancy, slope, roughness, step, traversability), computed now
// over the whole map (NavMaps): on samples one cell apart, or one tile pixel apart at zooms coarser
// than the cells; each pixel shows the sample under its centre.
std::vector<std::uint8_t> navigationTile(Context& ctx, int z, long x, long y, TileLayer layer,
                                         TileEncoding encoding, const TileOptions& options,
                                         const TerrainView& view) {
  constexpr int kSize = TileRenderer::kTileSize;
  const double pixel = ctx.renderer.pixelSize(z);
  const double span = kSize * pixel;
  const double spacing = std::max(pixel, ctx.service.config().grid.resolution_m);
  const int n = std::max(1, static_cast<int>(std::ceil(span / spacing - 1e-9)));
  const RasterGrid grid{static_cast<double>(x) * span, -static_cast<double>(y) * span, spacing, n,
                        n};
  std::vector<float> samples;
  std::vector<std::uint8_t> have;
  navigationValues(ctx, grid, layer, options.min_confidence, samples, have);
  std::vector<float> values(kSize * kSize, 0.f);
  std::vector<std::uint8_t> known(kSize * kSize, 0);
  for (int j = 0; j < kSize; ++j) {
    const int sj = std::min(n - 1, static_cast<int>((j + 0.5) * pixel / spacing));
    for (int i = 0; i < kSize; ++i) {
      const int si = std::min(n - 1, static_cast<int>((i + 0.5) * pixel / spacing));
      const std::size_t k = grid.index(si, sj);
      values[j * kSize + i] = samples[k];
      known[j * kSize + i] = have[k];
    }
  }
  return ctx.renderer.renderValues(values, known, kSize, kSize, pixel, layer, encoding, view,
                                   options);
}

void getTile(Context& ctx, const httplib::Request& req, httplib::Response& res) {
  const Query q(req);
  TileLayer layer;
  TileEncoding encoding;
  layerAndEncoding(q, layer, encoding);
  const TileOptions options = navigationColorRange(ctx, layer, tileOptions(ctx, q));
  const auto [z, x, y] =
      parseTileIndices(req.matches[1].str(), req.matches[2].str(), req.matches[3].str());
  if (!ctx.renderer.validZoom(static_cast<int>(z)))
    throw HttpError(400, "bad_query",
                    "zoom must be in [0, " + std::to_string(ctx.renderer.nativeZoom() + 8) + "]");
  if (isNavigationLayer(layer)) {
    const auto live = ctx.service.mapper().terrain();
    try {
      sendPng(req, res,
              navigationTile(ctx, static_cast<int>(z), x, y, layer, encoding, options, *live),
              layer, encoding, *live, options);
    } catch (const std::length_error& e) {
      throw HttpError(400, "box_too_large", e.what());
    }
    return;
  }
  // A tile the store alone answers is made once per read generation (stored_tile_cache.hpp).
  TileRequestTiming timing;
  const LiveWindows windows = ctx.service.fleetWindows();
  store::MapKeeper* keeper = windows.empty() ? ctx.service.keeper() : nullptr;
  const StoredTileKey key{static_cast<int>(z), x, y, layer, encoding, options};
  if (keeper && ctx.stored_tiles->holds(key)) {
    const double pixel = ctx.renderer.pixelSize(static_cast<int>(z));
    const double span = TileRenderer::kTileSize * pixel;
    // The scans of the view judged store-only: a view taken after it may hold a scan that
    // reaches the tile, and its count would name a live tile this kept one is not.
    std::uint64_t scans = 0;
    if (const auto generation = keeper->storeOnlyGeneration(static_cast<double>(x) * span,
                                                            -static_cast<double>(y) * span, pixel,
                                                            TileRenderer::kTileSize, &scans))
      if (const auto held = ctx.stored_tiles->find(key, *generation)) {
        timing.endKept();
        sendPng(req, res, *held->png, layer, encoding, scans, held->color_range, options);
        res.set_header("Server-Timing", timing.header());
        return;
      }
  }
  store::SampledSource source;
  const auto view = tileView(ctx, static_cast<int>(z), x, y, windows, keeper ? &source : nullptr);
  timing.endView(source.read_ms);
  auto png = std::make_shared<const std::vector<std::uint8_t>>(
      ctx.renderer.renderTile(*view, static_cast<int>(z), x, y, layer, encoding, options));
  timing.endEncode();
  sendPng(req, res, *png, layer, encoding, *view, options);
  res.set_header("Server-Timing", timing.header());
  if (source.store_only)
    ctx.stored_tiles->insert(
        key, {source.generation, png,
              namesColorRange(layer, encoding) ? TileRenderer::colorRange(*view, layer, options)
                                               : std::pair<double, double>{0.0, 0.0}});
}

// ---- Web-Mercator tiles (map.geo) -------------------------------------------------------------

MercatorTiles& mercatorTiles(Context& ctx) {
  if (!ctx.mercator)
    throw HttpError(404, "not_anchored",
                    "the map frame has no geodetic anchor (map.geo.mode is none): Web-Mercator "
                    "tiles need map.geo.origin or map.geo.epsg (docs/configuration.md)");
  return *ctx.mercator;
}

// The map in map metres (west, south, east, north): with a store the whole stored map and the
// window, else the window.
Box mapExtent(Context& ctx, const TerrainView& live) {
  const GridSnapshot& g = live.grid;
  const double w = TileRenderer::windowWest(g), n = TileRenderer::windowNorth(g);
  Box extent{w, n - g.length(), w + g.length(), n};
  if (const auto f = fleetExtent(ctx.service.fleetWindows()))  // every vehicle's window
    extent = {std::min(extent[0], (*f)[0]), std::min(extent[1], (*f)[1]),
              std::max(extent[2], (*f)[2]), std::max(extent[3], (*f)[3])};
  if (auto* keeper = ctx.service.keeper())
    if (const auto b = keeper->bounds())
      extent = {std::min(extent[0], b->west), std::min(extent[1], b->south),
                std::max(extent[2], b->east), std::max(extent[3], b->north)};
  return extent;
}

void mercatorLayerAndEncoding(const Query& q, TileLayer& layer, TileEncoding& encoding) {
  layerAndEncoding(q, layer, encoding);
  if (isNavigationLayer(layer))
    throw HttpError(400, "bad_query",
                    std::string("the Web-Mercator tiles are height, confidence or obstacles; the "
                                "navigation layer ") +
                        tileLayerName(layer) + " is in the map frame's tiles");
  if (!MercatorTiles::servesEncoding(encoding))
    throw HttpError(400, "bad_query",
                    "the Web-Mercator tiles are terrarium, mapbox or color (gray16 is in the map "
                    "frame's tiles: its ±327 m do not hold heights above a datum)");
}

void getMercatorTileJson(Context& ctx, const httplib::Request& req, httplib::Response& res) {
  const MercatorTiles& tiles = mercatorTiles(ctx);
  const Query q(req);
  TileLayer layer;
  TileEncoding encoding;
  mercatorLayerAndEncoding(q, layer, encoding);
  const TileOptions options = tileOptions(ctx, q);
  const std::string host = validUtf8(req.get_header_value("Host"));
  std::string url = (host.empty() ? "" : "http://" + host) +
                    "/api/v1/terrain/mercator/{z}/{x}/{y}.png?layer=" + tileLayerName(layer) +
                    "&encoding=" + tileEncodingName(encoding);
  for (const char* key : {"min_confidence", "min", "max"})
    if (const auto v = q.text(key)) url += std::string("&") + key + "=" + *v;
  const auto view = ctx.service.mapper().terrain();
  res.set_content(tiles.tileJson(*view, mapExtent(ctx, *view), url, layer, encoding, options),
                  "application/json");
  noStore(res);
}

// The terrain under a Web-Mercator tile whose map box is `box`: the live window when the box
// lies in it, else (with a store) the box sampled from window and store at the tile's ground
// pixel (at least a cell, at most 1024 samples a side).
std::shared_ptr<const TerrainView> mercatorTileView(Context& ctx, int z, long x, long y,
                                                    const Box& box,
                                                    std::shared_ptr<const TerrainView> live) {
  store::MapKeeper* keeper = ctx.service.keeper();
  const LiveWindows windows = ctx.service.fleetWindows();  // several vehicles: all their windows
  const GridSnapshot& g = windows.empty() ? live->grid : windows.front()->grid;
  const double w = TileRenderer::windowWest(g), n = TileRenderer::windowNorth(g);
  if (windows.empty() && (!keeper || (g.initialized && box[0] >= w && box[2] <= w + g.length() &&
                                      box[3] <= n && box[1] >= n - g.length())))
    return live;
  const double side = std::max(box[2] - box[0], box[3] - box[1]);
  const Box tile = MercatorTiles::tileBox(z, x, y);
  double lon = 0.0, lat = 0.0;
  GeoAnchor::webMercatorToLonLat(0.5 * (tile[0] + tile[2]), 0.5 * (tile[1] + tile[3]), lon, lat);
  const double ground = MercatorTiles::groundPixel(z, lat);
  const double pixel = std::max({g.resolution, std::min(ground, side), side / 1024.0});
  const int size = std::clamp(static_cast<int>(std::ceil(side / pixel)) + 1, 1, 1025);
  auto sampled = keeper ? keeper->sampledView(box[0], box[3], pixel, size) : nullptr;
  if (!windows.empty()) return fleetTileView(windows, sampled, box[0], box[3], pixel, size);
  return sampled ? sampled : live;
}

void getMercatorTile(Context& ctx, const httplib::Request& req, httplib::Response& res) {
  const MercatorTiles& tiles = mercatorTiles(ctx);
  const Query q(req);
  TileLayer layer;
  TileEncoding encoding;
  mercatorLayerAndEncoding(q, layer, encoding);
  const TileOptions options = tileOptions(ctx, q);
  const auto [z, x, y] =
      parseTileIndices(req.matches[1].str(), req.matches[2].str(), req.matches[3].str());
  if (!tiles.validTile(z, x, y))
    throw HttpError(400, "bad_query",
                    "a Web-Mercator tile has z in [0, " + std::to_string(tiles.maxRequestZoom()) +
                        "] and x, y in [0, 2^z)");
  const auto live = ctx.service.mapper().terrain();
  const Box extent = mapExtent(ctx, *live);
  const auto box = tiles.mapBoxOfTile(static_cast<int>(z), x, y, extent);
  if (!box) throw HttpError(404, "outside_map", "the tile does not touch the map");
  const auto view = mercatorTileView(ctx, static_cast<int>(z), x, y, *box, live);
  const auto png =
      tiles.renderTile(*view, extent, static_cast<int>(z), x, y, layer, encoding, options);
  if (!png) throw HttpError(404, "no_terrain", "no known cell under this tile");
  sendPng(req, res, *png, layer, encoding, *view, options);
}

void setHeightmapPlacement(httplib::Response& res, const GridSnapshot& grid) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%.6f", TileRenderer::windowWest(grid));
  res.set_header("X-Map-West", buf);
  std::snprintf(buf, sizeof(buf), "%.6f", TileRenderer::windowNorth(grid));
  res.set_header("X-Map-North", buf);
  std::snprintf(buf, sizeof(buf), "%.6f", grid.resolution);
  res.set_header("X-Metres-Per-Pixel", buf);
}

void getHeightmap(Context& ctx, const httplib::Request& req, httplib::Response& res) {
  const Query q(req);
  TileLayer layer;
  TileEncoding encoding;
  layerAndEncoding(q, layer, encoding);
  const TileOptions options = navigationColorRange(ctx, layer, tileOptions(ctx, q));
  const auto view = readVehicle(ctx, q)->mapper().terrain();
  if (isNavigationLayer(layer)) {
    // The window's cells, one pixel each, of the navigation layer (computed now; where another
    // vehicle's window overlaps it, FleetTerrain's rule as in the height tiles).
    const RasterGrid grid = NavMaps::windowGrid(*view);
    std::vector<float> values;
    std::vector<std::uint8_t> known;
    navigationValues(ctx, grid, layer, options.min_confidence, values, known);
    sendPng(req, res,
            ctx.renderer.renderValues(values, known, grid.columns, grid.rows, grid.spacing, layer,
                                      encoding, *view, options),
            layer, encoding, *view, options);
  } else {
    sendPng(req, res, ctx.renderer.renderHeightmap(*view, layer, encoding, options), layer,
            encoding, *view, options);
  }
  setHeightmapPlacement(res, view->grid);
}

// The world file that places a saved heightmap.png in GIS tools (heightmap.png + heightmap.pgw
// side by side). The window moves with the vehicle: X-Terrain-Scans equal on both answers means
// they belong together.
void getHeightmapWorldFile(Context& ctx, const httplib::Request& req, httplib::Response& res) {
  const auto view = readVehicle(ctx, Query(req))->mapper().terrain();
  sendWithEntityTag(req, res, TileRenderer::worldFile(view->grid), "text/plain");
  res.set_header("Content-Disposition", "attachment; filename=\"heightmap.pgw\"");
  res.set_header("X-Terrain-Scans", std::to_string(view->grid.scan_count));
  setHeightmapPlacement(res, view->grid);
}

// The navigation layers at one position (the cell under it): slope, roughness, step and
// traversability (null where the analysis knows nothing) and the occupancy state.
json navigationAt(Context& ctx, double x, double y, double min_confidence) {
  const double res = ctx.service.config().grid.resolution_m;
  const RasterGrid one{x - 0.5 * res, y + 0.5 * res, res, 1, 1};
  const TerrainAnalysis a = ctx.nav.analysis(one, min_confidence);
  // Occupancy with the neighbours the PGM has around the cell (a voxel over unknown terrain
  // borrows the terrain of a neighbour within 3 cells): the centre of 7 × 7.
  const RasterGrid around{x - 3.5 * res, y + 3.5 * res, res, 7, 7};
  const OccupancyRaster o = ctx.nav.occupancy(around, min_confidence);
  const bool known = a.known[0] != 0;
  auto value = [&](float v) { return known ? json(v) : json(nullptr); };
  const CellOccupancy state = o.cells[around.index(3, 3)];
  return {{"slope_deg", value(a.slope_deg[0])},
          {"roughness_m", value(a.roughness_m[0])},
          {"step_m", value(a.step_m[0])},
          {"traversability", value(a.traversability[0])},
          {"occupancy", state == CellOccupancy::kOccupied ? "occupied"
                        : state == CellOccupancy::kFree   ? "free"
                                                          : "unknown"}};
}

void getHeight(Context& ctx, const httplib::Request& req, httplib::Response& res) {
  TileRequestTiming timing;  // cpu, total, runq, sleep and the named waits (docs/api.md)
  const Query q(req);
  const auto x = q.number("x"), y = q.number("y");
  if (!x || !y) throw HttpError(400, "bad_query", "x and y (map metres) are required");
  if (!std::isfinite(*x) || !std::isfinite(*y))
    throw HttpError(400, "bad_query", "x and y must be finite");
  const auto view = ctx.service.mapper().terrain();
  const TileOptions options = tileOptions(ctx, q);
  const LiveWindows windows = ctx.service.fleetWindows();
  // Several vehicles: every live window (FleetTerrain's rule where they overlap), then the store.
  const TerrainSample s = !windows.empty()
                              ? fleetSample(windows, *x, *y, options.min_confidence)
                              : TileRenderer::sample(*view, *x, *y, options.min_confidence);
  if (!s.inside) {
    // Outside the window: the stored map, if any.
    TerrainCell cell;
    store::MapKeeper* keeper = ctx.service.keeper();
    if (!keeper || !keeper->cellAt(*x, *y, cell))
      throw HttpError(404, "outside_grid",
                      keeper ? "nothing is mapped at this position (window or store)"
                             : "the position is outside the terrain window");
    json answer = {{"x", *x},
                   {"y", *y},
                   {"height", cell.height},
                   {"confidence", cell.confidence},
                   {"known", cell.observed > 0.f && cell.confidence >= options.min_confidence},
                   {"obstacles", cell.obstacles},
                   {"source", "store"},
                   {"scans", view->grid.scan_count}};
    answer.update(navigationAt(ctx, *x, *y, options.min_confidence));
    sendJson(res, answer);
    res.set_header("Server-Timing", timing.header());
    return;
  }
  json answer = {{"x", *x},
                 {"y", *y},
                 {"height", s.height},
                 {"confidence", s.confidence},
                 {"known", s.known},
                 {"obstacles", s.obstacles},
                 {"source", "live"},
                 {"scans", view->grid.scan_count}};
  answer.update(navigationAt(ctx, *x, *y, options.min_confidence));
  sendJson(res, answer);
  res.set_header("Server-Timing", timing.header());
}

// GET /terrain/dem.tif: the query checked and the GeoTIFF made in dem_export.cpp.
void getDem(Context& ctx, const httplib::Request& req, httplib::Response& res) {
  const Query q(req);
  // Without a box: the window of the vehicle (?vehicle=ID; the default one without it).
  const auto view = readVehicle(ctx, q)->mapper().terrain();
  std::string tiff;
  std::optional<DemGeoreference> georef;
  if (const GeoAnchor* anchor = ctx.options.geo_anchor.get())
    georef = DemGeoreference{anchor->crsWkt(), anchor->mapToCrs(), anchor->heightOffset()};
  const DemGeoreference* geo = georef ? &*georef : nullptr;
  try {
    const auto box = DemExport::parseBox(q.text("min"), q.text("max"));
    const float min_confidence = DemExport::parseMinConfidence(
        q.text("min_confidence"), static_cast<float>(ctx.renderer.defaultMinConfidence()));
    store::MapKeeper* keeper = ctx.service.keeper();
    const LiveWindows windows = ctx.service.fleetWindows();
    const bool fleet = !windows.empty();
    // Bands 2-5: the terrain analysis of the same pixels (slope, roughness, step,
    // traversability), over the whole map like the heights.
    const DemGrid pixels = DemExport::gridOf(*view, box);
    const TerrainAnalysis a = ctx.nav.analysis(
        {pixels.west, pixels.north, pixels.pixel, pixels.width, pixels.height}, min_confidence);
    auto band = [&](const char* name, const std::vector<float>& v) {
      DemBand b{name, v};
      for (std::size_t k = 0; k < b.values.size(); ++k)
        if (!a.known[k]) b.values[k] = std::numeric_limits<float>::quiet_NaN();
      return b;
    };
    const std::vector<DemBand> bands = {
        band("slope_deg", a.slope_deg), band("roughness_m", a.roughness_m),
        band("step_m", a.step_m), band("traversability", a.traversability)};
    if ((keeper || fleet) && box) {
      // With a store (or several vehicles) the box may lie anywhere on the map: the cells of the
      // box from the live windows (FleetTerrain's rule), then the store (MapKeeper::raster),
      // each pixel the cell under its centre.
      const DemGrid grid = DemExport::gridFor(*box, view->grid.resolution);
      const double pad = view->grid.resolution;
      const store::TerrainRaster r =
          keeper ? keeper->raster(grid.west - pad, grid.north - grid.height * grid.pixel - pad,
                                  grid.west + grid.width * grid.pixel + pad, grid.north + pad,
                                  static_cast<std::size_t>(DemExport::kMaxPixels) * 2)
                 : store::TerrainRaster{};
      tiff = DemExport::geoTiff(
          grid, min_confidence,
          [&](double x, double y) {
            if (fleet) {
              TerrainCell live;
              if (fleetCell(windows, x, y, live))
                return DemSample{live.observed > 0.f && live.confidence >= min_confidence,
                                 live.height, live.confidence};
            }
            if (r.columns == 0) return DemSample{};
            const CellIndex i = r.lattice.cellOf(x, y);
            const std::int64_t col = i.ix - r.ix0, row = r.iy1 - i.iy;
            if (col < 0 || row < 0 || col >= r.columns || row >= r.rows) return DemSample{};
            const TerrainCell& c = r.cells[static_cast<std::size_t>(row) * r.columns + col];
            const bool known = c.observed > 0.f && c.confidence >= min_confidence;
            return DemSample{known, c.height, c.confidence};
          },
          geo, bands);
    } else {
      tiff = DemExport::fromView(*view, box, min_confidence, nullptr, geo, bands);
    }
  } catch (const DemError& e) {
    throw HttpError(400, "bad_query", e.what());
  } catch (const std::length_error& e) {
    throw HttpError(400, "box_too_large", e.what());
  }
  res.set_content(tiff, "image/tiff");
  res.set_header("Content-Disposition", "attachment; filename=\"dem.tif\"");
  res.set_header("X-Terrain-Scans", std::to_string(view->grid.scan_count));
  noStore(res);
}

// ---- navigation map: GET /map/occupancy.pgm and .yaml (ROS map_server / Nav2)
// ----------------------

// The pixels of ?min=x,y&max=x,y (whole cells of the map frame, at most DemExport::kMaxPixels), or
// without a box the live window (?vehicle=ID: that vehicle's).
RasterGrid occupancyGridOf(Context& ctx, const Query& q, float& min_confidence) {
  try {
    const auto box = DemExport::parseBox(q.text("min"), q.text("max"));
    min_confidence = DemExport::parseMinConfidence(
        q.text("min_confidence"), static_cast<float>(ctx.renderer.defaultMinConfidence()));
    if (!box) return NavMaps::windowGrid(*readVehicle(ctx, q)->mapper().terrain());
    const DemGrid g = DemExport::gridFor(*box, ctx.service.config().grid.resolution_m);
    return {g.west, g.north, g.pixel, g.width, g.height};
  } catch (const DemError& e) {
    throw HttpError(400, "bad_query", e.what());
  }
}

void getOccupancyPgm(Context& ctx, const httplib::Request& req, httplib::Response& res) {
  float min_confidence = 0.f;
  const RasterGrid grid = occupancyGridOf(ctx, Query(req), min_confidence);
  OccupancyRaster map;
  try {
    map = ctx.nav.occupancy(grid, min_confidence);
  } catch (const std::length_error& e) {
    throw HttpError(400, "box_too_large", e.what());
  }
  sendWithEntityTag(req, res, occupancyPgm(map), "image/x-portable-graymap");
  res.set_header("Content-Disposition", "attachment; filename=\"occupancy.pgm\"");
  res.set_header("X-Terrain-Scans",
                 std::to_string(ctx.service.mapper().terrain()->grid.scan_count));
}

void getOccupancyYaml(Context& ctx, const httplib::Request& req, httplib::Response& res) {
  float min_confidence = 0.f;
  OccupancyRaster placement;
  placement.grid = occupancyGridOf(ctx, Query(req), min_confidence);
  sendWithEntityTag(req, res, occupancyYaml(placement, "occupancy.pgm"), "application/yaml");
  res.set_header("Content-Disposition", "attachment; filename=\"occupancy.yaml\"");
}

// ---- octree ------------------------------------------------------------------------------------

// The obstacle box of ?min=x,y,z&max=x,y,z (the leaves whose centre is in it); infinite (the
// whole map) without one. `boxed` says whether one was given.
std::pair<Eigen::Vector3d, Eigen::Vector3d> obstacleBox(const Query& q, bool* boxed = nullptr) {
  const auto box = q.box();
  if (boxed) *boxed = box.has_value();
  if (!box) {
    constexpr double kInf = std::numeric_limits<double>::infinity();
    return {Eigen::Vector3d::Constant(-kInf), Eigen::Vector3d::Constant(kInf)};
  }
  const auto& [lo, hi] = *box;
  return {Eigen::Vector3d(lo[0], lo[1], lo[2]), Eigen::Vector3d(hi[0], hi[1], hi[2])};
}

// The file of getOctree, written: in a temporary file (`body`) or, the live tree alone without a
// box or anchor move, in `data`; its ETag and X-Map-Origin.
struct OctreeDownload {
  std::shared_ptr<SpooledBody> body;
  std::string data;
  std::string etag;
  std::string origin;
};

OctreeDownload writeOctreeDownload(Context& ctx, bool full, bool boxed, const Eigen::Vector3d& min,
                                   const Eigen::Vector3d& max) {
  OctreeDownload d;
  const ObstacleOctree& octree = ctx.service.mapper().octree();
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  // The file written into a temporary file as it is made (region by region: never the whole
  // map's tree or file in memory), then sent from it.
  const auto spool = [&](const char* bytes, std::size_t n) { d.body->append(bytes, n); };
  if (store::MapKeeper* keeper = ctx.service.keeper()) {
    d.body = std::make_shared<SpooledBody>();
    try {
      keeper->writeOctreeFile(full, min, max, origin, spool);
    } catch (const std::length_error& e) {
      throw HttpError(400, "box_too_large", e.what());
    }
  } else if (boxed || !octree.anchor().isZero()) {
    // The live tree's keys are relative to its anchor: map coordinates in the file.
    d.body = std::make_shared<SpooledBody>();
    const double size = ctx.service.config().store.region_size_m;
    try {
      const auto [sx, sy] = octree.writeMapFile({}, size, min, max, full,
                                                octree.liveMayMeet(min, max), nullptr, spool);
      origin = {static_cast<double>(sx) * size, static_cast<double>(sy) * size, 0.0};
    } catch (const std::length_error& e) {
      throw HttpError(400, "box_too_large", e.what());
    }
  } else {
    d.data = full ? octree.fullSnapshot() : octree.prunedBinarySnapshot();
  }
  d.etag = d.body ? d.body->entityTag() : entityTag(d.data);
  char buf[96];
  std::snprintf(buf, sizeof(buf), "%.3f,%.3f,%.3f", origin.x(), origin.y(), origin.z());
  d.origin = buf;
  return d;
}

// The whole obstacle map, or the leaves whose centre is in ?min=x,y,z&max=x,y,z: the live tree,
// and with a store every stored region too. A conditional GET whose If-None-Match names the tag
// last written for the same file and box, the map's version unchanged since, is answered 304
// without writing the file (RememberedTags).
void getOctree(Context& ctx, bool full, const httplib::Request& req, httplib::Response& res) {
  const Query q(req);
  bool boxed = false;
  const auto [min, max] = obstacleBox(q, &boxed);
  char key[160];
  std::snprintf(key, sizeof(key), "%s %.17g,%.17g,%.17g %.17g,%.17g,%.17g", full ? "ot" : "bt",
                min.x(), min.y(), min.z(), max.x(), max.y(), max.z());
  const auto version = ctx.service.obstacleMapVersion();  // before the file is written
  std::optional<RememberedTags::Tag> tag;
  if (version && req.has_header("If-None-Match")) tag = ctx.octree_tags->find(key, *version);
  const auto disposition = [&] {
    res.set_header("Content-Disposition", full ? "attachment; filename=\"octree.ot\""
                                               : "attachment; filename=\"octree.bt\"");
  };
  if (tag && ifNoneMatchMatches(req.get_header_value("If-None-Match"), tag->etag)) {
    ctx.octree_tags->countRemembered();
    res.set_header("X-Map-Origin", tag->origin);
    notModified(req, res, tag->etag);
    disposition();
    return;
  }
  OctreeDownload d = writeOctreeDownload(ctx, full, boxed, min, max);
  ctx.octree_tags->countWritten();
  if (version) ctx.octree_tags->remember(key, *version, {d.etag, d.origin});
  res.set_header("X-Map-Origin", d.origin);
  if (d.body) {
    SpooledBody::send(d.body, req, res, "application/octet-stream");
  } else if (!notModified(req, res, d.etag)) {
    res.set_content(std::move(d.data), "application/octet-stream");
  }
  disposition();
}

std::optional<Eigen::Vector3d> jsonTriple(const json& j, const char* key) {
  if (!j.contains(key)) return std::nullopt;
  const json& v = j[key];
  if (!v.is_array() || v.size() != 3 || !v[0].is_number() || !v[1].is_number() || !v[2].is_number())
    throw HttpError(400, "bad_query", std::string("'") + key + "' must be [x, y, z]");
  Eigen::Vector3d p(v[0].get<double>(), v[1].get<double>(), v[2].get<double>());
  if (!p.allFinite()) throw HttpError(400, "bad_query", std::string("'") + key + "' not finite");
  return p;
}

void postOctreeClear(Context& ctx, const httplib::Request& req, httplib::Response& res) {
  const Query q(req);
  std::optional<Eigen::Vector3d> lo, hi;
  if (const auto a = q.triple("min")) lo = Eigen::Vector3d((*a)[0], (*a)[1], (*a)[2]);
  if (const auto b = q.triple("max")) hi = Eigen::Vector3d((*b)[0], (*b)[1], (*b)[2]);
  if (!req.body.empty()) {
    const json j = parseJsonBody(req);
    if (!j.is_object()) throw HttpError(400, "bad_json", "the body must be a JSON object");
    if (auto v = jsonTriple(j, "min")) lo = v;
    if (auto v = jsonTriple(j, "max")) hi = v;
  }
  if (!lo || !hi) throw HttpError(400, "bad_query", "min and max (x,y,z) are required");
  if ((lo->array() > hi->array()).any())
    throw HttpError(400, "bad_query", "min must not exceed max on any axis");
  // With a store, the box is cleared in the whole map (and stays cleared after a restart).
  store::MapKeeper* keeper = ctx.service.keeper();
  const std::size_t deleted =
      keeper ? keeper->clearObstacles(*lo, *hi) : ctx.service.mapper().octree().clearBox(*lo, *hi);
  sendJson(res, {{"deleted_leaves", deleted}});
}

// ?scope=live (default): the live window, octree, path and last scan start over; a store keeps
// everything it holds (the new window starts from it). ?scope=all: the store is emptied too.
void postMapReset(Context& ctx, const httplib::Request& req, httplib::Response& res) {
  const Query q(req);
  const std::string scope = q.text("scope").value_or("live");
  if (scope != "live" && scope != "all")
    throw HttpError(400, "bad_query", "scope must be live or all, got '" + scope + "'");
  const bool all = scope == "all";
  auto done = ctx.service.submitReset(all);
  if (!done) {
    res.set_header("Retry-After", "1");
    throw HttpError(503, "queue_full", "the ingest queue is full; retry later");
  }
  try {
    done->get();
  } catch (const store::StoreError& e) {
    res.set_header("Retry-After", "5");
    throw HttpError(503, "store_error", std::string("the store could not be wiped: ") + e.what());
  }
  const bool store = ctx.service.keeper() != nullptr;
  json wiped = {"live_window", "octree", "path", "last_scan"};
  if (all && store) wiped.push_back("store");
  sendJson(res,
           {{"reset", true}, {"scope", scope}, {"wiped", wiped}, {"store_kept", store && !all}});
}

// Writes the live map to the store now and answers once it is committed.
void postMapCheckpoint(Context& ctx, const httplib::Request&, httplib::Response& res) {
  store::MapKeeper* keeper = ctx.service.keeper();
  if (!keeper) throw HttpError(404, "no_store", "the map store is off (store.enabled = false)");
  const auto start = Clock::now();
  const bool ok = keeper->checkpointNow();
  const store::KeeperStatus s = keeper->status();
  if (!ok) {
    res.set_header("Retry-After", "5");
    throw HttpError(503, "store_error", "the checkpoint failed: " + s.last_error);
  }
  sendJson(res, {{"checkpoint", s.checkpoints},
                 {"scan", s.last_checkpoint_scan},
                 {"chunks", s.extent.chunks},
                 {"regions", s.extent.regions},
                 {"ms", msSince(start)}});
}

// ---- viewer data -------------------------------------------------------------------------------

void getLastScan(Context& ctx, const httplib::Request& req, httplib::Response& res) {
  const Query q(req);
  const long max_points = q.integer("max_points", 0, 0, 100000000);
  const auto scan = readVehicle(ctx, q)->mapper().lastScan();
  std::vector<float> out;
  if (scan) {
    std::vector<std::size_t> finite;
    finite.reserve(scan->points.size());
    for (std::size_t i = 0; i < scan->points.size(); ++i)
      if (scan->points[i].allFinite()) finite.push_back(i);
    const std::size_t n = finite.size();
    const std::size_t k =
        max_points > 0 && n > static_cast<std::size_t>(max_points)
            ? (n + static_cast<std::size_t>(max_points) - 1) / static_cast<std::size_t>(max_points)
            : 1;
    out.reserve(4 * (n / k + 1));
    for (std::size_t j = 0; j < n; j += k) {
      const std::size_t i = finite[j];
      const Eigen::Vector3f& p = scan->points[i];
      out.insert(out.end(), {p.x(), p.y(), p.z(), static_cast<float>(scan->labels[i])});
    }
  }
  res.set_header("X-Point-Count", std::to_string(out.size() / 4));
  if (scan) res.set_header("X-Scan", std::to_string(scan->sequence));
  noStore(res);
  res.set_content(std::string(reinterpret_cast<const char*>(out.data()), out.size() * 4),
                  "application/octet-stream");
}

// The occupied leaves of the obstacle map (the .ot's merge of the live tree and the store), of
// the whole map or of ?min=x,y,z&max=x,y,z, at map coordinates.
void getVoxels(Context& ctx, const httplib::Request& req, httplib::Response& res) {
  const Query q(req);
  const long max_voxels = q.integer("max_voxels", 0, 0, 100000000);
  const auto [min, max] = obstacleBox(q);
  std::vector<float> v;
  try {
    v = ctx.service.obstacleVoxels(min, max, static_cast<std::size_t>(max_voxels));
  } catch (const std::length_error& e) {
    throw HttpError(400, "box_too_large", e.what());
  }
  res.set_header("X-Voxel-Count", std::to_string(v.size() / 4));
  noStore(res);
  res.set_content(std::string(reinterpret_cast<const char*>(v.data()), v.size() * 4),
                  "application/octet-stream");
}

void getPath(Context& ctx, const httplib::Request& req, httplib::Response& res) {
  const Query q(req);
  const auto vehicle = readVehicle(ctx, q);
  json points = json::array();
  for (const Eigen::Vector3d& p : vehicle->mapper().path()) points.push_back({p.x(), p.y(), p.z()});
  json answer = {{"points", std::move(points)}};
  if (q.text("vehicle")) answer["vehicle"] = vehicle->id();
  sendJson(res, answer);
}

// ---- status ------------------------------------------------------------------------------------

json storeStatus(Context& ctx) {
  store::MapKeeper* keeper = ctx.service.keeper();
  if (!keeper) return {{"enabled", false}};
  const store::KeeperStatus s = keeper->status();
  return {{"enabled", true},
          {"location", s.location},
          {"backend", ctx.service.config().store.backend},
          {"shared", keeper->store().shared()},
          {"ok", s.last_error.empty()},
          {"last_error", s.last_error.empty() ? json(nullptr) : json(s.last_error)},
          {"errors", s.write_errors + s.read_errors},
          {"write_errors", s.write_errors},
          {"read_errors", s.read_errors},
          {"backlog_chunks", s.backlog_chunks},
          {"backlog_regions", s.backlog_regions},
          {"chunks_dropped", s.chunks_dropped},
          {"cached_chunks", s.cached_chunks},
          {"checkpoints", s.checkpoints},
          {"last_checkpoint_scan", s.last_checkpoint_scan},
          {"last_checkpoint_ms", s.last_checkpoint_ms},
          {"last_checkpoint_age_s", s.last_checkpoint_age_s},
          {"chunks_written", s.chunks_written},
          {"regions_written", s.regions_written},
          {"regions_loaded", s.regions_loaded},
          {"regions_partly_back", s.regions_partly_back},
          {"late_region_loads", s.late_region_loads},
          {"prior_cells", s.prior_cells},
          {"prior_misses", s.prior_misses},
          {"chunks_read", s.chunks_read},
          {"refreshes", s.refreshes},
          {"chunks", s.extent.chunks},
          {"regions", s.extent.regions},
          {"bytes", s.extent.bytes}};
}

// What the process holds (process_memory.hpp): the resident set, the malloc heap (jemalloc's
// statistics) and SQLite's own heap, beside the octree's model and the grid's size reported above.
json memoryStatus() {
  const ProcessMemory m = readProcessMemory();
  const store::SqliteMemory q = store::sqliteMemory();
  return {{"resident_bytes", m.resident_bytes},
          {"highest_resident_bytes", m.highest_resident_bytes},
          {"allocator", m.allocator},
          {"heap_in_use_bytes", m.heap_in_use_bytes},
          {"heap_active_bytes", m.heap_active_bytes},
          {"heap_resident_bytes", m.heap_resident_bytes},
          {"heap_system_bytes", m.heap_system_bytes},
          {"heap_free_bytes", m.heap_free_bytes},
          {"heap_dirty_bytes", m.heap_dirty_bytes},
          {"heap_retained_bytes", m.heap_retained_bytes},
          {"heap_metadata_bytes", m.heap_metadata_bytes},
          {"heap_arenas", m.heap_arenas},
          {"sqlite_bytes", q.used_bytes},
          {"sqlite_highest_bytes", q.highest_bytes}};
}

void getStatus(Context& ctx, const httplib::Request&, httplib::Response& res) {
  const IngestStats s = ctx.service.stats();
  const TerrainMapper& mapper = ctx.service.mapper();
  const OctreeStats o = mapper.octree().stats();
  const auto view = mapper.terrain();
  json timing = {{"segmentation_median", s.segmentation_median_ms}, {"request", s.request_ms_last}};
  forEachStage(SegmentationTiming{}, [&](const char* stage, double) { timing[stage] = nullptr; });
  json last = nullptr;
  if (s.last) {
    const SegmentationTiming& t = s.last->timing;
    forEachStage(t, [&](const char* stage, double ms) { timing[stage] = ms; });
    timing["mapper"] = s.last->total_ms;
    last = {{"scan", s.last->scan},
            {"points", s.last->counts.points},
            {"ground", s.last->counts.ground},
            {"obstacle", s.last->counts.obstacle},
            {"outlier", s.last->counts.outlier},
            {"unclassified", s.last->counts.unclassified}};
  }
  json vehicle = nullptr;
  if (const auto v = mapper.vehicle()) vehicle = {{"x", v->x()}, {"y", v->y()}, {"z", v->z()}};
  const TeleportStats tp = mapper.teleports();
  json teleports = {{"count", tp.count}, {"last", nullptr}};
  if (tp.count > 0) {
    auto xyz = [](const Eigen::Vector3d& p) { return json::array({p.x(), p.y(), p.z()}); };
    teleports["last"] = {{"scan", tp.last_scan},
                         {"jump_m", tp.last_jump_m},
                         {"from", xyz(tp.last_from)},
                         {"to", xyz(tp.last_to)}};
  }
  const GridSnapshot& g = view->grid;
  json vehicles = json::array();
  for (const auto& v : ctx.service.vehicles()) {
    const TerrainMapper& m = v->mapper();
    json position = nullptr;
    if (const auto p = m.vehicle()) position = {{"x", p->x()}, {"y", p->y()}, {"z", p->z()}};
    const auto w = m.terrain();
    vehicles.push_back({{"id", v->id()},
                        {"position", position},
                        {"scans", v->scans.load()},
                        {"points", v->points.load()},
                        {"queued_scans", v->queued.load()},
                        {"refused_scans", v->refused.load()},
                        {"last_seen_s", v->idleSeconds()},
                        {"poses", v->poseCount()},
                        {"teleports", m.teleports().count},
                        {"grid_position", {w->grid.position.x(), w->grid.position.y()}},
                        {"grid_initialized", w->grid.initialized},
                        {"memory_bytes", m.segmenterMemoryBytes()}});
  }
  const MapService::FleetCounts fc = ctx.service.fleetCounts();
  json fleet = {{"vehicles", vehicles.size()},
                {"max_vehicles", ctx.service.config().fleet.max_vehicles},
                {"idle_timeout_s", ctx.service.config().fleet.vehicle_idle_timeout_s},
                {"refused", fc.refused},
                {"freed", fc.freed},
                {"vehicle_queue_scans", ctx.service.config().fleet.vehicle_queue_scans},
                {"over_share", fc.over_share}};
  sendJson(res, {{"scans_processed", s.scans_processed},
                 {"points_processed", s.points_processed},
                 {"scans_rejected", s.scans_rejected},
                 {"scans_per_second", s.scans_per_second},
                 {"timing_ms", timing},
                 {"last_scan", last},
                 {"ingest_queue_depth", s.queue_depth},
                 {"ingest_queue_capacity", s.queue_capacity},
                 {"octree_queue_depth", o.queue_depth},
                 {"octree_lag_scans", o.lag_scans},
                 {"octree",
                  {{"enabled", mapper.config().octree.enabled},
                   {"nodes", o.nodes},
                   {"leaves", o.leaves},
                   {"memory_bytes", o.memory_bytes},
                   {"resolution_m", o.resolution_m},
                   {"scans_submitted", o.scans_submitted},
                   {"scans_inserted", o.scans_inserted},
                   {"scans_dropped", o.scans_dropped},
                   {"updates", o.updates},
                   {"reach_recasts", o.reach_recasts},
                   {"insert_ms_last", o.insert_ms_last},
                   {"raycast_ms_last", o.raycast_ms_last},
                   {"apply_ms_last", o.apply_ms_last},
                   {"rays_last", o.rays_last},
                   {"free_voxels_last", o.free_voxels_last},
                   {"occupied_voxels_last", o.occupied_voxels_last},
                   {"points_unstored", o.points_unstored},
                   {"points_unstored_last", o.points_unstored_last},
                   {"window_deleted_leaves", o.window_deleted_leaves},
                   {"window_deleted_leaves_last", o.window_deleted_leaves_last},
                   {"window_trims", o.window_trims},
                   {"anchor", {o.anchor_x, o.anchor_y}},
                   {"reanchors", o.reanchors},
                   {"reanchor_ms_last", o.reanchor_ms_last},
                   {"reanchor_dropped_leaves", o.reanchor_dropped_leaves},
                   {"lock_hold_max_ms", o.lock_hold_max_ms},
                   {"lock_holds_over_50ms", o.lock_holds_over_50ms},
                   {"downloads",
                    {{"written", ctx.octree_tags->written()},
                     {"not_modified_unwritten", ctx.octree_tags->remembered()},
                     {"remembered", ctx.service.obstacleMapVersion().has_value()}}}}},
                 {"grid",
                  {{"position", {g.position.x(), g.position.y()}},
                   {"cells", g.cells},
                   {"resolution_m", g.resolution},
                   {"initialized", g.initialized},
                   {"scans", g.scan_count},
                   {"memory_bytes", mapper.segmenterMemoryBytes()}}},
                 {"vehicle", vehicle},
                 {"teleports", teleports},
                 {"store", storeStatus(ctx)},
                 {"poses", ctx.service.poseCount()},
                 {"vehicles", vehicles},
                 {"fleet", fleet},
                 {"memory", memoryStatus()},
                 {"uptime_s", s.uptime_s}});
}

void getMetrics(Context& ctx, const httplib::Request&, httplib::Response& res) {
  const IngestStats s = ctx.service.stats();
  const OctreeStats o = ctx.service.mapper().octree().stats();
  std::ostringstream m;
  auto metric = [&](const char* name, const char* type, const char* help, double value) {
    m << "# HELP " << name << " " << help << "\n# TYPE " << name << " " << type << "\n"
      << name << " " << value << "\n";
  };
  metric("terragrid_scans_total", "counter", "Scans processed.", double(s.scans_processed));
  metric("terragrid_points_total", "counter", "Points processed.", double(s.points_processed));
  metric("terragrid_scans_rejected_total", "counter", "POST /scans answered with an error.",
         double(s.scans_rejected));
  metric("terragrid_ingest_queue_depth", "gauge", "Scans waiting for segmentation.",
         double(s.queue_depth));
  metric("terragrid_octree_queue_depth", "gauge", "Scans waiting for octree insertion.",
         double(o.queue_depth));
  metric("terragrid_octree_lag_scans", "gauge", "Scans segmented but not yet in the octree.",
         double(o.lag_scans));
  metric("terragrid_octree_nodes", "gauge", "Octree nodes.", double(o.nodes));
  metric("terragrid_octree_leaves", "gauge", "Octree leaves.", double(o.leaves));
  metric("terragrid_octree_memory_bytes", "gauge", "Octree memory estimate.",
         double(o.memory_bytes));
  metric("terragrid_octree_scans_inserted_total", "counter", "Scans inserted into the octree.",
         double(o.scans_inserted));
  metric("terragrid_octree_scans_dropped_total", "counter",
         "Scans thinned out of an overfull octree queue.", double(o.scans_dropped));
  metric("terragrid_octree_points_unstored_total", "counter",
         "Labelled points outside the octree's key range (not stored).", double(o.points_unstored));
  metric("terragrid_octree_window_deleted_leaves_total", "counter",
         "Octree leaves deleted by the rolling window (octree.keep_radius_m).",
         double(o.window_deleted_leaves));
  metric("terragrid_octree_downloads_written_total", "counter",
         "Obstacle map downloads (.bt, .ot) written (answered 200, or 304 once written).",
         double(ctx.octree_tags->written()));
  metric("terragrid_octree_downloads_not_modified_unwritten_total", "counter",
         "Obstacle map downloads answered 304 from the tag remembered, without writing the file.",
         double(ctx.octree_tags->remembered()));
  metric("terragrid_octree_reanchors_total", "counter",
         "Moves of the live octree's origin to follow the vehicles.", double(o.reanchors));
  metric("terragrid_octree_reanchor_dropped_leaves_total", "counter",
         "Octree leaves a move of its origin could not keep (no store took them).",
         double(o.reanchor_dropped_leaves));
  metric("terragrid_octree_lock_hold_max_seconds", "gauge",
         "Longest single hold of the octree's exclusive lock since start (readers wait for it).",
         o.lock_hold_max_ms / 1e3);
  metric("terragrid_octree_lock_holds_over_50ms_total", "counter",
         "Holds of the octree's exclusive lock longer than 50 ms.", double(o.lock_holds_over_50ms));
  metric("terragrid_teleports_total", "counter",
         "Scans whose sensor jumped at least one grid side (grid re-seated).",
         double(ctx.service.mapper().teleports().count));
  metric("terragrid_octree_insert_seconds_last", "gauge",
         "Octree insertion wall time per scan, last update.", o.insert_ms_last / 1e3);
  metric("terragrid_uptime_seconds", "gauge", "Seconds since start.", s.uptime_s);
  {
    const ProcessMemory pm = readProcessMemory();
    metric("terragrid_process_resident_bytes", "gauge", "Resident set (VmRSS).",
           double(pm.resident_bytes));
    metric("terragrid_heap_in_use_bytes", "gauge", "malloc heap handed out (all arenas).",
           double(pm.heap_in_use_bytes));
    metric("terragrid_heap_active_bytes", "gauge", "malloc heap pages holding live blocks.",
           double(pm.heap_active_bytes));
    metric("terragrid_heap_free_bytes", "gauge",
           "malloc heap held from the kernel but not handed out (all arenas).",
           double(pm.heap_free_bytes));
    metric("terragrid_heap_dirty_bytes", "gauge",
           "Freed malloc pages kept resident until their decay time.", double(pm.heap_dirty_bytes));
    metric("terragrid_heap_resident_bytes", "gauge",
           "Resident pages of the malloc heap (in use plus free kept in RSS).",
           double(pm.heap_resident_bytes));
    metric("terragrid_heap_arenas", "gauge", "malloc arenas.", double(pm.heap_arenas));
    metric("terragrid_sqlite_memory_bytes", "gauge", "SQLite's heap (page caches, statements).",
           double(store::sqliteMemory().used_bytes));
  }
  if (store::MapKeeper* keeper = ctx.service.keeper()) {
    const store::KeeperStatus k = keeper->status();
    metric("terragrid_store_errors_total", "counter", "Failed store reads and writes.",
           double(k.write_errors + k.read_errors));
    metric("terragrid_store_up", "gauge",
           "1 when the last store operation succeeded, 0 while it fails (a database away).",
           k.last_error.empty() ? 1.0 : 0.0);
    metric("terragrid_store_chunks_written_total", "counter",
           "Terrain chunk writes committed by this server.", double(k.chunks_written));
    metric("terragrid_store_backlog_chunks", "gauge", "Terrain chunks waiting to be written.",
           double(k.backlog_chunks));
    metric("terragrid_store_backlog_regions", "gauge", "Obstacle regions waiting to be written.",
           double(k.backlog_regions));
    metric("terragrid_store_chunks_dropped_total", "counter",
           "Dirty chunks dropped past store.max_backlog_chunks.", double(k.chunks_dropped));
    metric("terragrid_store_checkpoints_total", "counter", "Committed checkpoints.",
           double(k.checkpoints));
    metric("terragrid_store_checkpoint_seconds_last", "gauge", "Wall time of the last checkpoint.",
           k.last_checkpoint_ms / 1e3);
    metric("terragrid_store_prior_cells_total", "counter",
           "Cells that entered the window with their stored values.", double(k.prior_cells));
    metric("terragrid_store_prior_misses_total", "counter",
           "Cells that entered before their stored chunk was read.", double(k.prior_misses));
    metric("terragrid_store_chunks_read_total", "counter",
           "Stored chunk rows read into a vehicle's cache.", double(k.chunks_read));
    metric("terragrid_store_chunks", "gauge", "Terrain chunks in the store.",
           double(k.extent.chunks));
    metric("terragrid_store_regions", "gauge", "Obstacle regions in the store.",
           double(k.extent.regions));
    metric("terragrid_store_bytes", "gauge", "Store size on disk.", double(k.extent.bytes));
  }
  {
    const MapService::FleetCounts fc = ctx.service.fleetCounts();
    const auto all = ctx.service.vehicles();
    metric("terragrid_vehicles", "gauge", "Vehicles on the server (the default one included).",
           double(all.size()));
    metric("terragrid_vehicles_refused_total", "counter",
           "Scans and poses refused for a new vehicle past fleet.max_vehicles.",
           double(fc.refused));
    metric("terragrid_vehicles_freed_total", "counter",
           "Vehicles freed after fleet.vehicle_idle_timeout_s.", double(fc.freed));
    metric("terragrid_vehicle_over_share_total", "counter",
           "Scans refused (429) to a vehicle holding fleet.vehicle_queue_scans, all vehicles.",
           double(fc.over_share));
    auto perVehicle = [&](const char* name, const char* type, const char* help, auto value) {
      m << "# HELP " << name << " " << help << "\n# TYPE " << name << " " << type << "\n";
      for (const auto& v : all)
        m << name << "{vehicle=\"" << v->id() << "\"} " << double(value(*v)) << "\n";
    };
    perVehicle("terragrid_vehicle_scans_total", "counter", "Scans processed, per vehicle.",
               [](const Vehicle& v) { return v.scans.load(); });
    perVehicle("terragrid_vehicle_queued_scans", "gauge",
               "Scans of the vehicle queued or being segmented (its share of the ingest queue).",
               [](const Vehicle& v) { return v.queued.load(); });
    perVehicle("terragrid_vehicle_scans_refused_total", "counter",
               "Scans refused (429) because the vehicle held its share of the ingest queue.",
               [](const Vehicle& v) { return v.refused.load(); });
    perVehicle("terragrid_vehicle_idle_seconds", "gauge",
               "Seconds since the vehicle's last scan or pose.",
               [](const Vehicle& v) { return v.idleSeconds(); });
    perVehicle("terragrid_vehicle_grid_memory_bytes", "gauge",
               "Memory of the vehicle's grid and segmenter.",
               [](const Vehicle& v) { return v.mapper().segmenterMemoryBytes(); });
  }
  m << s.histograms;
  res.set_content(m.str(), "text/plain; version=0.0.4");
  noStore(res);
}

void getHealth(Context&, const httplib::Request&, httplib::Response& res) {
  sendJson(res, {{"status", "ok"}});
}

// ---- the table ---------------------------------------------------------------------------------

struct Route {
  const char* method;
  const char* pattern;
  void (*handler)(Context&, const httplib::Request&, httplib::Response&);
  // Routes that take big bodies read them themselves (readBody), not into req.body.
  void (*body_handler)(Context&, const httplib::Request&, std::span<const std::uint8_t>,
                       httplib::Response&) = nullptr;
};

const Route kRoutes[] = {
    {"POST", "/api/v1/scans", nullptr, postScans},
    {"POST", "/api/v1/poses", postPoses},
    {"GET", "/api/v1/terrain/tiles.json", getTileJson},
    {"GET", R"(/api/v1/terrain/tiles/(\d+)/(-?\d+)/(-?\d+)\.png)", getTile},
    {"GET", "/api/v1/terrain/heightmap.png", getHeightmap},
    {"GET", "/api/v1/terrain/heightmap.pgw", getHeightmapWorldFile},
    {"GET", "/api/v1/terrain/height", getHeight},
    {"GET", "/api/v1/terrain/dem.tif", getDem},
    {"GET", "/api/v1/terrain/mercator/tiles.json", getMercatorTileJson},
    {"GET", R"(/api/v1/terrain/mercator/(\d+)/(-?\d+)/(-?\d+)\.png)", getMercatorTile},
    {"GET", "/api/v1/map/occupancy.pgm", getOccupancyPgm},
    {"GET", "/api/v1/map/occupancy.yaml", getOccupancyYaml},
    {"GET", "/api/v1/octree.bt",
     [](Context& c, const httplib::Request& q, httplib::Response& r) {
       getOctree(c, false, q, r);
     }},
    {"GET", "/api/v1/octree.ot",
     [](Context& c, const httplib::Request& q, httplib::Response& r) { getOctree(c, true, q, r); }},
    {"GET", "/api/v1/octree/voxels.bin", getVoxels},
    {"POST", "/api/v1/octree/clear", postOctreeClear},
    {"POST", "/api/v1/map/reset", postMapReset},
    {"POST", "/api/v1/map/checkpoint", postMapCheckpoint},
    {"GET", "/api/v1/scans/last.bin", getLastScan},
    {"GET", "/api/v1/path", getPath},
    {"GET", "/api/v1/status", getStatus},
    {"GET", "/api/v1/metrics", getMetrics},
    {"GET", "/api/v1/healthz", getHealth},
    {"GET", "/metrics", getMetrics},
    {"GET", "/healthz", getHealth},
};

// Reads a request body into the HTTP thread's ScanBody (scan_body.hpp: a raw xyzi scan lands in
// the points the segmenter reads; a fresh, growing buffer per request costs copies and page
// faults, ≈ 1 ms per 2 MB scan here). Sized from Content-Length up front; a body over the limit
// is 413, one cut short 400.
std::span<const std::uint8_t> readBody(const httplib::Request& req, httplib::Response& res,
                                       const httplib::ContentReader& reader,
                                       std::size_t max_bytes) {
  ScanBody& body = ScanBody::local();
  const std::string length = req.get_header_value("Content-Length");
  const unsigned long long declared = std::strtoull(length.c_str(), nullptr, 10);
  body.begin(declared > 0 && declared <= max_bytes ? static_cast<std::size_t>(declared) : 0);
  if (req.is_multipart_form_data()) {
    // httplib reads such a body only with part handlers; drained (bounded by the body limit)
    // so that the connection stays in step, then refused.
    reader([](const httplib::MultipartFormData&) { return true; },
           [](const char*, std::size_t) { return true; });
    throw HttpError(415, "unsupported_media_type",
                    "a scan body is the points themselves (application/octet-stream), not "
                    "multipart/form-data");
  }
  bool complete = true;
  if (declared > 0 && declared <= max_bytes && !req.has_header("Transfer-Encoding") &&
      !req.has_header("Content-Encoding")) {
    // Straight from the connection into the points (readRequestBody).
    for (std::size_t left = static_cast<std::size_t>(declared); left > 0 && complete;) {
      const long long n = readRequestBody(body.room(left), left);
      complete = n > 0;
      if (complete) {
        body.added(static_cast<std::size_t>(n));
        left -= static_cast<std::size_t>(n);
      }
    }
  } else {
    complete = reader([&](const char* data, std::size_t n) {
      body.append(data, n);
      return true;
    });
  }
  if (!complete) {
    if (res.status == 413)
      throw HttpError(413, "payload_too_large",
                      "body over the limit of " + std::to_string(max_bytes) + " bytes");
    if (requestTimedOut())
      throw HttpError(408, "request_timeout",
                      "the body did not arrive within server.request_timeout_s");
    throw HttpError(400, "bad_body", "the body ended before its Content-Length");
  }
  if (body.bytes().empty())
    throw HttpError(400, "empty_body", "the request has no body: send the scan as the body");
  return body.bytes();
}

const char* codeForStatus(int status) {
  switch (status) {
    case 400:
      return "bad_request";
    case 401:
      return "unauthorized";
    case 403:
      return "forbidden";
    case 404:
      return "not_found";
    case 405:
      return "method_not_allowed";
    case 408:
      return "request_timeout";
    case 413:
      return "payload_too_large";
    case 415:
      return "unsupported_media_type";
    case 503:
      return "unavailable";
    default:
      return "error";
  }
}

}  // namespace

void registerRoutes(httplib::Server& server, MapService& service, const RouteOptions& options) {
  const Config& config = service.config();
  auto ctx = std::make_shared<Context>(Context{service, options,
                                               TileRenderer(config.tiles, config.grid.resolution_m),
                                               nullptr, NavMaps(service)});
  if (options.geo_anchor)
    ctx->mercator = std::make_unique<MercatorTiles>(*options.geo_anchor, ctx->renderer,
                                                    config.grid.resolution_m);
  for (const Route& route : kRoutes) {
    const bool post = std::strcmp(route.method, "POST") == 0;
    const bool is_scan = post && std::strcmp(route.pattern, "/api/v1/scans") == 0;
    // HttpError → the JSON error answer; rejected scans counted.
    auto guarded = [ctx, is_scan](httplib::Response& res, auto&& run) {
      try {
        run();
      } catch (const HttpError& e) {
        if (is_scan) ctx->service.countRejected();
        sendError(res, e.status, e.code, e.what());
      } catch (const FleetFull& e) {
        if (is_scan) ctx->service.countRejected();
        res.set_header("Retry-After", "10");
        sendError(res, 503, "too_many_vehicles", e.what());
      } catch (const nlohmann::json::exception& e) {
        // Only client JSON is parsed or read here (answers are dumped without throwing).
        if (is_scan) ctx->service.countRejected();
        sendError(res, 400, "bad_json", e.what());
      } catch (const store::StoreError& e) {
        // A read the live window could not answer and the store failed (a database away):
        // the client may retry; nothing changed.
        res.set_header("Retry-After", "1");
        sendError(res, 503, "store_unavailable", e.what());
      } catch (const std::bad_alloc&) {
        if (is_scan) ctx->service.countRejected();
        res.set_header("Retry-After", "1");
        sendError(res, 503, "unavailable", "out of memory; retry later");
      } catch (const std::exception& e) {
        if (is_scan) ctx->service.countRejected();
        sendError(res, 500, "internal", e.what());
      } catch (...) {
        if (is_scan) ctx->service.countRejected();
        sendError(res, 500, "internal", "unexpected error");
      }
    };
    Handler handler = [ctx, route, guarded](const httplib::Request& req, httplib::Response& res) {
      guarded(res, [&] { route.handler(*ctx, req, res); });
    };
    if (route.body_handler) {
      const auto limit = static_cast<std::size_t>(config.server.max_body_bytes);
      auto with_body = [ctx, route, guarded, limit](const httplib::Request& req,
                                                    httplib::Response& res,
                                                    const httplib::ContentReader& reader) {
        guarded(res, [&] {
          // Body first, whatever the answer: keeps a kept-alive connection in step.
          const auto began = Clock::now();
          const auto body = readBody(req, res, reader, limit);
          markScanBodyRead(began);
          route.body_handler(*ctx, req, body, res);
        });
      };
      server.Post(route.pattern, httplib::Server::HandlerWithContentReader(with_body));
    } else if (post) {
      server.Post(route.pattern, handler);
    } else {
      server.Get(route.pattern, handler);
    }
  }
  // Errors httplib answers itself (unknown route, body over the limit, malformed request).
  // httplib calls it outside its exception guard: it must not throw (the path may hold any
  // bytes; sendError replaces invalid UTF-8).
  server.set_error_handler([ctx](const httplib::Request& req, httplib::Response& res) {
    try {
      if (!res.body.empty()) return;
      if (req.path == "/api/v1/scans" && req.method == "POST") ctx->service.countRejected();
      std::string message = "HTTP " + std::to_string(res.status);
      if (res.status == 404) message = "no route " + req.method + " " + req.path;
      if (res.status == 413)
        message = "body over the limit of " +
                  std::to_string(ctx->service.config().server.max_body_bytes) + " bytes";
      sendError(res, res.status, codeForStatus(res.status), message);
    } catch (...) {
      res.set_content(R"({"error":{"code":"internal","message":"unexpected error"}})",
                      "application/json");
    }
  });
  server.set_exception_handler(
      [](const httplib::Request&, httplib::Response& res, std::exception_ptr ep) {
        std::string what = "unexpected error";
        try {
          if (ep) std::rethrow_exception(ep);
        } catch (const std::exception& e) {
          what = e.what();
        } catch (...) {
        }
        try {
          sendError(res, 500, "internal", what);
        } catch (...) {
          res.status = 500;
        }
      });
  // Host, method, origin and token checks before any route (and before any body is read);
  // CORS headers on every answer; the viewer's static files.
  std::vector<RouteMethod> methods;
  for (const Route& route : kRoutes) methods.push_back({route.method, route.pattern});
  PolicyOptions policy_options{options.api_token, options.cors_allowed_origins,
                               options.allowed_hosts, options.loopback_bind, options.web_dir};
  auto policy = std::make_shared<RequestPolicy>(std::move(policy_options), methods);
  server.set_pre_routing_handler(
      [policy, ctx](const httplib::Request& req, httplib::Response& res) {
        markRequestStart();
        if (!policy->screen(req, res)) return httplib::Server::HandlerResponse::Unhandled;
        if (req.path == "/api/v1/scans" && req.method == "POST") ctx->service.countRejected();
        return httplib::Server::HandlerResponse::Handled;
      });
  server.set_post_routing_handler([policy](const httplib::Request& req, httplib::Response& res) {
    policy->decorate(req, res);
  });
  // One access line per answered request on stderr (server_log.hpp).
  // After httplib wrote the answer: the scan answer's write time (scan_request_timing.hpp).
  server.set_logger([ctx](const httplib::Request& req, const httplib::Response& res) {
    if (req.method == "POST" && req.path == "/api/v1/scans")
      if (const double write_ms = takeScanWriteMs(); write_ms >= 0.0)
        ctx->service.observeAnswerWrite(write_ms);
    logRequest(req, res);
  });
}

}  // namespace terragrid::server
