#pragma once
// Scan bodies and pose texts as they arrive over HTTP (ARCHITECTURE "HTTP API v1", POST /scans),
// decoded and validated without any HTTP. PCD bodies are decoded in the server (PCL).
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <string_view>

#include "terragrid/point_cloud.hpp"
#include "terragrid/pose.hpp"

namespace terragrid {

// Little-endian float32 records: xyzi (16 B, KITTI .bin), xyz (12 B), xyzir (20 B, ring as a
// float holding a whole number 0…65535).
enum class ScanFields { kXyzi, kXyz, kXyzir };

bool parseScanFields(std::string_view text, ScanFields& fields);
std::size_t scanPointSize(ScanFields fields);

// Decodes a raw body into `cloud` (points in input order; non-finite coordinates are kept, the
// segmenter leaves them unclassified). Returns an error message, or nothing on success; on an
// error `cloud` is left empty.
std::optional<std::string> decodeRawScan(std::span<const std::uint8_t> body, ScanFields fields,
                                         PointCloud& cloud);

// Parses "a,b,c,..." (12 or 16 numbers, row-major sensor→map) into a rigid pose. Throws
// std::invalid_argument with the reason.
Pose parsePoseList(std::string_view text);

// Parses one finite number (e.g. a stamp); false if the whole text is not one.
bool parseNumber(std::string_view text, double& value);

}  // namespace terragrid
