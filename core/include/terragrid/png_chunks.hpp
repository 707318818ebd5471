#pragma once
// PNG ancillary chunks that GIS readers understand, added to an encoded PNG (OpenCV writes
// none): tRNS on a grayscale image makes one sample value transparent, which GDAL reports as the
// band's NoData value and PIL as `info["transparency"]`; tEXt chunks carry key/value metadata
// (GDAL lists them under "Metadata", PIL in `info`).
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

namespace terragrid {

struct PngText {
  std::string key;  // 1–79 Latin-1 characters, no NUL
  std::string value;
};

// `png` with a tRNS chunk for the gray sample `transparent_gray` (only for grayscale images,
// colour type 0) when `with_transparent_gray`, and one tEXt chunk per entry, all right after
// IHDR, so readers that stop at the image data still see them. Throws std::invalid_argument on
// a buffer that does not start with a PNG signature and IHDR.
std::vector<std::uint8_t> withPngChunks(const std::vector<std::uint8_t>& png,
                                        bool with_transparent_gray, std::uint16_t transparent_gray,
                                        const std::vector<PngText>& text);

}  // namespace terragrid
