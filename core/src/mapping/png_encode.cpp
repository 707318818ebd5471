#include "png_encode.hpp"

#include <opencv2/imgcodecs.hpp>

namespace terragrid {

std::vector<std::uint8_t> encodePng(const cv::Mat& image) {
  std::vector<std::uint8_t> png;
  // No parameters on purpose: OpenCV's own speed setting (one Sub filter for every row, zlib
  // level 1, Z_RLE). Asking for IMWRITE_PNG_COMPRESSION 1 instead turns that off and libpng tries
  // all five filters on every row: 2-3x the CPU for larger files (a 256 x 256 terrain tile
  // 2.7 ms / 33.0 KB vs 1.1 ms / 31.2 KB; docs/benchmarks.md).
  cv::imencode(".png", image, png);
  return png;
}

}  // namespace terragrid
