#include "terragrid/png_chunks.hpp"

#include <libdeflate.h>

#include <cstring>
#include <stdexcept>

namespace terragrid {
namespace {

constexpr std::uint8_t kSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};

void putBigEndian(std::vector<std::uint8_t>& out, std::uint32_t v) {
  for (int shift = 24; shift >= 0; shift -= 8) out.push_back(static_cast<std::uint8_t>(v >> shift));
}

void appendChunk(std::vector<std::uint8_t>& out, const char type[4],
                 const std::vector<std::uint8_t>& data) {
  putBigEndian(out, static_cast<std::uint32_t>(data.size()));
  const std::size_t start = out.size();
  out.insert(out.end(), type, type + 4);
  out.insert(out.end(), data.begin(), data.end());
  // The CRC-32 of the PNG specification over type and data, as png_encode.cpp writes it.
  putBigEndian(out, libdeflate_crc32(0, out.data() + start, out.size() - start));
}

}  // namespace

std::vector<std::uint8_t> withPngChunks(const std::vector<std::uint8_t>& png,
                                        bool with_transparent_gray, std::uint16_t transparent_gray,
                                        const std::vector<PngText>& text) {
  // Signature (8), then IHDR: length 13, "IHDR", 13 bytes, CRC.
  constexpr std::size_t kIhdrEnd = 8 + 4 + 4 + 13 + 4;
  if (png.size() < kIhdrEnd || std::memcmp(png.data(), kSignature, 8) != 0 ||
      std::memcmp(png.data() + 12, "IHDR", 4) != 0) {
    throw std::invalid_argument("not a PNG with an IHDR chunk first");
  }
  const std::uint8_t colour_type = png[8 + 8 + 9];
  std::vector<std::uint8_t> out(png.begin(), png.begin() + kIhdrEnd);
  out.reserve(png.size() + 64 + 32 * text.size());
  if (with_transparent_gray) {
    if (colour_type != 0) throw std::invalid_argument("tRNS with a gray value needs colour type 0");
    appendChunk(out, "tRNS",
                {static_cast<std::uint8_t>(transparent_gray >> 8),
                 static_cast<std::uint8_t>(transparent_gray & 0xff)});
  }
  for (const PngText& t : text) {
    if (t.key.empty() || t.key.size() > 79 || t.key.find('\0') != std::string::npos)
      throw std::invalid_argument("PNG text key must be 1-79 characters without NUL");
    std::vector<std::uint8_t> data(t.key.begin(), t.key.end());
    data.push_back(0);
    data.insert(data.end(), t.value.begin(), t.value.end());
    appendChunk(out, "tEXt", data);
  }
  out.insert(out.end(), png.begin() + kIhdrEnd, png.end());
  return out;
}

}  // namespace terragrid
