// The reach's sweeps (cone_sweeps.cpp) on a small grid whose rows are alike: a seeded ground,
// a cell the reach walks into, a long gap of unseen cells and a top 1.3 m up behind it; the gap
// in no shadow, or in a shadow whose ray and far ground say a dock top's or a slope's.
#include <gtest/gtest.h>

#include <algorithm>
#include <cfloat>
#include <cstdint>
#include <cstring>
#include <random>
#include <vector>

#include "cone_sweeps.hpp"  // core/src: internal to terragrid_core
#include "ray_shadows.hpp"

namespace terragrid {
namespace {

constexpr int kN = 16;
constexpr int kEntry = 2;  // the cell between the seeded ground and the gap
constexpr int kTop = 14;   // the top's cells, after 11 unseen ones

// Heights of the shadows' codes in these grids: code 150 is 0 m.
constexpr float kShadowBase = -6.f;
std::uint16_t shadowCode(float over, float far_ground) {
  const auto code = [](float z) {
    return static_cast<std::uint16_t>((z - kShadowBase) / RayShadows::kStep + 0.5f);
  };
  return static_cast<std::uint16_t>(code(over) << 8 | code(far_ground));
}

// The gap's cells' shadow: none, or the lowest ray over them at `over` ending on `far_ground`.
struct GapShadow {
  bool cast = false;
  float over = 0.f, far_ground = 0.f;
};

// The reach at the top after the row and column sweeps, with the entry cell a wall or not.
float reachAtTop(bool entry_wall, GapShadow gap_shadow = {}) {
  const std::size_t cells = static_cast<std::size_t>(kN) * kN;
  std::vector<float> low(cells, FLT_MAX), height(cells, 0.f), confidence(cells, 0.f);
  std::vector<std::uint8_t> wall(cells, 0);
  std::vector<std::uint16_t> shadow(cells, RayShadows::kNoShadow);
  std::vector<int> row_offset(kN);
  for (int r = 0; r < kN; ++r) {
    row_offset[static_cast<std::size_t>(r)] = r * kN;
    if (gap_shadow.cast) {
      std::fill(shadow.begin() + r * kN + kEntry + 1, shadow.begin() + r * kN + kTop,
                shadowCode(gap_shadow.over, gap_shadow.far_ground));
    }
    float* row = low.data() + r * kN;
    row[0] = row[1] = row[kEntry] = 0.f;
    row[kTop] = 1.3f;
    confidence[static_cast<std::size_t>(r * kN)] = 1.f;  // confident old ground at column 0
    wall[static_cast<std::size_t>(r * kN + kEntry)] = entry_wall ? 1 : 0;
  }
  ConeSweepInput in;
  in.n = kN;
  in.low = low.data();
  in.height = height.data();
  in.confidence = confidence.data();
  in.row_offset = row_offset.data();
  in.rise = 0.1f;
  in.accept = 0.4f;
  in.confident = 0.5f;
  in.base_z = FLT_MAX;  // no seed under the vehicle
  in.gap_rise = 0.4f;
  in.gap_cells = 5.f;
  in.trend_noise = 0.f;
  in.wall = wall.data();
  in.shadow = shadow.data();
  in.shadow_base = kShadowBase;
  in.shadow_step = RayShadows::kStep;
  in.shadow_over = 0.7f;
  const std::size_t floats = coneArrayFloats(kN);
  std::vector<float> cone(floats), reach(floats), trend(floats), gap(floats),
      scratch(coneRowScratch(kN, kConeBlockGroups)), pure(kN);
  std::vector<std::uint64_t> active(kN * coneActiveWords(kN));
  std::vector<std::int32_t> first_seen(coneChunks(kN));
  coneRowSweeps(in, 0, kN, cone.data(), reach.data(), trend.data(), gap.data(), scratch.data(),
                active.data(), first_seen.data(), kConeBlockGroups);
  coneColumnSweeps(in, 0, kN, cone.data(), reach.data(), trend.data(), gap.data(), pure.data(),
                   active.data(), first_seen.data(), 1);
  return reach[static_cast<std::size_t>(3 * kN + kTop)];
}

// Past gap_cells the reach rises at the slope limit (a slope's path that failed to climb), so
// the top is reached from compact ground: 11 cells at 0.1 m, then the top at the step: 1.1 + 0.1 m.
TEST(ConeSweeps, ALongGapAfterCompactGroundRisesAtTheSlopeLimit) {
  EXPECT_NEAR(reachAtTop(false), 1.2f, 1e-5f);
}

// Entered over a wall (the entry cell's points spread like an object's side), the gap rises only
// by its allowance: the top 1.3 m up stays above the reach, which stays level under it.
TEST(ConeSweeps, AGapEnteredOverAWallRisesOnlyByItsAllowance) {
  EXPECT_NEAR(reachAtTop(true), 0.4f, 1e-5f);
}

// A dock top seen from just above it: the gap before it lies in the shadow of its far edge, the
// lowest ray over the gap 1.3 m up (more than shadow_over above the path's ground at 0) and
// ending on ground at 0 (within gap_rise of it). The gap takes no long-gap rise: it follows its
// trend (level) at most gap_rise above it, and the top stays above the reach.
TEST(ConeSweeps, AGapInADockTopsShadowTakesNoLongGapRise) {
  EXPECT_NEAR(reachAtTop(false, {true, 1.3f, 0.f}), 0.4f, 1e-5f);
}

// A slope's gap: its ray ends on the rising ground beyond, higher than the path's ground +
// gap_rise; a crest's: its ray passes just above the ground the path walked (within
// shadow_over). Both keep the long-gap rise, as without a shadow.
TEST(ConeSweeps, ASlopesOrACrestsGapKeepsTheLongGapRise) {
  EXPECT_NEAR(reachAtTop(false, {true, 1.5f, 1.3f}), 1.2f, 1e-5f);
  EXPECT_NEAR(reachAtTop(false, {true, 0.5f, 0.f}), 1.2f, 1e-5f);
}

// The four sweeps one cell at a time, as cone_sweeps.hpp states them: rows both ways (the cone's
// seed the lower of the low point and confident old terrain, then the base height into the reach
// of the cell under the vehicle), then columns both ways, the cone the lower of its own and the
// reach. The vector sweeps must give these floats bit for bit.
struct ScalarSweeps {
  struct State {
    float r, t, k;
  };
  const ConeSweepInput& in;
  static float minOf(float a, float b) { return b < a ? b : a; }
  static float maxOf(float a, float b) { return a < b ? b : a; }
  // A marked gap (trend below −1.5, see reachFrom) follows its trend −2 − t, also past
  // gap_cells.
  float gapRise(float k, float t) const {
    if (t < -1.5f) return minOf(k * in.rise, k * (-2.f - t) + in.gap_rise);
    return t < 0.f ? minOf(k * in.rise, in.gap_rise)
                   : (k > in.gap_cells ? k * in.rise : minOf(k * in.rise, k * t + in.gap_rise));
  }
  float trendOf(float r, float a, float k) const {
    return minOf(maxOf((r - a) / (k + 1.f) - in.trend_noise, 0.f), in.rise);
  }
  State reachFrom(State p, float l, float w, std::uint16_t s, State c) const {
    const float anchor = p.r - gapRise(p.k, p.t);
    const float k_unseen = p.k + 1.f;
    // In a shadow cast from above the path onto ground within gap_rise of it the gap is marked.
    const float over = static_cast<float>(s >> 8) * in.shadow_step + in.shadow_base;
    const float far_ground = static_cast<float>(s & 255) * in.shadow_step + in.shadow_base;
    const bool shadow =
        l == FLT_MAX && far_ground <= anchor + in.gap_rise && over - anchor > in.shadow_over;
    const float t_unseen = shadow && p.t >= 0.f ? -2.f - p.t : p.t;
    const float r_unseen = anchor + gapRise(k_unseen, t_unseen);
    const float r_ground = minOf(l, p.r + in.rise);
    const bool unseen = l == FLT_MAX;
    const bool ground = l <= p.r + in.accept;
    const float cr = unseen ? r_unseen : (ground ? r_ground : p.r);
    const bool wall = !unseen && w > 0.5f;
    const float ct =
        unseen ? t_unseen : (ground ? (wall ? -1.f : trendOf(r_ground, anchor, p.k)) : p.t);
    const float ck = unseen ? k_unseen : (ground ? 0.f : p.k);
    const bool valid = p.r != FLT_MAX;
    const bool better = valid && cr < c.r;
    const bool stand = valid && !better && c.k == 0.f && c.r != FLT_MAX;
    return {better ? cr : c.r,
            better ? ct : ((stand && !wall) ? maxOf(c.t, trendOf(c.r, anchor, p.k)) : c.t),
            better ? ck : c.k};
  }
  void run(std::vector<float>& cone, std::vector<float>& reach) const {
    const int n = in.n;
    const std::size_t cells = static_cast<std::size_t>(n) * n;
    cone.assign(cells, 0.f);
    reach.assign(cells, 0.f);
    std::vector<float> trend(cells, 0.f), gap(cells, 0.f), own(cells, 0.f);
    auto at = [n](int r, int c) { return static_cast<std::size_t>(r) * n + c; };
    auto state = [&](std::size_t i) { return State{reach[i], trend[i], gap[i]}; };
    auto walk = [&](std::size_t to, std::size_t from) {
      cone[to] = minOf(cone[to], cone[from] + in.rise);
      const State s = reachFrom(state(from), in.low[to], in.wall[to], in.shadow[to], state(to));
      reach[to] = s.r;
      trend[to] = s.t;
      gap[to] = s.k;
    };
    for (int r = 0; r < n; ++r) {
      for (int c = 0; c < n; ++c) {
        const std::size_t o = static_cast<std::size_t>(in.row_offset[r] + (c + in.col0) % n);
        reach[at(r, c)] = in.confidence[o] > in.confident ? in.height[o] : FLT_MAX;
        cone[at(r, c)] = minOf(in.low[at(r, c)], reach[at(r, c)]);
      }
      if (r == n / 2 - 1) {
        float& seed = reach[at(r, n / 2 - 1)];
        seed = std::min(seed, in.base_z);
      }
      for (int c = 1; c < n; ++c) walk(at(r, c), at(r, c - 1));
      for (int c = n - 2; c >= 0; --c) walk(at(r, c), at(r, c + 1));
    }
    for (int r = 1; r < n; ++r) {
      for (int c = 0; c < n; ++c) walk(at(r, c), at(r - 1, c));
    }
    // Backward: the cone's own value goes on from row to row, what is kept is the lower of it
    // and the reach.
    for (int c = 0; c < n; ++c) {
      own[at(n - 1, c)] = cone[at(n - 1, c)];
      cone[at(n - 1, c)] = minOf(own[at(n - 1, c)], reach[at(n - 1, c)]);
    }
    for (int r = n - 2; r >= 0; --r) {
      for (int c = 0; c < n; ++c) {
        const std::size_t i = at(r, c);
        own[i] = minOf(cone[i], own[at(r + 1, c)] + in.rise);
        const State s =
            reachFrom(state(at(r + 1, c)), in.low[i], in.wall[i], in.shadow[i], state(i));
        reach[i] = s.r;
        trend[i] = s.t;
        gap[i] = s.k;
        cone[i] = minOf(own[i], s.r);
      }
    }
  }
};

// Grids of 3 (the vehicle's cell in column 0), 19, 37 and 45 cells (two row blocks, partial lane
// groups, scalar tail columns) with points, walls, unseen cells, confident old terrain in a
// shifted ring buffer, shadows, and a base height below the ground, swept in one part and in two
// (as on two threads): the cone and the reach equal the scalar sweeps' floats bit for bit. Dense
// grids (every chunk of eight cells active) and sparse ones of 45, 67, 130 and 533 cells (most
// chunks quiet: the short rule, sixteen-lane steps across a word's last chunk on 533; the test
// fails with a seed or a shadow left out of the active bits), and two with seeds so rare that
// most groups of eight rows hold none (the row sweeps' cone alone there, beside groups with a
// seed in the same sixteen-lane step; the test fails with the vehicle's cell left out of its
// group's seeds or an unreached group's reach written as anything but float max).
struct Density {
  int n;
  float seen, shadow, confident;
};
TEST(ConeSweeps, VectorSweepsGiveTheFloatsOfOneCellAtATime) {
  std::mt19937 random(13);
  std::uniform_real_distribution<float> unit(0.f, 1.f);
  const Density grids[] = {{3, 0.3f, 0.5f, 0.8f},        {19, 0.3f, 0.5f, 0.8f},
                           {37, 0.3f, 0.5f, 0.8f},       {45, 0.3f, 0.5f, 0.8f},
                           {45, 0.01f, 0.01f, 0.995f},   {67, 0.01f, 0.01f, 0.995f},
                           {130, 0.005f, 0.01f, 0.997f}, {533, 0.002f, 0.002f, 0.999f},
                           {130, 0.01f, 0.01f, 0.9999f}, {533, 0.002f, 0.002f, 0.99998f}};
  for (const Density& density : grids) {
    const int n = density.n;
    const std::size_t cells = static_cast<std::size_t>(n) * n;
    std::vector<float> low(cells), height(cells), confidence(cells);
    std::vector<std::uint8_t> wall(cells);
    std::vector<std::uint16_t> shadow(cells);
    std::vector<int> row_offset(static_cast<std::size_t>(n));
    for (int r = 0; r < n; ++r) row_offset[static_cast<std::size_t>(r)] = ((r + 5) % n) * n;
    for (std::size_t i = 0; i < cells; ++i) {
      const bool seen = unit(random) < density.seen;
      low[i] = seen ? 3.f * unit(random) - 1.f : FLT_MAX;
      wall[i] = seen && unit(random) < 0.3f ? 1 : 0;
      // Half the unseen cells in a shadow: the ray 0 … 2 m over ground −1 … 1 m (codes 125-200).
      shadow[i] = !seen && unit(random) < density.shadow
                      ? shadowCode(2.f * unit(random), 2.f * unit(random) - 1.f)
                      : RayShadows::kNoShadow;
      height[i] = 2.f * unit(random) - 1.f;
      confidence[i] = unit(random);
    }
    ConeSweepInput in;
    in.n = n;
    in.low = low.data();
    in.height = height.data();
    in.confidence = confidence.data();
    in.row_offset = row_offset.data();
    in.col0 = n / 3;
    in.rise = 0.12f;
    in.accept = 0.42f;
    in.confident = density.confident;
    in.base_z = -1.5f;  // below every low point: the cone's seed there must not take it
    in.gap_rise = 0.4f;
    in.gap_cells = 5.f;
    in.trend_noise = 0.03f;
    in.wall = wall.data();
    in.shadow = shadow.data();
    in.shadow_base = kShadowBase;
    in.shadow_step = RayShadows::kStep;
    in.shadow_over = 0.5f;
    std::vector<float> want_cone, want_reach;
    ScalarSweeps{in}.run(want_cone, want_reach);
    // The rows in one part and in two, in blocks of four groups of rows (two tasks'), six (one
    // task's) and one.
    for (const auto& [split, block_groups] : {std::pair{false, kConeBlockGroups},
                                              {true, kConeBlockGroups},
                                              {false, kConeMaxBlockGroups},
                                              {true, kConeMaxBlockGroups},
                                              {false, std::size_t{1}}}) {
      const std::size_t floats = coneArrayFloats(n);
      std::vector<float> cone(floats), reach(floats), trend(floats), gap(floats),
          scratch(coneRowScratch(n, block_groups)), pure(static_cast<std::size_t>(n));
      std::vector<std::uint64_t> active(static_cast<std::size_t>(n) * coneActiveWords(n), ~0ull);
      // The two parts' first rows near a low point, one after the other.
      const std::size_t chunks = coneChunks(n);
      std::vector<std::int32_t> first_seen(2 * chunks, -1);
      const std::size_t size = static_cast<std::size_t>(n);
      const std::size_t mid = split ? std::min<std::size_t>(kConeLaneRows * 2, size) : size;
      coneRowSweeps(in, 0, mid, cone.data(), reach.data(), trend.data(), gap.data(), scratch.data(),
                    active.data(), first_seen.data(), block_groups);
      coneRowSweeps(in, mid, size, cone.data(), reach.data(), trend.data(), gap.data(),
                    scratch.data(), active.data(), first_seen.data() + chunks, block_groups);
      // The column sweeps of the cells within two of a low point (from the seen bits), on a copy of
      // the row sweeps' output, then of every cell (without them).
      std::vector<float> near_cone = cone, near_reach = reach, near_trend = trend, near_gap = gap;
      coneColumnSweeps(in, 0, mid, near_cone.data(), near_reach.data(), near_trend.data(),
                       near_gap.data(), pure.data(), active.data(), first_seen.data(), 2);
      coneColumnSweeps(in, mid, size, near_cone.data(), near_reach.data(), near_trend.data(),
                       near_gap.data(), pure.data(), active.data(), first_seen.data(), 2);
      coneColumnSweeps(in, 0, mid, cone.data(), reach.data(), trend.data(), gap.data(), pure.data(),
                       active.data(), nullptr, 0);
      coneColumnSweeps(in, mid, size, cone.data(), reach.data(), trend.data(), gap.data(),
                       pure.data(), active.data(), nullptr, 0);
      // The active bits are those of the chunks that hold a low point, a shadow code other than
      // kNoShadow or a seed (confident old terrain, the cell under the vehicle), none more.
      const std::size_t words = coneActiveWords(n);
      std::vector<std::uint64_t> want_active(size * words, 0);
      for (std::size_t r = 0; r < size; ++r) {
        for (std::size_t c = 0; c < size; ++c) {
          const std::size_t i = r * size + c;
          const std::size_t ring = static_cast<std::size_t>(row_offset[r]) +
                                   (c + static_cast<std::size_t>(in.col0)) % size;
          const bool vehicle = r == size / 2 - 1 && c == size / 2 - 1;
          if (low[i] != FLT_MAX || shadow[i] != RayShadows::kNoShadow ||
              confidence[ring] > density.confident || vehicle) {
            const std::size_t j = c / kConeChunkCells;
            want_active[r * words + j / 64] |= std::uint64_t{1} << (j % 64);
          }
        }
      }
      EXPECT_EQ(active, want_active) << "active bits, N = " << n << ", groups " << block_groups;
      // Each part's first row per chunk with a low point within two columns of its cells, N where
      // none (the test fails with the right neighbours' edge cells left out of markActive).
      std::vector<std::int32_t> want_first(2 * chunks, n);
      for (std::size_t r = size; r-- > 0;) {
        for (std::size_t c = 0; c < size; ++c) {
          if (low[r * size + c] == FLT_MAX) continue;
          for (std::size_t d = c < 2 ? 0 : c - 2; d <= std::min(c + 2, size - 1); ++d) {
            want_first[(r < mid ? 0 : chunks) + d / kConeChunkCells] = static_cast<std::int32_t>(r);
          }
        }
      }
      EXPECT_EQ(first_seen, want_first)
          << "first rows near a low point, N = " << n << ", groups " << block_groups;
      // Within two rows and two columns of a low point the cone and the reach are the scalar
      // sweeps' (the test fails with a chunk's top at its first low point, not two rows above,
      // or with the lower of the parts' first rows not taken); the sparse grids leave cells
      // out.
      std::size_t near = 0, near_wrong = 0;
      for (std::size_t r = 0; r < size; ++r) {
        for (std::size_t c = 0; c < size; ++c) {
          bool point = false;
          for (std::size_t a = r < 2 ? 0 : r - 2; a <= std::min(r + 2, size - 1); ++a) {
            for (std::size_t b = c < 2 ? 0 : c - 2; b <= std::min(c + 2, size - 1); ++b) {
              point |= low[a * size + b] != FLT_MAX;
            }
          }
          if (!point) continue;
          const std::size_t i = r * size + c;
          ++near;
          near_wrong += std::memcmp(&near_cone[i], &want_cone[i], sizeof(float)) != 0 ||
                        std::memcmp(&near_reach[i], &want_reach[i], sizeof(float)) != 0;
        }
      }
      EXPECT_EQ(near_wrong, 0u) << "near a low point, N = " << n << (split ? ", two parts" : "")
                                << ", groups " << block_groups;
      if (density.seen < 0.1f) {
        EXPECT_LT(near, cells / 2) << "N = " << n;
        EXPECT_GT(near, 0u) << "N = " << n;
      }
      // The sparse grids sweep quiet chunks.
      std::size_t quiet = 0;
      for (std::size_t r = 0; r < size; ++r) {
        for (std::size_t j = 0; j < chunks; ++j) {
          quiet += (active[r * coneActiveWords(n) + j / 64] >> (j % 64) & 1) == 0;
        }
      }
      if (density.seen < 0.1f) {
        EXPECT_GT(quiet, size * chunks / 2) << "N = " << n;
      }
      // Groups of eight rows without a seed of confident old terrain, and with one.
      std::size_t groups = 0, unseeded = 0;
      for (std::size_t r0 = 0; r0 < size; r0 += kConeLaneRows, ++groups) {
        bool seed = false;
        for (std::size_t r = r0; r < std::min(r0 + kConeLaneRows, size); ++r) {
          const float* row = confidence.data() + row_offset[r];
          for (std::size_t c = 0; c < size; ++c) seed |= row[c] > density.confident;
        }
        unseeded += !seed;
      }
      if (density.confident > 0.9998f) {
        EXPECT_GT(unseeded, groups / 2) << "N = " << n;
        EXPECT_LT(unseeded, groups) << "N = " << n;
      }
      EXPECT_EQ(std::memcmp(cone.data(), want_cone.data(), cells * sizeof(float)), 0)
          << "cone, N = " << n << (split ? ", two parts" : "") << ", groups " << block_groups;
      EXPECT_EQ(std::memcmp(reach.data(), want_reach.data(), cells * sizeof(float)), 0)
          << "reach, N = " << n << (split ? ", two parts" : "") << ", groups " << block_groups;
      // Some gaps are marked (the shadow's branch ran), not only kNoShadow's.
      if (n > 3) {
        EXPECT_GT(std::count_if(trend.begin(), trend.begin() + static_cast<std::ptrdiff_t>(cells),
                                [](float t) { return t < -1.5f; }),
                  0)
            << "N = " << n;
      }
    }
  }
}

}  // namespace
}  // namespace terragrid
