#pragma once
// PCD scan bodies (POST /scans?format=pcd), read without PCL. Every length in the header is
// checked against the body before anything is allocated: the fields, sizes, types and counts,
// WIDTH × HEIGHT = POINTS, the data kind, the body length the header implies (after the data only
// zero bytes may follow: PCL pads the files it writes to whole pages) and, for
// binary_compressed, both sizes of the LZF block (the decompressed size also against a limit the
// caller gives). A malformed ASCII point is an error, never a made-up point. Nothing is printed.
// Compatibility: what PCL's PCDWriter writes (ASCII, binary, binary_compressed; padding fields
// "_"; integer and float fields of 1, 2, 4 or 8 bytes) reads the same (tests/server/
// test_pcd_reader.cpp writes with PCL and reads back).
#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "terragrid/point_cloud.hpp"

namespace terragrid {

enum class PcdData { kAscii, kBinary, kBinaryCompressed };

struct PcdField {
  std::string name;
  char type = 'F';         // 'F' float, 'I' signed, 'U' unsigned integer
  std::size_t size = 4;    // bytes of one element: 1, 2, 4 or 8
  std::size_t count = 1;   // elements
  std::size_t offset = 0;  // within a binary record
};

struct PcdHeader {
  std::vector<PcdField> fields;
  std::size_t point_step = 0;  // bytes of one binary record (sum of size × count)
  std::uint64_t width = 0;
  std::uint64_t height = 1;
  std::uint64_t points = 0;  // = width × height
  PcdData data = PcdData::kAscii;
  std::size_t data_offset = 0;  // first byte after the DATA line
};

struct PcdError {
  bool too_large = false;  // the decompressed data would exceed the caller's limit (413)
  std::string message;
};

// Limits of a header that this reader accepts (anything above is an error, not an allocation).
inline constexpr std::size_t kPcdMaxFields = 256;
inline constexpr std::size_t kPcdMaxPointStep = 1u << 16;

// Parses and checks the header (everything up to and including the DATA line).
std::optional<PcdError> readPcdHeader(std::span<const std::uint8_t> body, PcdHeader& header);

// Decodes a whole PCD body into `cloud`: float-able fields x, y, z required, `intensity` and
// `ring` (a whole number in 0…65535) used when present. `max_decoded_bytes` bounds the
// decompressed size of binary_compressed data. On an error `cloud` is left empty.
std::optional<PcdError> decodePcd(std::span<const std::uint8_t> body, PointCloud& cloud,
                                  std::size_t max_decoded_bytes);

}  // namespace terragrid
