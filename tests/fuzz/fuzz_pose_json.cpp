// The body of POST /poses, then the pose history the scans look poses up in: every accepted pose
// is finite and bounded, and so is every lookup, whatever the stamps.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "pose_json.hpp"
#include "terragrid/pose_history.hpp"

namespace {
terragrid::PoseHistory& history() {
  static terragrid::PoseHistory h(64);
  return h;
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  // The last 8 bytes (when there are more than 8) are a lookup stamp.
  double lookup = 0;
  if (size > 8) {
    std::memcpy(&lookup, data + size - 8, 8);
    size -= 8;
  }
  const nlohmann::json body = nlohmann::json::parse(data, data + size, nullptr, false);
  if (body.is_discarded()) return 0;
  try {
    const auto posted = terragrid::server::parsePoseJson(body, 1e6);
    if (!std::isfinite(posted.stamp) || !posted.pose.matrix().allFinite()) std::abort();
    history().add(posted.stamp, posted.pose);
  } catch (const std::invalid_argument&) {
  } catch (const nlohmann::json::exception&) {
  }
  if (std::isfinite(lookup)) {
    if (const auto found = history().lookup(lookup)) {
      if (!found->pose.matrix().allFinite()) std::abort();
      if (!(found->pose.translation().norm() <= 1e6 * (1 + 1e-9))) std::abort();
      if (!(found->age_s >= 0)) std::abort();
    }
  }
  return 0;
}
