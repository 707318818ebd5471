// A stored obstacle region's .ot bytes, walked for the leaves of a key box without building a
// tree (core/src/mapping/ot_leaf_reader.cpp): the store file is outside our control (a disk
// error, a hand-edited or foreign database), so any bytes either give leaves inside the box at a
// valid depth or throw std::invalid_argument; nothing reads outside the input.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <stdexcept>
#include <string>

#include "mapping/ot_leaf_reader.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  // The first 12 bytes (when there are more) are the box's two corners, the rest the file.
  octomap::OcTreeKey lo(32000, 32000, 32000), hi(33535, 33535, 33535);
  if (size > 12) {
    for (int a = 0; a < 3; ++a) {
      lo[a] = static_cast<octomap::key_type>(data[2 * a] | data[2 * a + 1] << 8);
      hi[a] = static_cast<octomap::key_type>(data[6 + 2 * a] | data[7 + 2 * a] << 8);
    }
    data += 12;
    size -= 12;
  }
  const std::string ot(reinterpret_cast<const char*>(data), size);
  std::size_t leaves = 0;
  try {
    terragrid::forEachOtLeafInBox(ot, 0.2, lo, hi,
                                  [&](const octomap::OcTreeKey&, unsigned depth, float) {
                                    if (depth > 16) std::abort();
                                    // Every node is 5 bytes of the input: more leaves than that is
                                    // a read past its end.
                                    if (++leaves > size / 5) std::abort();
                                  });
  } catch (const std::invalid_argument&) {
  }
  return 0;
}
