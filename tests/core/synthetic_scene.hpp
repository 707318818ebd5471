#pragma once
// A tiny analytic LiDAR for unit tests: a 64-beam sensor over a ground plane (optionally
// sloped) with axis-aligned boxes. Deterministic (fixed-seed range noise).
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "terragrid/point_cloud.hpp"

namespace terragrid::test {

struct Box {
  float min[3];
  float max[3];
};

struct SyntheticScene {
  float slope_deg = 0.f;  // ground z = tan(slope) · x
  float ground_z = 0.f;   // ground height at x = 0
  std::vector<Box> boxes;
  float sensor_height = 1.73f;
  float noise_m = 0.01f;     // uniform ± noise on the range
  int azimuth_steps = 1500;  // per revolution
  float max_range = 55.f;    // inside the 120 m grid

  float groundAt(float x) const { return ground_z + std::tan(slope_deg * float(M_PI) / 180.f) * x; }

  // A scan from (x, y) at sensor_height above the ground under it, in the sensor frame
  // (sensor axes aligned with the map). `hit_box` (if given) marks points on a box.
  PointCloud scan(float sx, float sy, std::vector<bool>* hit_box = nullptr) const {
    PointCloud cloud;
    const float sz = groundAt(sx) + sensor_height;
    std::uint32_t seed = 12345u;
    auto noise = [&]() {
      seed = seed * 1664525u + 1013904223u;
      return ((seed >> 8) / float(1 << 24) - 0.5f) * 2.f * noise_m;
    };
    const float t = std::tan(slope_deg * float(M_PI) / 180.f);
    for (int beam = 0; beam < 64; ++beam) {
      const float elev = (2.0f - beam * (26.8f / 63.f)) * float(M_PI) / 180.f;
      for (int a = 0; a < azimuth_steps; ++a) {
        const float az = a * 2.f * float(M_PI) / azimuth_steps;
        const float d[3] = {std::cos(elev) * std::cos(az), std::cos(elev) * std::sin(az),
                            std::sin(elev)};
        float best = std::numeric_limits<float>::infinity();
        bool on_box = false;
        // Ground plane z = ground_z + t·x: sz + s·dz = ground_z + t·(sx + s·dx).
        const float den = d[2] - t * d[0];
        if (den < -1e-6f) {
          const float s = (ground_z + t * sx - sz) / den;
          if (s > 0) best = s;
        }
        const float o[3] = {sx, sy, sz};
        for (const Box& b : boxes) {
          float lo = 0.f, hi = std::numeric_limits<float>::infinity();
          bool miss = false;
          for (int k = 0; k < 3 && !miss; ++k) {
            if (std::fabs(d[k]) < 1e-9f) {
              miss = o[k] < b.min[k] || o[k] > b.max[k];
              continue;
            }
            float t0 = (b.min[k] - o[k]) / d[k], t1 = (b.max[k] - o[k]) / d[k];
            if (t0 > t1) std::swap(t0, t1);
            lo = std::max(lo, t0);
            hi = std::min(hi, t1);
            miss = lo > hi;
          }
          if (!miss && lo > 0 && lo < best) {
            best = lo;
            on_box = true;
          }
        }
        if (!(best < max_range)) continue;
        const float range = best + noise();
        cloud.points.push_back({range * d[0], range * d[1], range * d[2], 0.5f});
        if (hit_box) hit_box->push_back(on_box);
      }
    }
    return cloud;
  }

  float sensorZ(float sx) const { return groundAt(sx) + sensor_height; }
};

}  // namespace terragrid::test
