#pragma once
// The one PNG encoder of the tiles, heightmaps and Web-Mercator tiles.
#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

namespace terragrid {

// `image` (8-bit BGR/BGRA/gray or 16-bit gray) as a PNG, lossless, encoded for speed: a tile is
// encoded on the request's thread while ingest competes for the cores.
std::vector<std::uint8_t> encodePng(const cv::Mat& image);

}  // namespace terragrid
