#pragma once
// ScratchPool: a few large working buffers (a far tile's sampled layers, its image) kept from one
// request to the next instead of freed and allocated again.
//
// Why: the map keeper gives freed memory back to the kernel every checkpoint interval
// (MapKeeper::releaseFreedMemory, for the octree's freed regions; glibc's malloc_trim until the
// tenth session, jemalloc's decay of pages unused for 10 s since). A far tile freed ~2 MiB of
// buffers after its answer, so the first tile after a trim took 400-700 page faults (~15 us of
// CPU each on this VM): its read, fill and encode each ~3x slower at once (issue 12's cold far
// tile, docs/benchmarks.md, seventh session). Buffers held here are in use, so they stay resident.
//
// take() gives an idle object or a new one (default-constructed); it comes back when the last
// pointer to it is gone, and is kept if fewer than `keep` are idle (else deleted), so the pool
// holds at most `keep` idle objects. Thread-safe; an object outliving its pool is deleted.
#include <cstddef>
#include <memory>
#include <mutex>
#include <vector>

#include "terragrid/wait_account.hpp"

namespace terragrid {

template <class T>
class ScratchPool {
 public:
  explicit ScratchPool(std::size_t keep) : state_(std::make_shared<State>()) {
    state_->keep = keep;
  }

  std::shared_ptr<T> take() const {
    std::unique_ptr<T> object;
    {
      TimedLock lock(state_->mutex, "scratch");
      if (!state_->idle.empty()) {
        object = std::move(state_->idle.back());
        state_->idle.pop_back();
      }
    }
    if (!object) object = std::make_unique<T>();
    std::weak_ptr<State> home = state_;
    return std::shared_ptr<T>(object.release(), [home](T* p) {
      std::unique_ptr<T> back(p);
      if (const auto state = home.lock()) {
        TimedLock lock(state->mutex, "scratch");
        if (state->idle.size() < state->keep) state->idle.push_back(std::move(back));
      }
    });
  }

  std::size_t idle() const {
    std::lock_guard lock(state_->mutex);
    return state_->idle.size();
  }

 private:
  struct State {
    mutable std::mutex mutex;
    std::vector<std::unique_ptr<T>> idle;
    std::size_t keep = 0;
  };
  std::shared_ptr<State> state_;
};

}  // namespace terragrid
