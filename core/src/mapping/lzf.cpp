#include "terragrid/lzf.hpp"

namespace terragrid {

// The stream is a sequence of tokens, each starting with a control byte c:
// - c < 32: a literal run of c + 1 bytes follows;
// - else: a back reference of length (c >> 5) + 2 (when c >> 5 is 7, one more byte adds to the
//   length) at distance ((c & 31) << 8) + next byte + 1 behind the output position.
// Every length and distance is checked against both buffers before it is used.
bool lzfDecompress(std::span<const std::uint8_t> in, std::span<std::uint8_t> out) {
  std::size_t ip = 0, op = 0;
  const std::size_t in_size = in.size(), out_size = out.size();
  while (ip < in_size) {
    const unsigned ctrl = in[ip++];
    if (ctrl < 32) {
      const std::size_t run = ctrl + 1;
      if (run > in_size - ip || run > out_size - op) return false;
      for (std::size_t i = 0; i < run; ++i) out[op + i] = in[ip + i];
      ip += run;
      op += run;
      continue;
    }
    std::size_t length = ctrl >> 5;
    if (ip >= in_size) return false;
    if (length == 7) {
      length += in[ip++];
      if (ip >= in_size) return false;
    }
    const std::size_t distance = ((static_cast<std::size_t>(ctrl & 31) << 8) | in[ip++]) + 1;
    length += 2;
    if (distance > op || length > out_size - op) return false;
    // Byte by byte: a reference may overlap the bytes it produces (runs).
    for (std::size_t i = 0; i < length; ++i, ++op) out[op] = out[op - distance];
  }
  return op == out_size;
}

}  // namespace terragrid
