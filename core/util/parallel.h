// Data-parallel loops over an index range: ParallelFor on threads of its own (long offline work),
// PooledParallelFor on a process-wide pool (short work done per request, e.g. per frame).
#pragma once

#include <cstddef>
#include <functional>

namespace rigloc {

// Number of worker threads to use by default (hardware concurrency, at least 1).
int DefaultNumThreads();

// Calls body(begin, end) on disjoint chunks of [0, n) from up to num_threads threads.
void ParallelFor(size_t n, int num_threads, const std::function<void(size_t, size_t)>& body);

// Calls body(begin, end) on disjoint chunks of [0, n), `chunks` of them, claimed one at a time by
// the calling thread and by up to `threads` - 1 threads of a process-wide pool (DefaultNumThreads()
// - 1 threads, started on first use, so their thread-local scratch outlives a call). More chunks
// than threads let the caller take over chunks a pool thread has not woken up for yet; chunks no
// pool thread has taken are run by the caller, so a busy pool (many concurrent calls, e.g. a
// server's workers) degrades to running on the caller, never to waiting for other calls' work.
// The first exception thrown by a chunk is rethrown after all started chunks have finished.
void PooledParallelFor(size_t n, int threads, size_t chunks,
                       const std::function<void(size_t, size_t)>& body);

}  // namespace rigloc
