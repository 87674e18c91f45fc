#include "core/util/parallel.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/partitioner.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <exception>
#include <map>
#include <memory>
#include <thread>
#include <vector>

// ThreadSanitizer cannot check TBB: Debian's libtbb is not instrumented, and its inlined
// templates (instrumented, in this file) then race with its uninstrumented task pool in every
// report. Under TSan the loops run their parts on threads of their own instead (started and
// joined per call, which TSan sees), so that the parts' own accesses are still checked.
#if defined(__has_feature)
#if __has_feature(thread_sanitizer)
#define RIGLOC_PARALLEL_WITHOUT_TBB 1
#endif
#endif
#if defined(__SANITIZE_THREAD__)
#define RIGLOC_PARALLEL_WITHOUT_TBB 1
#endif

namespace rigloc {

int DefaultNumThreads() { return std::max(1u, std::thread::hardware_concurrency()); }

namespace {

#ifndef RIGLOC_PARALLEL_WITHOUT_TBB
// An arena of `threads` slots, one reserved for the calling thread, so that execute() never
// waits for a slot; one per calling thread and thread count (a server's workers each have their
// own: a call never runs, or waits behind, another call's chunks).
tbb::task_arena& CallerArena(int threads) {
  thread_local std::map<int, std::unique_ptr<tbb::task_arena>> arenas;
  std::unique_ptr<tbb::task_arena>& arena = arenas[threads];
  if (!arena) arena = std::make_unique<tbb::task_arena>(threads, 1);
  return *arena;
}

// Runs part(k) for k in [0, parts) on the calling thread and up to threads - 1 TBB workers, each
// part a task of its own (simple_partitioner, grain 1): in the calling thread's own arena
// (`pooled`), or in one made for this call.
void RunParts(int threads, bool pooled, size_t parts, const std::function<void(size_t)>& part) {
  auto loop = [&] {
    tbb::parallel_for(
        tbb::blocked_range<size_t>(0, parts, 1),
        [&](const tbb::blocked_range<size_t>& range) {
          for (size_t k = range.begin(); k < range.end(); ++k) part(k);
        },
        tbb::simple_partitioner());
  };
  if (pooled) {
    CallerArena(threads).execute(loop);
  } else {
    tbb::task_arena arena(threads, 1);
    arena.execute(loop);
  }
}
#else
// The same on threads of this call: the caller and threads - 1 others take every threads-th part.
void RunParts(int threads, bool, size_t parts, const std::function<void(size_t)>& part) {
  const size_t count = std::min<size_t>(parts, std::max(1, threads));
  std::vector<std::exception_ptr> errors(count);
  auto run = [&](size_t t) {
    try {
      for (size_t k = t; k < parts; k += count) part(k);
    } catch (...) {
      errors[t] = std::current_exception();
    }
  };
  std::vector<std::thread> helpers;
  for (size_t t = 1; t < count; ++t) helpers.emplace_back(run, t);
  run(0);
  for (std::thread& helper : helpers) helper.join();
  for (const std::exception_ptr& error : errors)
    if (error) std::rethrow_exception(error);
}
#endif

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
  RunParts(static_cast<int>(threads), /*pooled=*/false, threads, [&](size_t t) {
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
  RunParts(threads, /*pooled=*/true, chunks, [&](size_t part) {
    const size_t begin = n * part / chunks, end = n * (part + 1) / chunks;
    if (begin < end) body(begin, end);
  });
}

}  // namespace rigloc
