#pragma once
// SensorModel: a spinning multi-beam LiDAR as configuration — the elevation angle of every
// beam (ring index = position in the list, 0 = the highest beam), the azimuth step, range
// limits, Gaussian range noise, random dropouts and an intensity model.
//
// Presets (built in; `presetNames()`): "hdl64e" (Velodyne HDL-64E in KITTI's layout: 32 upper
// beams +2.0° … −8.33°, 32 lower beams −8.83° … −24.8°, 2083 azimuth steps at 10 Hz),
// "hdl32e" (+10.67° … −30.67° in 1.33° steps), "os1-64" (Ouster OS1-64, ±16.6° uniform,
// 1024 columns) and "os-128" (Ouster OS1-128 style, ±22.5° uniform, 1024 columns). A JSON file
// in the same terms (see toJson) describes any other sensor.
#include <Eigen/Core>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

namespace terragrid::sim {

class SensorError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct SensorModel {
  std::string name;
  std::vector<double> elevation_deg;  // one per ring, ring 0 first
  int azimuth_steps = 2048;           // columns per revolution
  double min_range_m = 0.9;
  double max_range_m = 120.0;
  double range_noise_m = 0.02;    // σ of the Gaussian range noise
  double dropout = 0.02;          // probability that a return is lost
  double mount_height_m = 1.73;   // sensor above the ground under the vehicle
  double intensity_noise = 0.03;  // σ added to the intensity model

  int rings() const { return static_cast<int>(elevation_deg.size()); }
  std::size_t raysPerScan() const {
    return elevation_deg.size() * static_cast<std::size_t>(azimuth_steps);
  }
  // Unit direction of the beam of `ring` in azimuth column `column` (sensor frame, column 0
  // along +x, counter-clockwise), `phase` radians on.
  Eigen::Vector3d beamDirection(int column, int ring, double phase = 0.0) const;
  // Mean elevation step between neighbouring beams (rad): the segmenter's vertical_angular_step.
  double meanVerticalStep() const;

  static SensorModel preset(const std::string& name);  // throws SensorError
  static std::vector<std::string> presetNames();
  // A preset name, or a path to a JSON file in toJson's terms. Throws SensorError.
  static SensorModel load(const std::string& name_or_path);
  static SensorModel fromJson(const std::string& text, const std::string& origin);
  std::string toJson() const;
  void validate() const;  // throws SensorError naming the bad field
};

}  // namespace terragrid::sim
