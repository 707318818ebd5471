#pragma once
// Limits shared by the fuzz targets and scripts/fuzz.sh: the body limit the decoders are given
// (the fuzz stand-in for server.max_body_bytes). fuzz.sh runs libFuzzer with inputs up to
// kFuzzMaxInput bytes and -malloc_limit_mb=16, a small multiple of this limit: a decoder that
// allocates from a header's numbers rather than from the bytes it has fails the run.
#include <cstddef>

namespace terragrid::fuzz {

inline constexpr std::size_t kFuzzBodyLimit = 1u << 20;  // 1 MiB
inline constexpr std::size_t kFuzzMaxInput = 1u << 16;   // libFuzzer -max_len

}  // namespace terragrid::fuzz
