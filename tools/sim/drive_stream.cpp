#include "drive_stream.hpp"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <numeric>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <stdexcept>
#include <thread>

#include "raw_http_client.hpp"
#include "terragrid/label.hpp"
#include "terragrid/segmentation_metrics.hpp"
#include "terragrid/sim/ray_caster.hpp"

namespace terragrid::sim {

namespace {

using Clock = std::chrono::steady_clock;
using nlohmann::json;

// A server answered something we cannot go on from (exit code 1).
struct ServerError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

double msSince(Clock::time_point t) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
}

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const double at = q * static_cast<double>(v.size() - 1);
  const std::size_t i = static_cast<std::size_t>(at);
  const double f = at - static_cast<double>(i);
  return i + 1 < v.size() ? v[i] + f * (v[i + 1] - v[i]) : v[i];
}

json latencyJson(const std::vector<double>& ms) {
  if (ms.empty()) return nullptr;
  return {{"count", ms.size()},
          {"median", percentile(ms, 0.5)},
          {"p95", percentile(ms, 0.95)},
          {"p99", percentile(ms, 0.99)},
          {"max", *std::max_element(ms.begin(), ms.end())}};
}

// FNV-1a, 64 bit, continued over several buffers.
struct Fnv64 {
  std::uint64_t h = 1469598103934665603ull;
  void add(const std::string& bytes) {
    for (unsigned char c : bytes) h = (h ^ c) * 1099511628211ull;
  }
  std::string hex() const {
    char buf[17];
    std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(h));
    return buf;
  }
};

// The same counts as SegmentationMetrics (ALGORITHM 5), for one scan.
ConfusionCounts score(const std::string& labels, const std::vector<std::uint16_t>& classes) {
  ConfusionCounts c;
  for (std::size_t i = 0; i < classes.size(); ++i) {
    const auto code = static_cast<std::uint8_t>(labels[i]);
    if (code == static_cast<std::uint8_t>(Label::kUnclassified)) continue;
    const bool ground = isGroundLabel(code);
    switch (groundTruthKind(classes[i])) {
      case GroundTruthKind::kGround:
        (ground ? c.tp : c.fn) += 1;
        break;
      case GroundTruthKind::kNonGround:
        (ground ? c.fp : c.tn) += 1;
        break;
      case GroundTruthKind::kExcluded:
        break;
    }
  }
  return c;
}

void addCounts(ConfusionCounts& a, const ConfusionCounts& b) {
  a.tp += b.tp, a.fp += b.fp, a.fn += b.fn, a.tn += b.tn;
}

std::string number(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

// The live window of one snapshot, as /status shows it.
struct Window {
  std::uint64_t scans = 0;
  int cells = 0;
  double resolution = 0.0;
  double x = 0.0, y = 0.0;
  bool initialized = false;
  // GridSnapshot::cellOf, the same arithmetic.
  bool inside(double px, double py) const {
    if (!initialized) return false;
    const double length = cells * resolution;
    const double half = 0.5 * length;
    const double u = x + half - px, v = y + half - py;
    if (!(u >= 0.0 && v >= 0.0 && u < length && v < length)) return false;
    return static_cast<int>(u / resolution) < cells && static_cast<int>(v / resolution) < cells;
  }
};

// What /terrain/height said about one point.
struct HeightAnswer {
  bool ok = false;  // 200
  double height = 0.0, confidence = 0.0;
  bool known = false;
  std::uint64_t scans = 0;
  bool operator==(const HeightAnswer& o) const {
    return ok == o.ok && height == o.height && confidence == o.confidence && known == o.known;
  }
};

constexpr int kProbePoints = 3;
// The last metres of a circuit's first lap are not new ground: the first scans saw them (range
// 120 m) and the first window held them (half diagonal 85 m).
constexpr double kSeenFromTheStart = 250.0;

struct Probe {
  std::size_t scan = 0;   // taken at this scan of the first lap
  double distance = 0.0;  // drive distance there
  std::array<Eigen::Vector2d, kProbePoints> points;
};

// One server's view of one probe.
struct ProbeState {
  std::array<bool, kProbePoints> seen_inside{}, left{};
  std::array<HeightAnswer, kProbePoints> live;  // the last answer while inside
  bool captured() const {
    return std::all_of(left.begin(), left.end(), [](bool b) { return b; });
  }
  int checks = 0;
  std::vector<double> height_ms, tile_ms;
  int height_answered = 0, height_equal = 0, tile_answered = 0, tile_equal = 0;
};

struct Target {
  std::string url;
  std::unique_ptr<bench::RawHttpClient> client;
  std::uint64_t scans_before = 0;  // the grid's scan count before the drive
  std::uint64_t posted = 0;
  std::vector<double> latency_ms, segmentation_ms, f1;
  std::vector<std::string> scan_hash;
  std::vector<int> busy_retries;
  ConfusionCounts pooled, first_lap, first_lap_warm, later_laps, reentry;
  std::vector<double> reentry_f1;
  Fnv64 digest_first_lap, digest_new_ground, digest_all;
  std::size_t equal_first_lap = 0, equal_new_ground = 0, equal_later = 0;  // equal to target 0's
  std::vector<ProbeState> probes;
  int stale_snapshots = 0;  // probe captures that could not wait for the newest snapshot
  int native_zoom = 20;
};

void parseUrl(const std::string& url, std::string& host, int& port) {
  const std::string prefix = "http://";
  if (url.rfind(prefix, 0) != 0) throw std::invalid_argument(url + ": only http:// URLs");
  std::string rest = url.substr(prefix.size());
  while (!rest.empty() && rest.back() == '/') rest.pop_back();
  const std::size_t colon = rest.rfind(':');
  if (colon == std::string::npos || colon == 0 || rest.find('/') != std::string::npos)
    throw std::invalid_argument(url + ": expected http://HOST:PORT");
  host = rest.substr(0, colon);
  char* end = nullptr;
  const long p = std::strtol(rest.c_str() + colon + 1, &end, 10);
  if (*end != '\0' || p < 1 || p > 65535) throw std::invalid_argument(url + ": bad port");
  port = static_cast<int>(p);
  if (host.size() > 2 && host.front() == '[' && host.back() == ']')
    host = host.substr(1, host.size() - 2);
}

json getJson(Target& t, const std::string& target) {
  const bench::RawResponse r = t.client->get(target);
  if (r.status != 200)
    throw ServerError(t.url + target + ": HTTP " + std::to_string(r.status) + " " + r.body);
  try {
    return json::parse(r.body);
  } catch (const json::exception& e) {
    throw ServerError(t.url + target + ": not JSON: " + e.what());
  }
}

Window windowOf(const json& status) {
  Window w;
  const json& g = status.at("grid");
  w.scans = g.at("scans").get<std::uint64_t>();
  w.cells = g.at("cells").get<int>();
  w.resolution = g.at("resolution_m").get<double>();
  w.x = g.at("position").at(0).get<double>();
  w.y = g.at("position").at(1).get<double>();
  w.initialized = g.at("initialized").get<bool>();
  return w;
}

HeightAnswer getHeight(Target& t, const Eigen::Vector2d& p, double* ms = nullptr) {
  const auto t0 = Clock::now();
  const bench::RawResponse r =
      t.client->get("/api/v1/terrain/height?x=" + number(p.x()) + "&y=" + number(p.y()));
  if (ms) *ms = msSince(t0);
  HeightAnswer a;
  if (r.status == 404) return a;  // outside everything the server holds
  if (r.status != 200)
    throw ServerError(t.url + " /terrain/height: HTTP " + std::to_string(r.status) + " " + r.body);
  const json j = json::parse(r.body);
  a.ok = true;
  a.height = j.at("height").get<double>();
  a.confidence = j.at("confidence").get<double>();
  a.known = j.at("known").get<bool>();
  a.scans = j.value("scans", std::uint64_t{0});
  return a;
}

// Waits (bounded) until the server's published terrain has seen every scan posted to it.
bool waitForSnapshot(Target& t, Window& w) {
  for (int attempt = 0; attempt < 200; ++attempt) {
    w = windowOf(getJson(t, "/api/v1/status"));
    if (w.scans >= t.scans_before + t.posted) return true;
    std::this_thread::sleep_for(std::chrono::microseconds(500));
  }
  return false;
}

// While a probe is in the live window: remember what the window holds at each point.
void captureProbe(Target& t, const Probe& probe, ProbeState& st) {
  Window w;
  if (!waitForSnapshot(t, w)) ++t.stale_snapshots;
  for (int k = 0; k < kProbePoints; ++k) {
    if (st.left[k]) continue;
    if (!w.inside(probe.points[k].x(), probe.points[k].y())) {
      if (st.seen_inside[k]) st.left[k] = true;  // it left the window: the last answer stands
      continue;
    }
    const HeightAnswer a = getHeight(t, probe.points[k]);
    if (!a.ok || a.scans != w.scans) continue;  // a newer snapshot in between: next scan
    st.seen_inside[k] = true;
    st.live[k] = a;
  }
}

// The tile over p at zoom z, and the pixel of p in it (TileRenderer's geometry).
struct TileRef {
  long x = 0, y = 0;
  int i = 0, j = 0;
};
TileRef tileOf(const Eigen::Vector2d& p, double pixel) {
  const double span = 256.0 * pixel;
  TileRef r;
  r.x = static_cast<long>(std::floor(p.x() / span));
  r.y = static_cast<long>(std::floor(-p.y() / span));
  r.i = std::clamp(static_cast<int>(std::floor((p.x() - r.x * span) / pixel)), 0, 255);
  r.j = std::clamp(static_cast<int>(std::floor((-p.y() - r.y * span) / pixel)), 0, 255);
  return r;
}

// probe_behind_m later: the same points again, timed, against what the live grid held.
void checkProbe(Target& t, const Probe& probe, ProbeState& st, double pixel, int zoom) {
  ++st.checks;
  for (int k = 0; k < kProbePoints; ++k) {
    double ms = 0.0;
    const HeightAnswer a = getHeight(t, probe.points[k], &ms);
    st.height_ms.push_back(ms);
    if (!a.ok) continue;
    ++st.height_answered;
    if (st.seen_inside[k] && a == st.live[k]) ++st.height_equal;
  }
  // The tile over the first point (terrarium: R·256 + G + B/256 − 32768).
  const TileRef ref = tileOf(probe.points[0], pixel);
  const auto t0 = Clock::now();
  const bench::RawResponse r =
      t.client->get("/api/v1/terrain/tiles/" + std::to_string(zoom) + "/" + std::to_string(ref.x) +
                    "/" + std::to_string(ref.y) + ".png?layer=height&encoding=terrarium");
  st.tile_ms.push_back(msSince(t0));
  if (r.status != 200) return;
  const cv::Mat png(1, static_cast<int>(r.body.size()), CV_8UC1, const_cast<char*>(r.body.data()));
  const cv::Mat img = cv::imdecode(png, cv::IMREAD_UNCHANGED);
  if (img.empty() || img.type() != CV_8UC4 || img.rows != 256 || img.cols != 256) return;
  ++st.tile_answered;
  const cv::Vec4b bgra = img.at<cv::Vec4b>(ref.j, ref.i);
  const HeightAnswer& live = st.live[0];
  if (!st.seen_inside[0]) return;
  const bool known = bgra[3] != 0;
  if (known != live.known) return;
  if (known) {
    const std::uint32_t rgb =
        (std::uint32_t{bgra[2]} << 16) | (std::uint32_t{bgra[1]} << 8) | std::uint32_t{bgra[0]};
    const double v =
        std::clamp(static_cast<double>(static_cast<float>(live.height)) + 32768.0, 0.0, 65535.996);
    if (rgb != static_cast<std::uint32_t>(std::min(std::round(v * 256.0), 16777215.0))) return;
  }
  ++st.tile_equal;
}

std::string poseText(const Pose& pose) {
  std::string out;
  const Eigen::Matrix4d& m = pose.matrix();
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) {
      if (!out.empty()) out.push_back(',');
      out.append(number(m(r, c)));
    }
  return out;
}

// POST one scan; retries a full queue (503) a bounded number of times.
bench::RawResponse postScan(Target& t, const std::string& query, const std::string& body,
                            const std::string& auth, int& retries) {
  for (retries = 0;; ++retries) {
    bench::RawResponse r =
        t.client->post("/api/v1/scans?" + query, "Accept: application/octet-stream\r\n" + auth,
                       body, "application/octet-stream");
    if (r.status == 503 && retries < 20) {
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
      continue;
    }
    if (r.status != 200)
      throw ServerError(t.url + " POST /scans: HTTP " + std::to_string(r.status) + " " + r.body);
    return r;
  }
}

json countsJson(const ConfusionCounts& c) {
  return {{"f1", c.f1()},
          {"precision", c.precision()},
          {"recall", c.recall()},
          {"tp", c.tp},
          {"fp", c.fp},
          {"fn", c.fn},
          {"tn", c.tn}};
}

}  // namespace

int streamDrive(const Scene& scene, const SensorModel& sensor, const Trajectory& trajectory,
                const StreamOptions& options) {
  std::vector<Target> targets;
  try {
    for (const std::string& url : options.urls) {
      Target t;
      t.url = url;
      std::string host;
      int port = 0;
      parseUrl(url, host, port);
      t.client = std::make_unique<bench::RawHttpClient>(host, port, options.timeout_s);
      targets.push_back(std::move(t));
    }
  } catch (const std::invalid_argument& e) {
    std::cerr << "terragrid-sim: --post " << e.what() << "\n";
    return 2;
  }
  const std::size_t n = trajectory.size();
  const std::string auth =
      options.token.empty() ? std::string() : "Authorization: Bearer " + options.token + "\r\n";

  // Drive distance at every scan, and the probe places of the first lap.
  std::vector<double> distance(n, 0.0);
  for (std::size_t i = 1; i < n; ++i)
    distance[i] = distance[i - 1] + (trajectory[i].ground - trajectory[i - 1].ground).norm();
  std::vector<Probe> probes;
  double pixel = 0.0;
  try {
    for (Target& t : targets) {
      const Window w = windowOf(getJson(t, "/api/v1/status"));
      t.scans_before = w.scans;
      pixel = w.resolution;
      t.native_zoom = getJson(t, "/api/v1/terrain/tiles.json").value("maxzoom", 20);
    }
  } catch (const std::exception& e) {
    std::cerr << "terragrid-sim: " << e.what() << "\n";
    return 2;
  }
  const double tile_pixel = pixel;  // at the native zoom one tile pixel is one grid cell
  if (options.probe_every_m > 0.0) {
    double next = options.probe_every_m;
    for (std::size_t i = 0; i < n && trajectory[i].lap == 0; ++i) {
      if (distance[i] < next) continue;
      next += options.probe_every_m;
      if (distance[i] + options.probe_behind_m > distance.back()) break;  // never checked
      Probe p;
      p.scan = i;
      p.distance = distance[i];
      const Pose& pose = trajectory[i].sensor_pose;
      const Eigen::Vector2d g = trajectory[i].ground.head<2>();
      Eigen::Vector2d left = pose.linear().col(1).head<2>();
      left.normalize();
      // The lane, the other lane, the verge beyond the right sidewalk; each at a pixel centre.
      const double offsets[kProbePoints] = {0.0, 3.5, -7.5};
      for (int k = 0; k < kProbePoints; ++k) {
        const Eigen::Vector2d q = g + offsets[k] * left;
        p.points[k] = {(std::floor(q.x() / tile_pixel) + 0.5) * tile_pixel,
                       -(std::floor(-q.y() / tile_pixel) + 0.5) * tile_pixel};
      }
      probes.push_back(p);
    }
    for (Target& t : targets) t.probes.assign(probes.size(), ProbeState{});
  }

  std::ofstream csv;
  if (!options.per_scan_path.empty()) {
    csv.open(options.per_scan_path, std::ios::trunc);
    if (!csv) {
      std::cerr << "terragrid-sim: cannot write " << options.per_scan_path << "\n";
      return 2;
    }
    csv << "scan,lap,distance_m,x,y,points";
    for (std::size_t k = 0; k < targets.size(); ++k)
      csv << ",latency_ms_" << k << ",segmentation_ms_" << k << ",f1_" << k << ",labels_fnv_" << k;
    csv << "\n";
  }

  RayCaster caster(scene);
  std::mt19937_64 rng(scene.seed * 0x100000001B3ull + 7);
  SimulatedScan scan;
  std::string body;
  std::vector<std::string> labels(targets.size());
  double cast_s = 0.0;
  std::size_t late = 0, points = 0, reentry_seen = 0, new_ground_scans = 0;
  std::ptrdiff_t first_later_lap = -1;
  const auto start = Clock::now();
  int exit_code = 0;
  std::size_t done = 0;
  try {
    for (std::size_t i = 0; i < n; ++i) {
      const TrajectoryPoint& tp = trajectory[i];
      timespec c0{}, c1{};
      clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c0);
      caster.scan(sensor, tp.sensor_pose, rng, scan);
      clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c1);
      cast_s += double(c1.tv_sec - c0.tv_sec) + 1e-9 * double(c1.tv_nsec - c0.tv_nsec);
      points += scan.cloud.size();
      body.assign(reinterpret_cast<const char*>(scan.cloud.points.data()),
                  scan.cloud.points.size() * sizeof(LidarPoint));
      const std::string query =
          "fields=xyzi&stamp=" + number(tp.time) + "&pose=" + poseText(tp.sensor_pose);
      if (options.rate_hz > 0.0) {
        const auto due = start + std::chrono::duration_cast<Clock::duration>(
                                     std::chrono::duration<double>(double(i) / options.rate_hz));
        if (Clock::now() > due + std::chrono::milliseconds(5)) ++late;
        std::this_thread::sleep_until(due);
      }
      const bool first_lap = tp.lap == 0;
      // New ground: the first lap but its end, where the window and the sensor's range reach
      // back to what the first scans mapped round the start.
      const bool new_ground =
          first_lap && (!scene.terrain.path.closed() ||
                        distance[i] < scene.terrain.path.length() - kSeenFromTheStart);
      new_ground_scans += new_ground;
      if (!first_lap && first_later_lap < 0) first_later_lap = static_cast<std::ptrdiff_t>(i);
      const bool reentry =
          !first_lap && reentry_seen < static_cast<std::size_t>(options.reentry_scans);
      for (std::size_t k = 0; k < targets.size(); ++k) {
        Target& t = targets[(i + k) % targets.size()];
        const auto t0 = Clock::now();
        int retries = 0;
        const bench::RawResponse r = postScan(t, query, body, auth, retries);
        t.latency_ms.push_back(msSince(t0));
        t.busy_retries.push_back(retries);
        ++t.posted;
        const std::string seg = r.header("x-segmentation-ms");
        t.segmentation_ms.push_back(seg.empty() ? 0.0 : std::atof(seg.c_str()));
        if (r.body.size() != scan.labels.size())
          throw ServerError(t.url + ": " + std::to_string(r.body.size()) + " labels for " +
                            std::to_string(scan.labels.size()) + " points");
        const ConfusionCounts c = score(r.body, scan.labels);
        t.f1.push_back(c.f1());
        addCounts(t.pooled, c);
        addCounts(first_lap ? t.first_lap : t.later_laps, c);
        if (first_lap && static_cast<int>(i) >= options.warmup_scans)
          addCounts(t.first_lap_warm, c);
        if (reentry) {
          addCounts(t.reentry, c);
          t.reentry_f1.push_back(c.f1());
        }
        Fnv64 h;
        h.add(r.body);
        t.scan_hash.push_back(h.hex());
        if (first_lap) t.digest_first_lap.add(r.body);
        if (new_ground) t.digest_new_ground.add(r.body);
        t.digest_all.add(r.body);
        labels[static_cast<std::size_t>(&t - targets.data())] = r.body;
      }
      if (reentry) ++reentry_seen;
      for (std::size_t k = 1; k < targets.size(); ++k) {
        if (labels[k] != labels[0]) continue;
        ++(first_lap ? targets[k].equal_first_lap : targets[k].equal_later);
        if (new_ground) ++targets[k].equal_new_ground;
      }
      // Probes: capture while in the window, check probe_behind_m later (a few scans in a row).
      for (std::size_t p = 0; p < probes.size(); ++p) {
        if (probes[p].scan > i) break;
        const bool due = distance[i] >= probes[p].distance + options.probe_behind_m;
        for (Target& t : targets) {
          ProbeState& st = t.probes[p];
          if (!st.captured()) {
            captureProbe(t, probes[p], st);
          } else if (due && st.checks < options.probe_repeats) {
            checkProbe(t, probes[p], st, tile_pixel, t.native_zoom);
          }
        }
      }
      if (csv) {
        csv << i << "," << tp.lap << "," << number(distance[i]) << "," << number(tp.ground.x())
            << "," << number(tp.ground.y()) << "," << scan.cloud.size();
        for (Target& t : targets)
          csv << "," << t.latency_ms.back() << "," << t.segmentation_ms.back() << "," << t.f1.back()
              << "," << t.scan_hash.back();
        csv << "\n";
      }
      done = i + 1;
      if (!options.quiet && (i + 1) % 500 == 0) {
        std::fprintf(stderr, "terragrid-sim: %zu/%zu scans, %.2f km, %.1f s", i + 1, n,
                     distance[i] / 1000.0, msSince(start) / 1000.0);
        for (const Target& t : targets)
          std::fprintf(stderr, " | %s: %.2f ms, F1 %.4f", t.url.c_str(),
                       percentile(t.latency_ms, 0.5), t.pooled.f1());
        std::fprintf(stderr, "\n");
      }
    }
  } catch (const ServerError& e) {
    std::cerr << "terragrid-sim: " << e.what() << "\n";
    exit_code = 1;
  } catch (const std::exception& e) {
    std::cerr << "terragrid-sim: " << e.what() << "\n";
    exit_code = 2;
  }
  const double wall_s = msSince(start) / 1000.0;

  json summary;
  summary["scene"] = scene.name;
  summary["sensor"] = sensor.name;
  summary["scans"] = done;
  summary["scans_planned"] = n;
  summary["drive_length_m"] = done ? distance[done - 1] : 0.0;
  summary["lap_length_m"] = scene.terrain.path.closed() ? scene.terrain.path.length() : 0.0;
  summary["first_later_lap_scan"] = first_later_lap;
  summary["new_ground_scans"] = new_ground_scans;
  summary["new_ground_until_m"] =
      scene.terrain.path.closed() ? scene.terrain.path.length() - kSeenFromTheStart : -1.0;
  summary["rate_hz"] = options.rate_hz;
  summary["achieved_rate_hz"] = wall_s > 0 ? double(done) / wall_s : 0.0;
  summary["late_scans"] = late;
  summary["wall_s"] = wall_s;
  summary["ray_cast_ms_per_scan"] = done ? 1000.0 * cast_s / double(done) : 0.0;
  summary["mean_points_per_scan"] = done ? double(points) / double(done) : 0.0;
  summary["probes"] = probes.size();
  summary["complete"] = exit_code == 0 && done == n;
  json servers = json::array();
  for (std::size_t k = 0; k < targets.size(); ++k) {
    const Target& t = targets[k];
    json s;
    s["url"] = t.url;
    s["latency_ms"] = latencyJson(t.latency_ms);
    s["segmentation_ms"] = latencyJson(t.segmentation_ms);
    s["busy_retries"] = std::accumulate(t.busy_retries.begin(), t.busy_retries.end(), 0);
    s["pooled"] = countsJson(t.pooled);
    s["first_lap"] = countsJson(t.first_lap);
    s["first_lap_warm"] = countsJson(t.first_lap_warm);
    s["first_lap_warm_from_scan"] = options.warmup_scans;
    s["later_laps"] = countsJson(t.later_laps);
    s["reentry"] = {
        {"scans", t.reentry_f1.size()},
        {"per_scan_f1", t.reentry_f1},
        {"pooled_f1", t.reentry.f1()},
        {"min_f1",
         t.reentry_f1.empty() ? 0.0 : *std::min_element(t.reentry_f1.begin(), t.reentry_f1.end())}};
    s["labels_fnv64_first_lap"] = t.digest_first_lap.hex();
    s["labels_fnv64_new_ground"] = t.digest_new_ground.hex();
    s["labels_fnv64_all"] = t.digest_all.hex();
    if (k > 0) {
      s["scans_equal_to_server_0_first_lap"] = t.equal_first_lap;
      s["scans_equal_to_server_0_new_ground"] = t.equal_new_ground;
      s["scans_equal_to_server_0_later_laps"] = t.equal_later;
    }
    if (!probes.empty()) {
      std::vector<double> hms, tms;
      int captured = 0, checked = 0, ha = 0, he = 0, ta = 0, te = 0, points_seen = 0;
      for (const ProbeState& st : t.probes) {
        captured += st.captured();
        checked += st.checks > 0;
        hms.insert(hms.end(), st.height_ms.begin(), st.height_ms.end());
        tms.insert(tms.end(), st.tile_ms.begin(), st.tile_ms.end());
        ha += st.height_answered, he += st.height_equal, ta += st.tile_answered,
            te += st.tile_equal;
        for (bool b : st.seen_inside) points_seen += b;
      }
      s["behind"] = {{"distance_m", options.probe_behind_m},
                     {"probes_captured", captured},
                     {"probes_checked", checked},
                     {"points_seen_live", points_seen},
                     {"height_queries", hms.size()},
                     {"height_answered", ha},
                     {"height_equal_to_live", he},
                     {"height_ms", latencyJson(hms)},
                     {"tile_queries", tms.size()},
                     {"tile_answered", ta},
                     {"tile_pixel_equal_to_live", te},
                     {"tile_ms", latencyJson(tms)},
                     {"stale_snapshots", t.stale_snapshots}};
    }
    servers.push_back(s);
  }
  summary["servers"] = servers;
  const std::string text = summary.dump(2);
  std::cout << text << "\n";
  if (!options.summary_path.empty()) std::ofstream(options.summary_path) << text << "\n";
  return exit_code;
}

}  // namespace terragrid::sim
