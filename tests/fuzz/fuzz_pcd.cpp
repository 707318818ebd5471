// PCD bodies (POST /scans?format=pcd): header, ASCII, binary and binary_compressed (LZF) data.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <span>

#include "fuzz_limits.hpp"
#include "terragrid/pcd_reader.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  terragrid::PointCloud cloud;
  const auto error = terragrid::decodePcd({data, size}, cloud, terragrid::fuzz::kFuzzBodyLimit);
  if (error) {
    if (cloud.size() != 0 || error->message.empty()) std::abort();
    return 0;
  }
  // A decoded cloud: as many points as the header says, rings for all or none.
  terragrid::PcdHeader header;
  if (terragrid::readPcdHeader({data, size}, header)) std::abort();
  if (cloud.size() != header.points || cloud.size() == 0) std::abort();
  if (cloud.hasRings() && cloud.rings.size() != cloud.size()) std::abort();
  return 0;
}
