#pragma once
// The one PNG encoder of the tiles, heightmaps and Web-Mercator tiles.
#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

namespace terragrid {

// `image` (gray, BGR or BGRA; 8 or 16 bits per channel) as a PNG, lossless, encoded for speed: a
// tile is encoded on the request's thread while ingest competes for the cores. The PNG holds the
// same colour type and bit depth as OpenCV's imencode writes (gray, RGB, RGBA; 16-bit samples
// big-endian). Any other type (float, signed, 2 channels, > 4 channels) throws
// std::invalid_argument.
std::vector<std::uint8_t> encodePng(const cv::Mat& image);

}  // namespace terragrid
