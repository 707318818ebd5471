#include "terragrid/scan_decoder.hpp"

#include <charconv>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <vector>

namespace terragrid {

bool parseScanFields(std::string_view text, ScanFields& fields) {
  if (text == "xyzi") return fields = ScanFields::kXyzi, true;
  if (text == "xyz") return fields = ScanFields::kXyz, true;
  if (text == "xyzir") return fields = ScanFields::kXyzir, true;
  return false;
}

std::size_t scanPointSize(ScanFields fields) {
  switch (fields) {
    case ScanFields::kXyzi:
      return 16;
    case ScanFields::kXyz:
      return 12;
    case ScanFields::kXyzir:
      return 20;
  }
  return 16;
}

std::optional<std::string> decodeRawScan(std::span<const std::uint8_t> body, ScanFields fields,
                                         PointCloud& cloud) {
  cloud.points.clear();
  cloud.rings.clear();
  const std::size_t size = scanPointSize(fields);
  if (body.size() % size != 0) {
    return "body of " + std::to_string(body.size()) + " bytes is not a multiple of the " +
           std::to_string(size) + "-byte point size";
  }
  const std::size_t n = body.size() / size;
  if (fields == ScanFields::kXyzi) {
    // The KITTI layout is LidarPoint's layout: one copy.
    static_assert(sizeof(LidarPoint) == 16);
    cloud.points.resize(n);
    if (n > 0) std::memcpy(cloud.points.data(), body.data(), body.size());
    return std::nullopt;
  }
  cloud.points.resize(n);
  if (fields == ScanFields::kXyzir) cloud.rings.resize(n);
  const std::uint8_t* p = body.data();
  for (std::size_t i = 0; i < n; ++i, p += size) {
    float v[5] = {0.f, 0.f, 0.f, 0.f, 0.f};
    std::memcpy(v, p, size);
    LidarPoint& q = cloud.points[i];
    q.x = v[0], q.y = v[1], q.z = v[2];
    if (fields == ScanFields::kXyzir) {
      q.intensity = v[3];
      const float ring = v[4];
      if (!(ring >= 0.f && ring <= 65535.f) || ring != std::floor(ring)) {
        cloud.points.clear();
        cloud.rings.clear();
        return "point " + std::to_string(i) + " has ring " + std::to_string(ring) +
               ", not a whole number in 0..65535";
      }
      cloud.rings[i] = static_cast<std::uint16_t>(ring);
    }
  }
  return std::nullopt;
}

bool parseNumber(std::string_view text, double& value) {
  const char* first = text.data();
  const char* last = text.data() + text.size();
  auto [ptr, ec] = std::from_chars(first, last, value);
  return ec == std::errc() && ptr == last && std::isfinite(value);
}

Pose parsePoseList(std::string_view text) {
  std::vector<double> values;
  std::size_t start = 0;
  while (start <= text.size()) {
    std::size_t comma = text.find(',', start);
    if (comma == std::string_view::npos) comma = text.size();
    std::string_view item = text.substr(start, comma - start);
    while (!item.empty() && item.front() == ' ') item.remove_prefix(1);
    while (!item.empty() && item.back() == ' ') item.remove_suffix(1);
    double v = 0.0;
    const char* first = item.data();
    const char* last = item.data() + item.size();
    auto [ptr, ec] = std::from_chars(first, last, v);
    if (item.empty() || ec != std::errc() || ptr != last) {
      // from_chars does not read "nan"/"inf" spelled in every way; report them as non-finite.
      throw std::invalid_argument("pose number " + std::to_string(values.size() + 1) + " ('" +
                                  std::string(item) + "') is not a finite number");
    }
    values.push_back(v);
    if (values.size() > 16) break;
    start = comma + 1;
  }
  return poseFromRowMajor(values);
}

}  // namespace terragrid
