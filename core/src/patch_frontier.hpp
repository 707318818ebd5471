#pragma once
// On more threads the patch step (ALGORITHM 3.2) and the spiral (3.3) run together instead of
// one after the other: the patch step's rows are claimed in units of kUnitRows rows, outward
// from the spiral's centre row (alternately the next unit above and the next below), and the
// thread that runs the spiral runs ring k as soon as every row ring k reads is patched, and
// patches rows itself while it is not. A cell's patch update reads only this scan's statistics
// and its own height and confidence, and writes only those; ring k reads rings k − 1 … k + 1 and
// writes ring k, so a ring whose rows are patched sees the values the serial order gives it, and
// the rows still being patched hold only cells of rings > k + 1. Every float is the one-thread
// pass's; the spiral waits only where no unit is left to claim and one is still running.
#include <algorithm>
#include <atomic>
#include <cstddef>
#include <memory>

namespace terragrid {

class PatchFrontier {
 public:
  static constexpr int kUnitRows = 16;

  // The patch step updates rows [first, last]; the spiral's centre cell is in row `centre`.
  void configure(int first, int last, int centre) {
    first_ = first;
    last_ = last;
    centre_ = centre;
    const int up_rows = std::max(std::min(centre, last) - first + 1, 0);
    const int down_rows = std::max(last - std::max(centre + 1, first) + 1, 0);
    up_units_ = (up_rows + kUnitRows - 1) / kUnitRows;
    down_units_ = (down_rows + kUnitRows - 1) / kUnitRows;
    units_ = 2 * std::max(up_units_, down_units_);
    done_ = std::make_unique<std::atomic<int>[]>(static_cast<std::size_t>(std::max(units_, 1)));
  }

  // A new scan, before the threads start (the pool's hand-off publishes it): nothing claimed.
  void start() {
    for (int u = 0; u < units_; ++u) done_[u].store(0, std::memory_order_relaxed);
    next_.store(0, std::memory_order_relaxed);
    up_ready_ = down_ready_ = 0;
  }

  // Claims the next unit and gives its rows [lo, hi) (empty where one side has no rows left);
  // false when every unit is claimed.
  bool claim(int& unit, int& lo, int& hi) {
    unit = next_.fetch_add(1, std::memory_order_relaxed);
    if (unit >= units_) return false;
    const int j = unit / 2;
    if (unit % 2 == 0) {  // above the centre: rows centre − 16 j − 15 … centre − 16 j
      hi = std::min(centre_ - j * kUnitRows, last_) + 1;
      lo = std::max(centre_ - j * kUnitRows - kUnitRows + 1, first_);
    } else {  // below: rows centre + 1 + 16 j … centre + 16 j + 16
      lo = std::max(centre_ + 1 + j * kUnitRows, first_);
      hi = std::min(centre_ + j * kUnitRows + kUnitRows, last_) + 1;
    }
    hi = std::max(hi, lo);
    return true;
  }
  // The unit's rows are patched (their writes published to the thread that reads ringReady).
  void finish(int unit) { done_[unit].store(1, std::memory_order_release); }

  // Whether every patched row that ring k reads (rows centre − k − 1 … centre + k + 1) is done.
  // One thread asks (the one that runs the spiral): it keeps the prefix of done units.
  bool ringReady(int k) {
    const int need_up = std::min((k + 1) / kUnitRows + 1, up_units_);
    const int need_down = std::min(k / kUnitRows + 1, down_units_);
    while (up_ready_ < need_up && done_[2 * up_ready_].load(std::memory_order_acquire) != 0)
      ++up_ready_;
    while (down_ready_ < need_down &&
           done_[2 * down_ready_ + 1].load(std::memory_order_acquire) != 0)
      ++down_ready_;
    return up_ready_ >= need_up && down_ready_ >= need_down;
  }

  std::size_t memoryBytes() const {
    return sizeof(*this) + static_cast<std::size_t>(units_) * sizeof(std::atomic<int>);
  }

 private:
  int first_ = 0, last_ = -1, centre_ = 0;
  int up_units_ = 0, down_units_ = 0, units_ = 0;
  std::unique_ptr<std::atomic<int>[]> done_;
  alignas(64) std::atomic<int> next_{0};
  int up_ready_ = 0, down_ready_ = 0;
};

}  // namespace terragrid
