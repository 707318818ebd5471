// The ground segmenter on arbitrary points and poses (any pose the server accepts: finite, rigid,
// within pose.max_translation_m), several scans in a row so that the grid moves, jumps and
// teleports: one label per point, always.
#include <fuzzer/FuzzedDataProvider.h>

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <vector>

#include "terragrid/config.hpp"
#include "terragrid/ground_segmenter.hpp"

namespace {

const terragrid::Config& config() {
  // A small grid keeps one execution short; every other parameter is the default.
  static const terragrid::Config c = [] {
    terragrid::Config k;
    k.grid.size_m = 20.0;
    k.segmentation.thread_count = 1;
    return k;
  }();
  return c;
}

terragrid::Pose pose(FuzzedDataProvider& in) {
  const double scale = in.PickValueInArray({1.0, 30.0, 1e3, 1e6});
  const Eigen::Vector3d t(in.ConsumeFloatingPointInRange(-scale, scale),
                          in.ConsumeFloatingPointInRange(-scale, scale),
                          in.ConsumeFloatingPointInRange(-100.0, 100.0));
  Eigen::Quaterniond q(
      in.ConsumeFloatingPointInRange(-1.0, 1.0), in.ConsumeFloatingPointInRange(-1.0, 1.0),
      in.ConsumeFloatingPointInRange(-1.0, 1.0), in.ConsumeFloatingPointInRange(-1.0, 1.0));
  if (q.norm() < 1e-3) q = Eigen::Quaterniond::Identity();
  q.normalize();
  terragrid::Pose p = terragrid::Pose::Identity();
  p.linear() = q.toRotationMatrix();
  p.translation() = t.norm() > 1e6 ? Eigen::Vector3d(t.normalized() * 1e6) : t;
  return p;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  FuzzedDataProvider in(data, size);
  // One segmenter for the whole run, reset per input: a fresh map every time (so a crash
  // reproduces from its input alone) without allocating its ~15 MB of scratch each time, which
  // made an execution ~35 ms; reset() is fuzzed with it.
  static terragrid::GroundSegmenter segmenter(config());
  segmenter.reset();
  const int scans = in.ConsumeIntegralInRange(1, 3);
  for (int s = 0; s < scans; ++s) {
    const terragrid::Pose sensor = pose(in);
    terragrid::PointCloud cloud;
    const std::size_t n = in.ConsumeIntegralInRange<std::size_t>(0, 2000);
    const bool rings = in.ConsumeBool();
    for (std::size_t i = 0; i < n && in.remaining_bytes() > 0; ++i) {
      terragrid::LidarPoint p;
      if (in.ConsumeBool()) {  // raw floats: NaN, inf, huge
        p.x = in.ConsumeFloatingPoint<float>();
        p.y = in.ConsumeFloatingPoint<float>();
        p.z = in.ConsumeFloatingPoint<float>();
      } else {  // a plausible point around the sensor
        p.x = in.ConsumeFloatingPointInRange(-60.f, 60.f);
        p.y = in.ConsumeFloatingPointInRange(-60.f, 60.f);
        p.z = in.ConsumeFloatingPointInRange(-5.f, 5.f);
      }
      p.intensity = in.ConsumeFloatingPoint<float>();
      cloud.points.push_back(p);
      if (rings) cloud.rings.push_back(in.ConsumeIntegral<std::uint16_t>());
    }
    std::vector<std::uint8_t> labels;
    segmenter.process(cloud, sensor, labels);
    if (labels.size() != cloud.size()) std::abort();
    for (const std::uint8_t l : labels)
      if (l > 3) std::abort();
  }
  return 0;
}
