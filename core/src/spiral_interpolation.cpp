#include "spiral_interpolation.hpp"

#include <algorithm>
#include <atomic>
#include <limits>
#include <random>
#include <stdexcept>
#include <thread>

#include "thread_pool.hpp"

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#endif

namespace terragrid {

namespace {

constexpr float kFloatMin = std::numeric_limits<float>::min();

// Rings below this one run serially before the chains start: in a ring of side length below 6
// a side's head and the other chain's corner cells are neighbours.
constexpr int kFirstChainRing = 4;

// One side of a ring: `length` cells from (x0, y0) in direction (DX, DY). Within a side a cell's
// only neighbour updated earlier in the same side is the previous one, so the new height is
// A + B · h_prev, where A and B depend only on cells not touched in this side and on the previous
// cell's (already known) decayed confidence: the serial chain of the in-place pass is one
// multiply-add per cell. The 3 × 3 block is kept as three cross-sections (the two cells beside
// the side's line, summed), so each step loads only the cross-section ahead. Every value is read
// from the grid at the start, so a side run as two calls (a head, then its tail) computes the
// same floats as one call. kAllDecay: every cell of the side decays (ringDecays), else the
// rule is asked per cell.
template <int DX, int DY, bool kAllDecay>
void sideOf(const SpiralGrid& g, int x0, int y0, int length) {
  float* const height = g.height;
  float* const confidence = g.confidence;
  const int* const row_offset = g.row_offset;
  const int* const col_index = g.col_index;
  const int n = g.cells;
  const double decrease = g.decrease;
  const double floor = g.floor;
  const int centre = n / 2 - 1;
  // The segmenter's former table, (float(r) − centre)² + (float(c) − centre)²: exact integers.
  auto decays = [&](int x, int y) {
    if constexpr (kAllDecay) {
      return true;
    } else {
      const double dr = x - centre, dc = y - centre;
      return (dr * dr + dc * dc) * g.resolution * g.resolution > g.min_distance_sq;
    }
  };
  // Cell (x, y) → storage; `beside` cells are ±1 across the direction of travel.
  auto at = [&](int x, int y) { return static_cast<std::size_t>(row_offset[x] + col_index[y]); };
  struct Section {
    float c, w;  // confidence sum and confidence-weighted height sum of the two side cells
  };
  auto section = [&](int x, int y) {
    const std::size_t a = DX == 0 ? at(x - 1, y) : at(x, y - 1);
    const std::size_t b = DX == 0 ? at(x + 1, y) : at(x, y + 1);
    return Section{confidence[a] + confidence[b],
                   confidence[a] * height[a] + confidence[b] * height[b]};
  };
  Section behind = section(x0 - DX, y0 - DY), here = section(x0, y0);
  const std::size_t p0 = at(x0 - DX, y0 - DY);
  float h_prev = height[p0], c_prev = confidence[p0];
  std::size_t o = at(x0, y0);
  float h_own = height[o], c_own = confidence[o];
  for (int j = 0; j < length; ++j) {
    const int x = x0 + j * DX, y = y0 + j * DY;
    const Section ahead = section(x + DX, y + DY);
    const std::size_t next = at(x + DX, y + DY);
    const float c_next = confidence[next], h_next = height[next];
    const float rest_c = behind.c + here.c + ahead.c + c_own + c_next;
    const float rest_w = behind.w + here.w + ahead.w + c_own * h_own + c_next * h_next;
    const float scale = (1.0f - c_own) / (rest_c + c_prev + kFloatMin);
    const float h_new = scale * rest_w + c_own * h_own + scale * c_prev * h_prev;
    const float c_new =
        decays(x, y) ? static_cast<float>(std::max(c_own - c_own / decrease, floor)) : c_own;
    height[o] = h_new;
    confidence[o] = c_new;
    behind = here;
    here = ahead;
    h_prev = h_new;
    c_prev = c_new;
    h_own = h_next;
    c_own = c_next;
    o = next;
  }
}

// Whether every cell of ring k decays: its nearest cells are the sides' middles, (k, 0) from the
// centre, and the rule's ((d² · res) · res) rounds monotonically in d², so the rest decay too.
bool ringDecays(const SpiralGrid& g, int k) {
  const double d2 = static_cast<double>(k) * k;
  return d2 * g.resolution * g.resolution > g.min_distance_sq;
}

// One side of ring k (see sideOf).
template <int DX, int DY>
void side(const SpiralGrid& g, int k, int x0, int y0, int length) {
  if (ringDecays(g, k)) {
    sideOf<DX, DY, true>(g, x0, y0, length);
  } else {
    sideOf<DX, DY, false>(g, x0, y0, length);
  }
}

// Ring k around the centre (a = centre − k, b = centre + k, side length b − a), in the serial
// order: sides 1, 2, 3, 4. Corners (a, a) and (b, b) are updated twice, as the reference does.
void ring(const SpiralGrid& g, int centre, int k) {
  const int a = centre - k, b = centre + k, len = b - a;
  side<0, 1>(g, k, a, a, len);       // side 1: (a, a … b−1)
  side<1, 0>(g, k, a, a, len);       // side 2: (a … b−1, a)
  side<0, -1>(g, k, b, b, len + 1);  // side 3: (b, b … a)
  side<-1, 0>(g, k, b, b, len + 1);  // side 4: (b … a, b)
}

// The wavefront's two chains as numbered segments. Chain 0: segment 0 is rings 1 … K−1
// (serial), then per ring k ≥ K: A_k = side 1 but its last two cells, B_k = those two cells and
// side 2. Chain 1, per ring k: C_k = side 3 but its last two cells, D_k = those two cells and
// side 4. The waits (see the header): B_k after D_{k−1}; D_k after B_k; C_K after segment 0.
// A_k and C_k wait for nothing but their own chain: their cells are no neighbours of anything
// the other chain may be running then (A_k beside D_{k−1} and C_k; C_k beside A_k, B_k and
// A_{k+1}; the two cells at each side's end are the ones next to the other chain's corner).
class SpiralChains {
 public:
  explicit SpiralChains(const SpiralGrid& g) : g_(g), centre_(g.cells / 2 - 1) {
    const int rings = std::max(centre_ - 1, 0);
    chained_ = std::max(rings - kFirstChainRing + 1, 0);
    count_[0] = 1 + 2 * chained_;
    count_[1] = 2 * chained_;
  }
  int count(int chain) const { return count_[chain]; }

  // Whether segment s of `chain` may run once the other chain has finished `other_done`
  // segments (its own earlier segments being done).
  bool ready(int chain, int s, int other_done) const {
    if (chain == 0) {
      if (s == 0 || s % 2 == 1) return true;  // rings 1 … K−1, A_k
      const int i = (s - 2) / 2;              // B_k, k = K + i: after D_{k−1}
      return i == 0 || other_done >= 2 * i;   // (ring K − 1 is in segment 0)
    }
    const int i = s / 2;
    if (s % 2 == 0) return i > 0 || other_done >= 1;  // C_k: after segment 0
    return other_done >= 1 + 2 * i + 2;               // D_k: after B_k
  }

  void run(int chain, int s) const {
    if (chain == 0 && s == 0) {
      for (int k = 1; k < std::min(kFirstChainRing, centre_); ++k) ring(g_, centre_, k);
      return;
    }
    const int k = kFirstChainRing + (chain == 0 ? (s - 1) / 2 : s / 2);
    const int a = centre_ - k, b = centre_ + k, len = b - a;
    const bool head = chain == 0 ? s % 2 == 1 : s % 2 == 0;
    if (chain == 0) {
      if (head) {
        side<0, 1>(g_, k, a, a, len - 2);
      } else {
        side<0, 1>(g_, k, a, b - 2, 2);
        side<1, 0>(g_, k, a, a, len);
      }
    } else {
      if (head) {
        side<0, -1>(g_, k, b, b, len - 1);
      } else {
        side<0, -1>(g_, k, b, a + 1, 2);
        side<-1, 0>(g_, k, b, b, len + 1);
      }
    }
  }

 private:
  const SpiralGrid& g_;
  int centre_;
  int chained_ = 0;
  int count_[2] = {0, 0};
};

// A segment (one side of a ring) takes a few microseconds; waiting longer than a few segments
// means the thread that holds the other chain is not running: give it the core.
constexpr int kSpinsBeforeYield = 256;

void relax() {
#if defined(__x86_64__) || defined(__i386__)
  _mm_pause();
#endif
}

// Progress of one chain, on a cache line of its own: the segments done (published with release
// after the segment's writes) and whether a thread is running one of its segments.
struct alignas(64) ChainProgress {
  std::atomic<int> done{0};
  std::atomic<int> busy{0};
};

// A thread's heartbeat: it counts up on every turn of the thread's loop and before every
// segment it publishes, so the other thread can tell whether it is running.
struct alignas(64) Heartbeat {
  std::atomic<unsigned> beat{0};
};

// Turns of its own loop after which a thread takes the other chain's ready segments: the other
// thread's heartbeat did not move for that long, so it is not running (not woken yet, or
// descheduled by the OS). A running thread claims its own chain's ready segment within a turn.
constexpr int kAbsentAfterTurns = 64;

// A thread's share of the wavefront: it runs its own chain (`preferred`) segment by segment as
// the waits allow, and the other chain's only while the other chain's thread is absent. A
// segment is claimed while it runs, never a chain while its thread waits, so a thread the OS
// deschedules between segments blocks nothing, and a thread that is alone runs both chains.
// Segments of a chain therefore run in order, possibly on different threads: the claim, the
// acquire/release of `done`, and the waits keep every cell's inputs those of the serial order.
// Returns how many segments this thread ran.
int runChains(const SpiralChains& chains, ChainProgress* progress, Heartbeat* heartbeat,
              int preferred) {
  const int mine = preferred, theirs = 1 - preferred;
  unsigned my_beat = 0;
  int segments = 0;
  // Chain c's next segment if it is ready now (its done count), else −1.
  auto nextReady = [&](int c) {
    const int done = progress[c].done.load(std::memory_order_acquire);
    if (done == chains.count(c)) return -1;
    return chains.ready(c, done, progress[1 - c].done.load(std::memory_order_acquire)) ? done : -1;
  };
  // Claims and runs chain c's next segment if it is still ready once claimed.
  auto runNext = [&](int c) {
    if (progress[c].busy.load(std::memory_order_relaxed) != 0 ||
        progress[c].busy.exchange(1, std::memory_order_acquire) != 0)
      return false;
    const int s = nextReady(c);
    if (s >= 0) {
      chains.run(c, s);
      ++segments;
      heartbeat[mine].beat.store(++my_beat, std::memory_order_relaxed);
      progress[c].done.store(s + 1, std::memory_order_release);
    }
    progress[c].busy.store(0, std::memory_order_release);
    return s >= 0;
  };
  unsigned their_beat = heartbeat[theirs].beat.load(std::memory_order_relaxed);
  int their_silence = 0;  // own turns since the other thread's heartbeat last moved
  int idle = 0;
  while (true) {
    heartbeat[mine].beat.store(++my_beat, std::memory_order_relaxed);
    const bool mine_left = progress[mine].done.load(std::memory_order_acquire) < chains.count(mine);
    const bool theirs_left =
        progress[theirs].done.load(std::memory_order_acquire) < chains.count(theirs);
    if (!mine_left && !theirs_left) return segments;
    bool ran = mine_left && nextReady(mine) >= 0 && runNext(mine);
    if (!ran && theirs_left && nextReady(theirs) >= 0) {
      // Read after their `done` (acquire): a segment they published comes with its heartbeat.
      const unsigned beat = heartbeat[theirs].beat.load(std::memory_order_relaxed);
      if (beat != their_beat) {
        their_beat = beat;
        their_silence = 0;
      } else if (++their_silence >= kAbsentAfterTurns) {
        ran = runNext(theirs);
      }
    }
    if (ran) {
      idle = 0;
    } else if (++idle < kSpinsBeforeYield) {
      relax();
    } else {
      std::this_thread::yield();  // the thread on the other chain is not running: give it the core
    }
  }
}

}  // namespace

namespace {

void serialRings(const SpiralGrid& grid) {
  const int centre = grid.cells / 2 - 1;
  for (int k = 1; k <= centre - 1; ++k) ring(grid, centre, k);
}

// The wavefront on two of the pool's threads; returns the smaller of the two threads' shares of
// the segments (0.5: an even split; 0: one thread ran everything).
double wavefront(const SpiralGrid& grid, ThreadPool& pool) {
  const SpiralChains chains(grid);
  ChainProgress progress[2];
  Heartbeat heartbeat[2];
  int segments[2] = {0, 0};
  pool.run(2, [&](int task) { segments[task] = runChains(chains, progress, heartbeat, task); });
  const int total = segments[0] + segments[1];
  return total == 0 ? 0.0 : static_cast<double>(std::min(segments[0], segments[1])) / total;
}

bool chainable(const SpiralGrid& grid, const ThreadPool& pool) {
  return pool.size() > 1 && grid.cells / 2 - 2 >= kFirstChainRing;
}

}  // namespace

void interpolateSpiral(const SpiralGrid& grid, ThreadPool& pool) {
  if (chainable(grid, pool)) {
    wavefront(grid, pool);
  } else {
    serialRings(grid);
  }
}

void SpiralInterpolation::run(const SpiralGrid& grid, ThreadPool& pool) {
  if (!chainable(grid, pool) || serial_left_ > 0) {
    serial_left_ = std::max(serial_left_ - 1, 0);
    serialRings(grid);
    return;
  }
  if (wavefront(grid, pool) < kPartnerShare) serial_left_ = kSerialScans;
}

void interpolateSpiralShuffled(const SpiralGrid& grid, unsigned seed) {
  const SpiralChains chains(grid);
  std::mt19937 random(seed);
  int done[2] = {0, 0};
  while (done[0] < chains.count(0) || done[1] < chains.count(1)) {
    bool ready[2];
    for (int c = 0; c < 2; ++c)
      ready[c] = done[c] < chains.count(c) && chains.ready(c, done[c], done[1 - c]);
    if (!ready[0] && !ready[1]) throw std::logic_error("spiral chains wait for each other");
    const int c = ready[0] && ready[1] ? static_cast<int>(random() % 2) : (ready[0] ? 0 : 1);
    chains.run(c, done[c]++);
  }
}

}  // namespace terragrid
