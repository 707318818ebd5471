// Raw scan bodies (POST /scans, fields=xyzi|xyz|xyzir): the first byte picks the layout.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <span>

#include "terragrid/scan_decoder.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size == 0) return 0;
  const terragrid::ScanFields kinds[3] = {terragrid::ScanFields::kXyzi, terragrid::ScanFields::kXyz,
                                          terragrid::ScanFields::kXyzir};
  const terragrid::ScanFields fields = kinds[data[0] % 3];
  terragrid::PointCloud cloud;
  const std::span<const std::uint8_t> body(data + 1, size - 1);
  const auto error = terragrid::decodeRawScan(body, fields, cloud);
  // Either every point of the body or nothing.
  if (error && cloud.size() != 0) std::abort();
  if (!error && cloud.size() * terragrid::scanPointSize(fields) != body.size()) std::abort();
  if (!error && fields == terragrid::ScanFields::kXyzir && cloud.rings.size() != cloud.size())
    std::abort();
  return 0;
}
