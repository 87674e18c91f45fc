// Data-parallel loops over an index range, on oneTBB: ParallelFor for long offline work (one
// contiguous chunk per thread), PooledParallelFor for short work done per request (e.g. a frame's
// word assignment). Both run on TBB's worker threads, started once per process; in a
// ThreadSanitizer build on threads of each call instead (TSan cannot check Debian's uninstrumented
// libtbb; parallel.cc).
#pragma once

#include <cstddef>
#include <functional>

namespace rigloc {

// Number of worker threads to use by default (hardware concurrency, at least 1).
int DefaultNumThreads();

// Calls body(begin, end) on min(num_threads, n) contiguous chunks of [0, n), one per thread
// (callers size per-chunk scratch by the problem and report progress from the chunk at 0).
void ParallelFor(size_t n, int num_threads, const std::function<void(size_t, size_t)>& body);

// Calls body(begin, end) on disjoint chunks of [0, n), `chunks` of them, run by the calling
// thread and up to `threads` - 1 TBB workers (at most DefaultNumThreads() in all). Each calling
// thread has its own TBB arena with a slot reserved for it, so a call never waits for a slot and
// never runs another call's chunks: when the workers are busy (many concurrent calls, e.g. a
// server's workers), a call degrades to running its chunks on the caller. Thread-local scratch of
// the workers outlives a call. The first exception thrown by a chunk is rethrown (TBB cancels the
// chunks not started).
void PooledParallelFor(size_t n, int threads, size_t chunks,
                       const std::function<void(size_t, size_t)>& body);

}  // namespace rigloc
