#pragma once
// PCD scan bodies (format=pcd). The only file of the server that includes PCL.
#include <cstdint>
#include <optional>
#include <span>
#include <string>

#include "terragrid/point_cloud.hpp"

namespace terragrid::server {

// Decodes a PCD file (ASCII, binary or binary_compressed) held in memory. Needs float fields
// x, y, z; uses `intensity` and `ring` when present. Returns an error message, or nothing.
std::optional<std::string> decodePcd(std::span<const std::uint8_t> body, PointCloud& cloud);

}  // namespace terragrid::server
