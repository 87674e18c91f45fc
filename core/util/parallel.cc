#include "core/util/parallel.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/partitioner.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <map>
#include <memory>
#include <thread>

namespace rigloc {

int DefaultNumThreads() { return std::max(1u, std::thread::hardware_concurrency()); }

namespace {

// Runs part(k) for k in [0, parts) on the calling thread and the arena's TBB workers, each part a
// task of its own (simple_partitioner, grain 1), the calling thread taking parts too.
void RunParts(tbb::task_arena& arena, size_t parts, const std::function<void(size_t)>& part) {
  arena.execute([&] {
    tbb::parallel_for(
        tbb::blocked_range<size_t>(0, parts, 1),
        [&](const tbb::blocked_range<size_t>& range) {
          for (size_t k = range.begin(); k < range.end(); ++k) part(k);
        },
        tbb::simple_partitioner());
  });
}

// An arena of `threads` slots, one reserved for the calling thread, so that execute() never
// waits for a slot; one per calling thread and thread count (a server's workers each have their
// own: a call never runs, or waits behind, another call's chunks).
tbb::task_arena& CallerArena(int threads) {
  thread_local std::map<int, std::unique_ptr<tbb::task_arena>> arenas;
  std::unique_ptr<tbb::task_arena>& arena = arenas[threads];
  if (!arena) arena = std::make_unique<tbb::task_arena>(threads, 1);
  return *arena;
}

}  // namespace

void ParallelFor(size_t n, int num_threads, const std::function<void(size_t, size_t)>& body) {
  if (n == 0) return;
  const size_t threads = std::min<size_t>(std::max(1, num_threads), n);
  if (threads == 1) {
    body(0, n);
    return;
  }
  // One contiguous chunk per thread, as callers expect (per-chunk scratch sized to the problem,
  // progress reported by the chunk that starts at 0).
  const size_t chunk = (n + threads - 1) / threads;
  tbb::task_arena arena(static_cast<int>(threads), 1);
  RunParts(arena, threads, [&](size_t t) {
    const size_t begin = t * chunk, end = std::min(n, begin + chunk);
    if (begin < end) body(begin, end);
  });
}

void PooledParallelFor(size_t n, int threads, size_t chunks,
                       const std::function<void(size_t, size_t)>& body) {
  if (n == 0) return;
  chunks = std::clamp<size_t>(chunks, 1, n);
  threads = std::min(std::max(1, threads), DefaultNumThreads());
  if (threads == 1 || chunks == 1) {
    body(0, n);
    return;
  }
  RunParts(CallerArena(threads), chunks, [&](size_t part) {
    const size_t begin = n * part / chunks, end = n * (part + 1) / chunks;
    if (begin < end) body(begin, end);
  });
}

}  // namespace rigloc
