// The pose and stamp of a scan's query (pose=12 or 16 numbers, stamp=s), with the server's
// translation bound.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <stdexcept>
#include <string_view>

#include "terragrid/pose.hpp"
#include "terragrid/scan_decoder.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  double stamp = 0;
  if (terragrid::parseNumber(text, stamp) && !std::isfinite(stamp)) std::abort();
  try {
    const terragrid::Pose pose = terragrid::parsePoseList(text);
    if (!pose.matrix().allFinite()) std::abort();
    terragrid::checkPoseTranslation(pose, 1e6);
    if (!(pose.translation().norm() <= 1e6 * (1 + 1e-12))) std::abort();
  } catch (const std::invalid_argument&) {
  }
  return 0;
}
