#include "png_encode.hpp"

#include <libdeflate.h>

#include <cstring>
#include <memory>
#include <stdexcept>

namespace terragrid {

namespace {

// zlib level of the one IDAT. Measured on real tiles (docs/benchmarks.md, "our PNG writer over
// libdeflate"): level 1 is the fastest; level 2 saves 5 % of the bytes for 22 % more CPU.
constexpr int kDeflateLevel = 1;

struct CompressorFree {
  void operator()(libdeflate_compressor* c) const { libdeflate_free_compressor(c); }
};

// One compressor per thread: libdeflate allocates its tables (hundreds of KB at the higher levels)
// per compressor, so a compressor per tile would be an allocation storm under many readers.
libdeflate_compressor* threadCompressor() {
  thread_local std::unique_ptr<libdeflate_compressor, CompressorFree> compressor(
      libdeflate_alloc_compressor(kDeflateLevel));
  if (!compressor) throw std::bad_alloc();
  return compressor.get();
}

void putU32(std::uint8_t* at, std::uint32_t v) {
  at[0] = static_cast<std::uint8_t>(v >> 24), at[1] = static_cast<std::uint8_t>(v >> 16);
  at[2] = static_cast<std::uint8_t>(v >> 8), at[3] = static_cast<std::uint8_t>(v);
}

// A chunk at `chunk` whose type and `length` bytes of data are written: its length field and
// the CRC of type and data behind the data. Returns the offset after the chunk.
std::size_t closeChunk(std::uint8_t* chunk, std::size_t length) {
  putU32(chunk, static_cast<std::uint32_t>(length));
  putU32(chunk + 8 + length, libdeflate_crc32(0, chunk + 4, length + 4));
  return 12 + length;
}

// One row in PNG sample order (RGB(A) instead of OpenCV's BGR(A), 16-bit big-endian), written
// behind the Sub filter's byte: each byte minus the byte of the same sample one pixel to the left.
// Sub, as libpng under OpenCV's speed setting: the tiles' runs of equal pixels become zero runs.
void filterRowSub(const cv::Mat& image, int row, int channels, int bytes_per_sample,
                  std::uint8_t* raw, std::uint8_t* out) {
  const int width = image.cols;
  const int pixel_bytes = channels * bytes_per_sample;
  if (bytes_per_sample == 1) {
    const std::uint8_t* src = image.ptr<std::uint8_t>(row);
    if (channels == 1) {
      std::memcpy(raw, src, static_cast<std::size_t>(width));
    } else {
      for (int i = 0; i < width; ++i) {
        const std::uint8_t* s = src + static_cast<std::size_t>(i) * channels;
        std::uint8_t* d = raw + static_cast<std::size_t>(i) * channels;
        d[0] = s[2], d[1] = s[1], d[2] = s[0];
        if (channels == 4) d[3] = s[3];
      }
    }
  } else {
    const std::uint16_t* src = image.ptr<std::uint16_t>(row);
    static constexpr int kOrder[4] = {2, 1, 0, 3};  // BGR(A) → RGB(A); gray stays
    for (int i = 0; i < width; ++i)
      for (int c = 0; c < channels; ++c) {
        const std::uint16_t v =
            src[static_cast<std::size_t>(i) * channels + (channels == 1 ? 0 : kOrder[c])];
        std::uint8_t* d = raw + (static_cast<std::size_t>(i) * channels + c) * 2;
        d[0] = static_cast<std::uint8_t>(v >> 8), d[1] = static_cast<std::uint8_t>(v);
      }
  }
  const std::size_t n = static_cast<std::size_t>(width) * pixel_bytes;
  out[0] = 1;  // filter type Sub
  std::memcpy(out + 1, raw, static_cast<std::size_t>(pixel_bytes));
  for (std::size_t k = pixel_bytes; k < n; ++k)
    out[1 + k] = static_cast<std::uint8_t>(raw[k] - raw[k - pixel_bytes]);
}

}  // namespace

std::vector<std::uint8_t> encodePng(const cv::Mat& image) {
  const int depth = image.depth(), channels = image.channels();
  if ((depth != CV_8U && depth != CV_16U) || (channels != 1 && channels != 3 && channels != 4) ||
      image.dims != 2 || image.empty())
    throw std::invalid_argument("encodePng: needs a non-empty 8/16-bit gray, BGR or BGRA image");
  const int bytes_per_sample = depth == CV_8U ? 1 : 2;
  const std::size_t row_bytes = static_cast<std::size_t>(image.cols) * channels * bytes_per_sample;
  const std::size_t filtered_bytes = (row_bytes + 1) * static_cast<std::size_t>(image.rows);

  thread_local std::vector<std::uint8_t> raw, filtered;
  raw.resize(row_bytes);
  filtered.resize(filtered_bytes);
  for (int j = 0; j < image.rows; ++j)
    filterRowSub(image, j, channels, bytes_per_sample, raw.data(),
                 filtered.data() + static_cast<std::size_t>(j) * (row_bytes + 1));

  libdeflate_compressor* compressor = threadCompressor();
  const std::size_t bound = libdeflate_zlib_compress_bound(compressor, filtered_bytes);
  // Signature, IHDR (13 bytes of data), IDAT, IEND; written in place into a buffer kept per
  // thread, then copied out at its size: a buffer of the bound (~260 KiB for a 256 x 256 RGBA
  // tile, ~30 KiB of it used) made and zeroed per tile was 64 page faults of a far tile's encode
  // whenever the allocator had given its pages back, and the answer (kept in stored_tile_cache)
  // held the whole bound.
  thread_local std::vector<std::uint8_t> work;
  work.resize(8 + 25 + 12 + bound + 12);
  std::uint8_t* at = work.data();
  static constexpr std::uint8_t kSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  std::memcpy(at, kSignature, 8);
  at += 8;

  std::memcpy(at + 4, "IHDR", 4);
  putU32(at + 8, static_cast<std::uint32_t>(image.cols));
  putU32(at + 12, static_cast<std::uint32_t>(image.rows));
  static constexpr std::uint8_t kColourType[5] = {0, 0, 0, 2, 6};  // gray, -, -, RGB, RGBA
  at[16] = static_cast<std::uint8_t>(8 * bytes_per_sample);
  at[17] = kColourType[channels];
  at[18] = at[19] = at[20] = 0;  // deflate, adaptive filtering, no interlace
  at += closeChunk(at, 13);

  std::memcpy(at + 4, "IDAT", 4);
  const std::size_t written =
      libdeflate_zlib_compress(compressor, filtered.data(), filtered_bytes, at + 8, bound);
  if (written == 0) throw std::runtime_error("encodePng: libdeflate could not compress the rows");
  at += closeChunk(at, written);

  std::memcpy(at + 4, "IEND", 4);
  at += closeChunk(at, 0);
  return std::vector<std::uint8_t>(work.data(), at);
}

}  // namespace terragrid
