#include "terragrid/sim/sensor_model.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <numbers>
#include <sstream>

namespace terragrid::sim {

namespace {

std::vector<double> uniformBeams(int count, double top, double bottom) {
  std::vector<double> e(static_cast<std::size_t>(count));
  for (int i = 0; i < count; ++i)
    e[static_cast<std::size_t>(i)] = top + (bottom - top) * i / (count - 1);
  return e;
}

}  // namespace

Eigen::Vector3d SensorModel::beamDirection(int column, int ring, double phase) const {
  const double az = phase + 2.0 * std::numbers::pi * column / azimuth_steps;
  const double e = elevation_deg[static_cast<std::size_t>(ring)] * std::numbers::pi / 180.0;
  return {std::cos(e) * std::cos(az), std::cos(e) * std::sin(az), std::sin(e)};
}

double SensorModel::meanVerticalStep() const {
  if (elevation_deg.size() < 2) return 0.0;
  const auto [lo, hi] = std::minmax_element(elevation_deg.begin(), elevation_deg.end());
  return (*hi - *lo) / static_cast<double>(elevation_deg.size() - 1) * std::numbers::pi / 180.0;
}

std::vector<std::string> SensorModel::presetNames() {
  return {"hdl64e", "hdl32e", "os1-64", "os-128"};
}

SensorModel SensorModel::preset(const std::string& name) {
  SensorModel m;
  m.name = name;
  if (name == "hdl64e") {
    // KITTI's HDL-64E: two blocks of 32 lasers (upper ~1/3°, lower ~1/2° apart), 10 Hz.
    m.elevation_deg = uniformBeams(32, 2.0, -8.33);
    const auto lower = uniformBeams(32, -8.83, -24.8);
    m.elevation_deg.insert(m.elevation_deg.end(), lower.begin(), lower.end());
    m.azimuth_steps = 2083;
    m.min_range_m = 0.9;
    m.max_range_m = 120.0;
    m.range_noise_m = 0.02;
    m.dropout = 0.03;
    m.mount_height_m = 1.73;
  } else if (name == "hdl32e") {
    m.elevation_deg = uniformBeams(32, 10.67, -30.67);
    m.azimuth_steps = 2170;
    m.min_range_m = 1.0;
    m.max_range_m = 100.0;
    m.range_noise_m = 0.02;
    m.dropout = 0.03;
    m.mount_height_m = 1.9;
  } else if (name == "os1-64") {
    m.elevation_deg = uniformBeams(64, 16.6, -16.6);
    m.azimuth_steps = 1024;
    m.min_range_m = 0.5;
    m.max_range_m = 120.0;
    m.range_noise_m = 0.03;
    m.dropout = 0.02;
    m.mount_height_m = 1.8;
  } else if (name == "os-128") {
    m.elevation_deg = uniformBeams(128, 22.5, -22.5);
    m.azimuth_steps = 1024;
    m.min_range_m = 0.5;
    m.max_range_m = 120.0;
    m.range_noise_m = 0.03;
    m.dropout = 0.02;
    m.mount_height_m = 1.8;
  } else {
    throw SensorError("unknown sensor preset \"" + name +
                      "\" (hdl64e, hdl32e, os1-64, os-128, or a .json file)");
  }
  return m;
}

SensorModel SensorModel::load(const std::string& name_or_path) {
  const auto names = presetNames();
  if (std::find(names.begin(), names.end(), name_or_path) != names.end())
    return preset(name_or_path);
  std::ifstream in(name_or_path);
  if (!in)
    throw SensorError("unknown sensor \"" + name_or_path +
                      "\": not a preset (hdl64e, hdl32e, os1-64, os-128) and no such file");
  std::stringstream ss;
  ss << in.rdbuf();
  return fromJson(ss.str(), name_or_path);
}

SensorModel SensorModel::fromJson(const std::string& text, const std::string& origin) {
  using nlohmann::json;
  json j;
  try {
    j = json::parse(text, nullptr, true, true);
  } catch (const json::parse_error& e) {
    throw SensorError(origin + ": not valid JSON: " + e.what());
  }
  if (!j.is_object()) throw SensorError(origin + ": must be an object");
  SensorModel m;
  m.name = origin;
  for (const auto& item : j.items()) {
    const std::string& k = item.key();
    const json& v = item.value();
    auto num = [&]() {
      if (!v.is_number()) throw SensorError(origin + "." + k + ": must be a number");
      return v.get<double>();
    };
    if (k == "name") {
      if (!v.is_string()) throw SensorError(origin + ".name: must be a string");
      m.name = v.get<std::string>();
    } else if (k == "elevation_deg") {
      if (!v.is_array()) throw SensorError(origin + ".elevation_deg: must be a list of numbers");
      m.elevation_deg.clear();
      for (const json& e : v) {
        if (!e.is_number()) throw SensorError(origin + ".elevation_deg: must be a list of numbers");
        m.elevation_deg.push_back(e.get<double>());
      }
    } else if (k == "uniform_beams") {  // {"count": n, "top_deg": a, "bottom_deg": b}
      if (!v.is_object() || !v.contains("count") || !v.contains("top_deg") ||
          !v.contains("bottom_deg") || !v["count"].is_number_integer() ||
          !v["top_deg"].is_number() || !v["bottom_deg"].is_number() || v.size() != 3)
        throw SensorError(origin +
                          ".uniform_beams: must be {\"count\", \"top_deg\", \"bottom_deg\"}");
      const int count = v["count"].get<int>();
      if (count < 2 || count > 1024)
        throw SensorError(origin + ".uniform_beams.count: must be in [2, 1024]");
      m.elevation_deg =
          uniformBeams(count, v["top_deg"].get<double>(), v["bottom_deg"].get<double>());
    } else if (k == "azimuth_steps") {
      if (!v.is_number_integer()) throw SensorError(origin + ".azimuth_steps: must be an integer");
      m.azimuth_steps = v.get<int>();
    } else if (k == "min_range_m") {
      m.min_range_m = num();
    } else if (k == "max_range_m") {
      m.max_range_m = num();
    } else if (k == "range_noise_m") {
      m.range_noise_m = num();
    } else if (k == "dropout") {
      m.dropout = num();
    } else if (k == "mount_height_m") {
      m.mount_height_m = num();
    } else if (k == "intensity_noise") {
      m.intensity_noise = num();
    } else {
      throw SensorError(origin + "." + k + ": unknown key");
    }
  }
  m.validate();
  return m;
}

void SensorModel::validate() const {
  auto fail = [&](const std::string& what) { throw SensorError("sensor " + name + ": " + what); };
  if (elevation_deg.empty() || elevation_deg.size() > 1024)
    fail("elevation_deg: 1 to 1024 beams needed");
  for (double e : elevation_deg)
    if (!std::isfinite(e) || e < -89.0 || e > 89.0)
      fail("elevation_deg: every angle must be in [-89, 89]");
  if (azimuth_steps < 16 || azimuth_steps > 100000) fail("azimuth_steps: must be in [16, 100000]");
  if (!(min_range_m >= 0.0 && min_range_m < max_range_m && max_range_m <= 1000.0))
    fail("min_range_m, max_range_m: need 0 <= min < max <= 1000");
  if (!(range_noise_m >= 0.0 && range_noise_m <= 1.0)) fail("range_noise_m: must be in [0, 1]");
  if (!(dropout >= 0.0 && dropout < 1.0)) fail("dropout: must be in [0, 1)");
  if (!(mount_height_m > 0.1 && mount_height_m <= 10.0))
    fail("mount_height_m: must be in (0.1, 10]");
  if (!(intensity_noise >= 0.0 && intensity_noise <= 1.0))
    fail("intensity_noise: must be in [0, 1]");
}

std::string SensorModel::toJson() const {
  nlohmann::json j;
  j["name"] = name;
  j["elevation_deg"] = elevation_deg;
  j["azimuth_steps"] = azimuth_steps;
  j["min_range_m"] = min_range_m;
  j["max_range_m"] = max_range_m;
  j["range_noise_m"] = range_noise_m;
  j["dropout"] = dropout;
  j["mount_height_m"] = mount_height_m;
  j["intensity_noise"] = intensity_noise;
  return j.dump(2);
}

}  // namespace terragrid::sim
