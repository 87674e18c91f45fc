// PooledParallelFor: every index exactly once, exceptions reach the caller, concurrent callers
// (as a server's workers are) neither lose work nor wait on each other forever.
#include <atomic>
#include <stdexcept>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "core/util/parallel.h"

namespace rigloc {
namespace {

TEST(PooledParallelForTest, CoversEveryIndexOnce) {
  for (size_t n : {1, 2, 7, 1000}) {
    for (int threads : {1, 2, 5})
      for (size_t chunks : {0, 1, 2, 3, 16}) {
        std::vector<std::atomic<int>> hits(n);
        PooledParallelFor(n, threads, chunks, [&](size_t begin, size_t end) {
          ASSERT_LT(begin, end);
          for (size_t i = begin; i < end; ++i) ++hits[i];
        });
        for (size_t i = 0; i < n; ++i)
          ASSERT_EQ(hits[i], 1) << "n " << n << " threads " << threads << " chunks " << chunks;
      }
  }
  PooledParallelFor(0, 2, 4, [](size_t, size_t) { FAIL() << "called for n = 0"; });
}

TEST(PooledParallelForTest, RethrowsAChunksException) {
  std::atomic<int> ran{0};
  EXPECT_THROW(PooledParallelFor(100, 2, 4,
                                 [&](size_t begin, size_t) {
                                   ++ran;
                                   if (begin == 0) throw std::runtime_error("chunk failed");
                                 }),
               std::runtime_error);
  EXPECT_EQ(ran, 4);  // the other chunks still ran, and finished before the rethrow
  // The pool is still usable afterwards.
  std::atomic<size_t> sum{0};
  PooledParallelFor(10, 2, 2, [&](size_t begin, size_t end) { sum += end - begin; });
  EXPECT_EQ(sum, 10u);
}

TEST(PooledParallelForTest, ConcurrentCallersEachGetAllTheirWork) {
  std::vector<std::thread> callers;
  std::atomic<size_t> total{0};
  for (int c = 0; c < 8; ++c)
    callers.emplace_back([&] {
      for (int round = 0; round < 200; ++round) {
        std::atomic<size_t> mine{0};
        PooledParallelFor(64, 2, 4, [&](size_t begin, size_t end) { mine += end - begin; });
        ASSERT_EQ(mine, 64u);
        total += mine;
      }
    });
  for (auto& caller : callers) caller.join();
  EXPECT_EQ(total, 8u * 200 * 64);
}

}  // namespace
}  // namespace rigloc
