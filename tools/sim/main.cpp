// terragrid-sim: drives a simulated LiDAR through a procedural scene and writes the scans as a
// SemanticKITTI sequence, with the true terrain raster beside them; or, with --post, streams the
// scans into running servers and scores the labels they answer (drive_stream.hpp).
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <random>
#include <string>

#include "drive_stream.hpp"
#include "terragrid/sim/ray_caster.hpp"
#include "terragrid/sim/scene.hpp"
#include "terragrid/sim/sensor_model.hpp"
#include "terragrid/sim/sequence_writer.hpp"
#include "terragrid/sim/trajectory.hpp"

namespace {

using namespace terragrid::sim;

void usage(std::ostream& out) {
  out << "usage: terragrid-sim --scene NAME|FILE --sensor NAME|FILE --out DIR [--scans N] [--seed "
         "N]\n"
         "                     [--gt-resolution M] [--quiet]\n"
         "       terragrid-sim --scene … --sensor … --post URL [--post URL …] [--rate HZ] [--scans "
         "N]\n"
         "                     [--per-scan FILE.csv] [--summary FILE.json] [--token T]\n"
         "                     [--probe-every M [--probe-behind M] [--probe-repeats N]]\n"
         "                     [--reentry-scans N] [--warmup-scans N] [--quiet]\n"
         "       terragrid-sim --print-sensor NAME\n"
         "  --scene   a scene description (config/scenes/NAME.json, or a path)\n"
         "  --sensor  hdl64e | hdl32e | os1-64 | os-128, or a sensor JSON file\n"
         "  --out     the sequence folder to write (velodyne/, labels/, poses.txt, calib.txt,\n"
         "            times.txt, terrain_gt.bin, scene.json)\n"
         "  --scans   number of scans (default: the scene's drive.scans)\n"
         "  --seed    overrides the scene's seed (objects, terrain waves, noise)\n"
         "  --gt-resolution  sample spacing of terrain_gt.bin (default 0.2 m)\n"
         "  --post    stream the scans to this server (http://HOST:PORT; repeat for several,\n"
         "            each scan goes to all in turn) instead of writing them: labels are scored\n"
         "            against the truth, hashed and timed; a JSON summary goes to stdout\n"
         "  --rate    scans per second to post (default 0: as fast as the servers answer)\n"
         "  --per-scan  CSV of every scan: lap, distance, latency, F1, labels hash per server\n"
         "  --summary   the summary JSON also to this file\n"
         "  --probe-every M   probe places every M m of the first lap: what the live window\n"
         "            held there, asked again --probe-behind M (default 10000) m later,\n"
         "            --probe-repeats N (default 20) times (heights and the tile)\n"
         "  --reentry-scans N  the revisit figure: F1 of the first N scans of lap 2 (default 5)\n"
         "  --warmup-scans N   scans left out of the first lap's warm F1 (default 200)\n"
         "  --quiet   no progress lines and no summary\n"
         "  --print-sensor NAME  prints a preset in the sensor-file format and exits\n"
         "  --help, -h  this text\n";
}

std::string resolveScene(const std::string& arg) {
  namespace fs = std::filesystem;
  if (fs::exists(arg)) return arg;
  if (arg.find('/') == std::string::npos) {
    const fs::path p = fs::path(TERRAGRID_SOURCE_DIR) / "config" / "scenes" / (arg + ".json");
    if (fs::exists(p)) return p.string();
  }
  return arg;  // loadScene reports it
}

[[noreturn]] void fail(const std::string& message) {
  std::cerr << "terragrid-sim: " << message << "\n";
  std::exit(2);
}

long parseInteger(const std::string& flag, const std::string& value, long lo, long hi) {
  char* end = nullptr;
  errno = 0;
  const long v = std::strtol(value.c_str(), &end, 10);
  if (value.empty() || *end != '\0' || errno != 0 || v < lo || v > hi)
    fail(flag + ": \"" + value + "\" is not an integer in [" + std::to_string(lo) + ", " +
         std::to_string(hi) + "]");
  return v;
}

}  // namespace

int main(int argc, char** argv) {
  std::string scene_arg, sensor_arg, out_dir, print_sensor;
  int scans = -1;
  bool has_seed = false, quiet = false;
  std::uint64_t seed = 0;
  double gt_resolution = 0.2;
  StreamOptions stream;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) fail(a + " needs a value");
      return argv[++i];
    };
    if (a == "--scene") {
      scene_arg = value();
    } else if (a == "--sensor") {
      sensor_arg = value();
    } else if (a == "--out") {
      out_dir = value();
    } else if (a == "--scans") {
      scans = static_cast<int>(parseInteger(a, value(), 1, 1000000));
    } else if (a == "--seed") {
      seed = static_cast<std::uint64_t>(parseInteger(a, value(), 0, 9007199254740991L));
      has_seed = true;
    } else if (a == "--gt-resolution") {
      const std::string v = value();
      char* end = nullptr;
      gt_resolution = std::strtod(v.c_str(), &end);
      if (*end != '\0' || !(gt_resolution >= 0.02 && gt_resolution <= 5.0))
        fail("--gt-resolution: must be a number in [0.02, 5]");
    } else if (a == "--post") {
      stream.urls.push_back(value());
    } else if (a == "--rate") {
      const std::string v = value();
      char* end = nullptr;
      stream.rate_hz = std::strtod(v.c_str(), &end);
      if (v.empty() || *end != '\0' || !(stream.rate_hz >= 0.0 && stream.rate_hz <= 1000.0))
        fail("--rate: must be a number in [0, 1000]");
    } else if (a == "--per-scan") {
      stream.per_scan_path = value();
    } else if (a == "--summary") {
      stream.summary_path = value();
    } else if (a == "--token") {
      stream.token = value();
    } else if (a == "--probe-every") {
      stream.probe_every_m = static_cast<double>(parseInteger(a, value(), 1, 1000000));
    } else if (a == "--probe-behind") {
      stream.probe_behind_m = static_cast<double>(parseInteger(a, value(), 0, 10000000));
    } else if (a == "--probe-repeats") {
      stream.probe_repeats = static_cast<int>(parseInteger(a, value(), 1, 10000));
    } else if (a == "--reentry-scans") {
      stream.reentry_scans = static_cast<int>(parseInteger(a, value(), 1, 10000));
    } else if (a == "--warmup-scans") {
      stream.warmup_scans = static_cast<int>(parseInteger(a, value(), 0, 1000000));
    } else if (a == "--print-sensor") {
      print_sensor = value();
    } else if (a == "--quiet") {
      quiet = true;
    } else if (a == "--help" || a == "-h") {
      usage(std::cout);
      return 0;
    } else {
      usage(std::cerr);
      fail("unknown argument " + a);
    }
  }
  try {
    if (!print_sensor.empty()) {
      std::cout << SensorModel::load(print_sensor).toJson() << "\n";
      return 0;
    }
    const bool streaming = !stream.urls.empty();
    if (scene_arg.empty() || sensor_arg.empty() || (out_dir.empty() == !streaming)) {
      usage(std::cerr);
      fail("--scene, --sensor and one of --out or --post are required");
    }
    if (!streaming && (stream.rate_hz > 0.0 || stream.probe_every_m > 0.0 ||
                       !stream.per_scan_path.empty() || !stream.summary_path.empty()))
      fail("--rate, --probe-every, --per-scan and --summary go with --post");
    const SensorModel sensor = SensorModel::load(sensor_arg);
    const Scene scene = loadScene(resolveScene(scene_arg), has_seed, seed);
    if (scans < 0) scans = scene.drive.scans;
    const Trajectory trajectory = Trajectory::drive(scene, sensor.mount_height_m, scans);
    if (streaming) {
      stream.quiet = quiet;
      return streamDrive(scene, sensor, trajectory, stream);
    }

    SequenceWriter writer(out_dir);
    RayCaster caster(scene);
    std::mt19937_64 rng(scene.seed * 0x100000001B3ull + 7);
    SimulatedScan scan;
    std::size_t points = 0;
    const auto t0 = std::chrono::steady_clock::now();
    double cast_s = 0.0;
    for (std::size_t i = 0; i < trajectory.size(); ++i) {
      // CPU time of this thread: the machine may be shared.
      timespec c0{}, c1{};
      clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c0);
      caster.scan(sensor, trajectory[i].sensor_pose, rng, scan);
      clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c1);
      cast_s += double(c1.tv_sec - c0.tv_sec) + 1e-9 * double(c1.tv_nsec - c0.tv_nsec);
      writer.writeScan(scan, trajectory[i].sensor_pose, trajectory[i].time);
      points += scan.cloud.size();
      if (!quiet && (i + 1) % 50 == 0)
        std::cerr << "terragrid-sim: " << (i + 1) << "/" << trajectory.size() << " scans\n";
    }
    writer.finish();

    // The truth around the whole drive: every cell a grid centred on the vehicle can score.
    Eigen::Vector2d lo = trajectory[0].ground.head<2>(), hi = lo;
    for (const auto& p : trajectory.points()) {
      lo = lo.cwiseMin(p.ground.head<2>());
      hi = hi.cwiseMax(p.ground.head<2>());
    }
    const double margin = 64.0;
    const auto raster = rasterizeTerrain(scene, lo - Eigen::Vector2d::Constant(margin),
                                         hi + Eigen::Vector2d::Constant(margin), gt_resolution);
    terragrid::writeTerrainRaster(out_dir + "/terrain_gt.bin", raster);
    const double total_s =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();

    nlohmann::json info;
    info["scene"] = scene.name;
    info["description"] = scene.description;
    info["seed"] = scene.seed;
    info["scans"] = trajectory.size();
    info["primitives"] = scene.primitives.size();
    info["drive_length_m"] = trajectory.length();
    info["sensor"] = nlohmann::json::parse(sensor.toJson());
    info["mean_points_per_scan"] = trajectory.size() ? points / trajectory.size() : 0;
    info["height_evaluations_per_ray"] =
        caster.raysCast() ? double(caster.heightEvaluations()) / double(caster.raysCast()) : 0.0;
    info["ray_cast_scans_per_s"] = cast_s > 0 ? trajectory.size() / cast_s : 0.0;
    std::ofstream(out_dir + "/scene.json") << info.dump(2) << "\n";
    if (!quiet) {
      std::fprintf(
          stderr,
          "terragrid-sim: %s with %s: %zu scans, %.0f m, %zu primitives, %.0f points/scan; "
          "ray casting %.1f scans/s (%.1f ms CPU/scan), total %.1f s\n",
          scene.name.c_str(), sensor.name.c_str(), trajectory.size(), trajectory.length(),
          scene.primitives.size(), trajectory.size() ? double(points) / trajectory.size() : 0.0,
          cast_s > 0 ? trajectory.size() / cast_s : 0.0,
          trajectory.size() ? 1000.0 * cast_s / trajectory.size() : 0.0, total_s);
    }
  } catch (const std::exception& e) {
    fail(e.what());
  }
  return 0;
}
