#pragma once
// RandomStream: the per-revolution source of the sensor's random draws (dropouts, range noise,
// intensity noise). xoshiro256++ (Blackman & Vigna), seeded through splitmix64 from one draw
// of the caller's generator, so a drive stays one reproducible sequence of seeds while the
// ~500,000 draws of a revolution cost a few cycles each (std::mt19937_64 with the standard
// distributions was ~6 % of a scan). Same seed, same numbers, on any platform.
#include <cmath>
#include <cstdint>

namespace terragrid::sim {

class RandomStream {
 public:
  explicit RandomStream(std::uint64_t seed) {
    for (std::uint64_t& w : s_) {  // splitmix64
      seed += 0x9E3779B97F4A7C15ull;
      std::uint64_t z = seed;
      z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
      z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
      w = z ^ (z >> 31);
    }
  }

  std::uint64_t next() {
    const std::uint64_t result = rotl(s_[0] + s_[3], 23) + s_[0];
    const std::uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = rotl(s_[3], 45);
    return result;
  }

  // Uniform in [0, 1), 53 random bits.
  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }

  // Standard normal (Marsaglia's polar method; the second value of a pair is kept for the
  // next call).
  double gaussian() {
    if (has_spare_) {
      has_spare_ = false;
      return spare_;
    }
    double u, v, s;
    do {
      u = 2.0 * uniform() - 1.0;
      v = 2.0 * uniform() - 1.0;
      s = u * u + v * v;
    } while (s >= 1.0 || s == 0.0);
    const double m = std::sqrt(-2.0 * std::log(s) / s);
    spare_ = v * m;
    has_spare_ = true;
    return u * m;
  }

  // A cheap near-normal with unit variance: three 21-bit uniforms of one draw, summed and
  // centred (variance 3/12 each), scaled by 2.
  double nearNormal() {
    const std::uint64_t r = next();
    constexpr double k = 0x1.0p-21;
    const double sum = static_cast<double>(r & 0x1FFFFF) * k +
                       static_cast<double>((r >> 21) & 0x1FFFFF) * k +
                       static_cast<double>((r >> 42) & 0x1FFFFF) * k;
    return 2.0 * (sum - 1.5);
  }

 private:
  static std::uint64_t rotl(std::uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  std::uint64_t s_[4];
  double spare_ = 0.0;
  bool has_spare_ = false;
};

}  // namespace terragrid::sim
