// encodePng, our PNG writer over libdeflate: every image type the callers pass (gray8, gray16,
// BGR, BGRA; odd widths, one-pixel images) decoded by two independent decoders (OpenCV's libpng
// and a PNG reader here over zlib's inflate) gives back every pixel; the header says the same
// colour type and bit depth as OpenCV's own imencode.
#include <gtest/gtest.h>
#include <zlib.h>

#include <cstring>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <stdexcept>

#include "png_encode.hpp"

namespace terragrid {
namespace {

std::uint32_t be32(const std::uint8_t* p) {
  return (std::uint32_t{p[0]} << 24) | (std::uint32_t{p[1]} << 16) | (std::uint32_t{p[2]} << 8) |
         p[3];
}

int paeth(int a, int b, int c) {
  const int p = a + b - c, pa = std::abs(p - a), pb = std::abs(p - b), pc = std::abs(p - c);
  return pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
}

// A small PNG reader independent of libpng and libdeflate: chunks with their CRCs (zlib's crc32),
// the IDATs inflated by zlib, the five row filters undone; samples back in OpenCV's order.
cv::Mat zlibDecode(const std::vector<std::uint8_t>& png) {
  EXPECT_GE(png.size(), 8u + 25u + 12u);
  std::size_t at = 8;
  std::uint32_t width = 0, height = 0;
  int bit_depth = 0, colour = -1;
  std::vector<std::uint8_t> idat;
  bool ended = false;
  while (at + 12 <= png.size() && !ended) {
    const std::uint32_t length = be32(&png[at]);
    EXPECT_LE(at + 12 + length, png.size());
    const std::uint8_t* type = &png[at + 4];
    const std::uint8_t* data = type + 4;
    EXPECT_EQ(be32(data + length), crc32(0, type, length + 4)) << std::string(type, type + 4);
    if (!std::memcmp(type, "IHDR", 4))
      width = be32(data), height = be32(data + 4), bit_depth = data[8], colour = data[9];
    else if (!std::memcmp(type, "IDAT", 4))
      idat.insert(idat.end(), data, data + length);
    else if (!std::memcmp(type, "IEND", 4))
      ended = true;
    at += 12 + length;
  }
  EXPECT_TRUE(ended);
  EXPECT_EQ(at, png.size());
  const int channels = colour == 0 ? 1 : colour == 2 ? 3 : colour == 6 ? 4 : 0;
  const int bytes = bit_depth / 8, bpp = channels * bytes;
  const std::size_t stride = static_cast<std::size_t>(width) * bpp;
  std::vector<std::uint8_t> raw((stride + 1) * height);
  uLongf raw_size = raw.size();
  EXPECT_EQ(uncompress(raw.data(), &raw_size, idat.data(), idat.size()), Z_OK);
  EXPECT_EQ(raw_size, raw.size());
  cv::Mat out(static_cast<int>(height), static_cast<int>(width),
              CV_MAKETYPE(bytes == 1 ? CV_8U : CV_16U, channels));
  std::vector<std::uint8_t> prev(stride, 0), cur(stride);
  for (std::uint32_t j = 0; j < height; ++j) {
    const std::uint8_t* line = &raw[j * (stride + 1)];
    for (std::size_t k = 0; k < stride; ++k) {
      const int a = k >= static_cast<std::size_t>(bpp) ? cur[k - bpp] : 0, b = prev[k],
                c = k >= static_cast<std::size_t>(bpp) ? prev[k - bpp] : 0;
      const int predictor[5] = {0, a, b, (a + b) / 2, paeth(a, b, c)};
      EXPECT_LE(line[0], 4);
      cur[k] = static_cast<std::uint8_t>(line[1 + k] + predictor[line[0] % 5]);
    }
    for (std::uint32_t i = 0; i < width; ++i)
      for (int ch = 0; ch < channels; ++ch) {
        const int dst = channels >= 3 && ch < 3 ? 2 - ch : ch;  // RGB(A) → BGR(A)
        const std::uint8_t* s = &cur[(i * channels + ch) * bytes];
        if (bytes == 1)
          out.ptr<std::uint8_t>(static_cast<int>(j))[i * channels + dst] = s[0];
        else
          out.ptr<std::uint16_t>(static_cast<int>(j))[i * channels + dst] =
              static_cast<std::uint16_t>((s[0] << 8) | s[1]);
      }
    prev = cur;
  }
  return out;
}

// Random samples with the runs of equal pixels and the unknown (zero) areas a tile has.
cv::Mat testImage(int rows, int cols, int type, std::mt19937& rng) {
  cv::Mat m(rows, cols, type);
  const int max = CV_MAT_DEPTH(type) == CV_8U ? 255 : 65535;
  std::uniform_int_distribution<int> sample(0, max), run(1, 9), kind(0, 3);
  const int n = cols * m.channels();
  for (int j = 0; j < rows; ++j)
    for (int k = 0; k < n;) {
      const int len = run(rng), what = kind(rng), v = sample(rng);
      for (int r = 0; r < len && k < n; ++r, ++k) {
        const int s = what == 0 ? 0 : what == 1 ? v : sample(rng);
        if (m.depth() == CV_8U)
          m.ptr<std::uint8_t>(j)[k] = static_cast<std::uint8_t>(s);
        else
          m.ptr<std::uint16_t>(j)[k] = static_cast<std::uint16_t>(s);
      }
    }
  return m;
}

bool samePixels(const cv::Mat& a, const cv::Mat& b) {
  if (a.type() != b.type() || a.size() != b.size()) return false;
  for (int j = 0; j < a.rows; ++j)
    if (std::memcmp(a.ptr(j), b.ptr(j), a.cols * a.elemSize()) != 0) return false;
  return true;
}

TEST(PngEncode, EveryCallersImageTypeDecodesToTheSamePixelsInTwoDecoders) {
  std::mt19937 rng(12);
  const int types[] = {CV_8UC1, CV_16UC1, CV_8UC3, CV_8UC4, CV_16UC3, CV_16UC4};
  const cv::Size sizes[] = {{256, 256}, {1, 1}, {257, 3}, {3, 255}, {511, 17}};
  for (const int type : types)
    for (const cv::Size size : sizes) {
      SCOPED_TRACE("type " + std::to_string(type) + " " + std::to_string(size.width) + " x " +
                   std::to_string(size.height));
      const cv::Mat image = testImage(size.height, size.width, type, rng);
      const std::vector<std::uint8_t> png = encodePng(image);
      const cv::Mat by_libpng = cv::imdecode(png, cv::IMREAD_UNCHANGED);
      EXPECT_TRUE(samePixels(image, by_libpng));
      EXPECT_TRUE(samePixels(image, zlibDecode(png)));
      // IHDR's width, height, bit depth, colour type, compression, filter and interlace method
      // as OpenCV's encoder writes them.
      std::vector<std::uint8_t> theirs;
      ASSERT_TRUE(cv::imencode(".png", image, theirs));
      EXPECT_EQ(std::vector<std::uint8_t>(png.begin() + 8, png.begin() + 33),
                std::vector<std::uint8_t>(theirs.begin() + 8, theirs.begin() + 33));
    }
}

TEST(PngEncode, AViewIntoALargerImageEncodesOnlyItsPixels) {
  std::mt19937 rng(5);
  const cv::Mat big = testImage(40, 50, CV_8UC4, rng);
  const cv::Mat view = big(cv::Rect(3, 7, 33, 21));  // rows not contiguous
  ASSERT_FALSE(view.isContinuous());
  EXPECT_TRUE(samePixels(view, cv::imdecode(encodePng(view), cv::IMREAD_UNCHANGED)));
  EXPECT_TRUE(samePixels(view, zlibDecode(encodePng(view))));
}

TEST(PngEncode, ImagesThatPngCannotHoldAsCallersMeanAreRefused) {
  EXPECT_THROW(encodePng(cv::Mat()), std::invalid_argument);
  EXPECT_THROW(encodePng(cv::Mat(4, 4, CV_32FC1, cv::Scalar(1))), std::invalid_argument);
  EXPECT_THROW(encodePng(cv::Mat(4, 4, CV_8SC1, cv::Scalar(1))), std::invalid_argument);
  EXPECT_THROW(encodePng(cv::Mat(4, 4, CV_8UC2, cv::Scalar(1))), std::invalid_argument);
}

}  // namespace
}  // namespace terragrid
