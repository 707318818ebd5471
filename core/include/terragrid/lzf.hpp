#pragma once
// LZF decompression (Marc Lehmann's liblzf format), the codec of PCD's binary_compressed data.
// Written here rather than taken from PCL so that a PCD body is read with every length checked
// and without PCL (see pcd_reader.hpp).
#include <cstddef>
#include <cstdint>
#include <span>

namespace terragrid {

// Decompresses `in` into `out`, which must be exactly the expected decompressed size. Returns
// true only if the stream is well-formed, never reads or writes outside the two spans, and fills
// `out` exactly (no byte short, none over).
bool lzfDecompress(std::span<const std::uint8_t> in, std::span<std::uint8_t> out);

}  // namespace terragrid
