// PNG encode time and size per tile: our writer (encodePng, libdeflate) against OpenCV's imencode
// (libpng, Sub, zlib level 1, Z_RLE) on real tiles, alternated per tile; the pixels of both are
// decoded back and compared. Usage: bench_png_encode [--rounds N] TILE.png ...
// (the tiles as the server answered them, e.g. fetched with curl from a driven store).
#include <algorithm>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <fstream>
#include <iterator>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "png_encode.hpp"

namespace {

// The thread's CPU time: on a machine others load, the wall time mostly measures the wait for a
// core.
double nowMs() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return 1e3 * static_cast<double>(t.tv_sec) + 1e-6 * static_cast<double>(t.tv_nsec);
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0.0 : v[v.size() / 2];
}

bool samePixels(const cv::Mat& a, const cv::Mat& b) {
  if (a.type() != b.type() || a.size() != b.size()) return false;
  for (int j = 0; j < a.rows; ++j)
    if (std::memcmp(a.ptr(j), b.ptr(j), a.cols * a.elemSize()) != 0) return false;
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  int rounds = 5;
  std::vector<cv::Mat> tiles;
  for (int i = 1; i < argc; ++i) {
    if (std::string(argv[i]) == "--rounds" && i + 1 < argc) {
      rounds = std::max(1, std::atoi(argv[++i]));
      continue;
    }
    std::ifstream in(argv[i], std::ios::binary);
    const std::vector<std::uint8_t> bytes((std::istreambuf_iterator<char>(in)), {});
    cv::Mat m = cv::imdecode(bytes, cv::IMREAD_UNCHANGED);
    if (m.empty()) {
      std::fprintf(stderr, "not a PNG: %s\n", argv[i]);
      return 2;
    }
    tiles.push_back(m);
  }
  if (tiles.empty()) {
    std::fprintf(stderr, "usage: bench_png_encode [--rounds N] TILE.png ...\n");
    return 2;
  }
  std::vector<double> ours_ms, theirs_ms;
  double ours_bytes = 0, theirs_bytes = 0;
  int mismatches = 0;
  for (int r = 0; r < rounds; ++r)
    for (const cv::Mat& tile : tiles) {
      std::vector<std::uint8_t> theirs, ours;
      const bool ours_first = (r % 2) == 0;  // alternate which encoder runs first
      for (int pass = 0; pass < 2; ++pass) {
        const bool run_ours = (pass == 0) == ours_first;
        const double t0 = nowMs();
        if (run_ours)
          ours = terragrid::encodePng(tile);
        else
          cv::imencode(".png", tile, theirs);
        (run_ours ? ours_ms : theirs_ms).push_back(nowMs() - t0);
      }
      if (r == 0) {
        ours_bytes += static_cast<double>(ours.size());
        theirs_bytes += static_cast<double>(theirs.size());
        mismatches += !samePixels(tile, cv::imdecode(ours, cv::IMREAD_UNCHANGED));
      }
    }
  const double n = static_cast<double>(tiles.size());
  std::printf("tiles %zu, rounds %d, pixel mismatches %d\n", tiles.size(), rounds, mismatches);
  std::printf("imencode (libpng): median %.3f ms thread CPU per tile, mean %.1f KB\n",
              median(theirs_ms), theirs_bytes / n / 1024.0);
  std::printf("encodePng (libdeflate): median %.3f ms thread CPU per tile, mean %.1f KB\n",
              median(ours_ms), ours_bytes / n / 1024.0);
  return mismatches == 0 ? 0 : 1;
}
