// PooledParallelFor: every index exactly once, exceptions reach the caller, concurrent callers
// (as a server's workers are) neither lose work nor wait on each other forever.
#include <sys/resource.h>

#include <atomic>
#include <cstdlib>
#include <chrono>
#include <mutex>
#include <stdexcept>
#include <thread>
#include <vector>

#include <gtest/gtest.h>
#include <spdlog/sinks/ostream_sink.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <sstream>

#include "core/util/allocator.h"
#include "core/util/error.h"
#include "core/util/executor.h"
#include "core/util/logging.h"
#include "core/util/parallel.h"
#include "core/util/process.h"
#include "core/util/strings.h"
#include "tests/test_support.h"

namespace rigloc {
namespace {

long MinorPageFaults() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  return usage.ru_minflt;
}

// A frame's buffers, freed and allocated again at the same size, come back without faulting
// in their pages again (core/util/allocator.h; with glibc's defaults a 12 MB block is
// unmapped or trimmed when freed: ~3000 faults here).
TEST(AllocatorTest, FreedFrameBuffersAreReusedWithoutPageFaults) {
  ASSERT_TRUE(KeepFreedMemoryForReuse());
  constexpr size_t kBytes = 12 << 20;
  const auto touch = [](size_t bytes) {
    volatile char* block = static_cast<volatile char*>(std::malloc(bytes));
    for (size_t i = 0; i < bytes; i += 4096) block[i] = 1;
    return block;
  };
  std::free(const_cast<char*>(touch(kBytes)));
  const long before = MinorPageFaults();
  volatile char* again = touch(kBytes);
  const long faults = MinorPageFaults() - before;
  std::free(const_cast<char*>(again));
  EXPECT_LT(faults, 300) << "a 12 MB block allocated again faulted in " << faults << " pages";
}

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
  std::atomic<int> started{0}, finished{0};
  EXPECT_THROW(PooledParallelFor(100, 2, 4,
                                 [&](size_t begin, size_t) {
                                   ++started;
                                   if (begin == 0) throw std::runtime_error("chunk failed");
                                   ++finished;
                                 }),
               std::runtime_error);
  // Chunks not started yet are cancelled (TBB); those started finished before the rethrow.
  EXPECT_GE(started, 1);
  EXPECT_LE(started, 4);
  EXPECT_EQ(finished, started - 1);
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

// Tasks of one strand never overlap and run in the order posted, while strands share the pool.
TEST(StrandTest, TasksOfOneStrandRunInOrderOneAtATime) {
  WorkerPool pool("test", 4, 1000);
  constexpr int kStrands = 8, kTasks = 200;
  std::vector<std::shared_ptr<Strand>> strands;
  std::vector<std::vector<int>> order(kStrands);
  std::vector<std::atomic<int>> inside(kStrands);
  std::atomic<bool> overlap{false};
  for (int s = 0; s < kStrands; ++s) strands.push_back(std::make_shared<Strand>(&pool));
  for (int t = 0; t < kTasks; ++t)
    for (int s = 0; s < kStrands; ++s)
      ASSERT_TRUE(strands[s]->Post([&, s, t] {
        if (inside[s]++ != 0) overlap = true;
        order[s].push_back(t);  // unsynchronized on purpose: the strand serializes it (TSan)
        --inside[s];
      }));
  pool.WaitIdle();
  EXPECT_FALSE(overlap);
  for (int s = 0; s < kStrands; ++s) {
    ASSERT_EQ(order[s].size(), static_cast<size_t>(kTasks));
    for (int t = 0; t < kTasks; ++t) EXPECT_EQ(order[s][t], t);
    EXPECT_EQ(strands[s]->pending(), 0u);
  }
}

TEST(WorkerPoolTest, BoundedQueueStopAndFailingTasks) {
  WorkerPool pool("test", 1, 2);
  std::mutex gate;
  std::unique_lock<std::mutex> closed(gate);
  std::atomic<int> ran{0};
  std::atomic<bool> started{false};
  ASSERT_TRUE(pool.TryPost([&] {
    started = true;
    std::lock_guard<std::mutex> wait(gate);
    ++ran;
  }));
  while (!started) std::this_thread::yield();
  EXPECT_TRUE(pool.TryPost([&] { ++ran; }));
  EXPECT_TRUE(pool.TryPost([] { throw std::runtime_error("a failing task is logged"); }));
  EXPECT_FALSE(pool.TryPost([&] { ++ran; }));  // two are queued
  EXPECT_TRUE(pool.Post([&] { ++ran; }));      // unbounded post (strands)
  closed.unlock();
  pool.Stop();  // runs what was queued, then joins
  EXPECT_EQ(ran, 3);
  EXPECT_FALSE(pool.TryPost([] {}));
  EXPECT_FALSE(pool.Post([] {}));
  auto strand = std::make_shared<Strand>(&pool);
  EXPECT_FALSE(strand->Post([] {}));
  EXPECT_THROW(WorkerPool("bad", 0, 1), InputError);
}

TEST(RateLimiterTest, OneLinePerIntervalWithTheCountHeldBack) {
  RateLimiter limiter(std::chrono::milliseconds(200));
  uint64_t suppressed = 99;
  EXPECT_TRUE(limiter.Allow(&suppressed));
  EXPECT_EQ(suppressed, 0u);
  int allowed = 0;
  for (int k = 0; k < 1000; ++k) allowed += limiter.Allow(&suppressed);
  EXPECT_EQ(allowed, 0);
  std::this_thread::sleep_for(std::chrono::milliseconds(250));
  EXPECT_TRUE(limiter.Allow(&suppressed));
  EXPECT_EQ(suppressed, 1000u);
}

TEST(EscapeForLogTest, ClientStringsCannotForgeLogLines) {
  EXPECT_EQ(EscapeForLog("car-1"), "car-1");
  EXPECT_EQ(EscapeForLog("car\n[error] forged"), "car\\n[error] forged");
  EXPECT_EQ(EscapeForLog(std::string("a\x1b[31mb\\", 8)), "a\\x1b[31mb\\\\");
  EXPECT_EQ(EscapeForLog(std::string(300, 'x'), 10), std::string(10, 'x') + "...");
}

// JSON log lines: one object per line, strings escaped, the vehicle of the LogFields in scope.
TEST(JsonLogTest, OneEscapedObjectPerLineWithTheVehicle) {
  std::ostringstream stream;
  auto sink = std::make_shared<spdlog::sinks::ostream_sink_mt>(stream);
  auto previous = spdlog::default_logger();
  spdlog::set_default_logger(std::make_shared<spdlog::logger>("json-test", sink));
  SetLogFormat(LogFormat::kJson);
  {
    const LogFields fields("car-\"7\"");
    spdlog::info("session '{}' opened", "car\n[error] forged");
  }
  spdlog::warn("plain");
  spdlog::set_default_logger(previous);
  const std::string text = stream.str();
  ASSERT_EQ(std::count(text.begin(), text.end(), '\n'), 2) << text;
  EXPECT_NE(text.find("\"level\":\"info\",\"msg\":\"session 'car\\n[error] forged' opened\",\"vehicle\":\"car-\\\"7\\\"\"}"),
            std::string::npos) << text;
  EXPECT_NE(text.find("\"level\":\"warning\",\"msg\":\"plain\"}\n"), std::string::npos) << text;
  EXPECT_EQ(text.front(), '{');
  EXPECT_THROW(LogFormatFromName("xml"), InputError);
  EXPECT_EQ(JsonEscape(std::string("\x01\t", 2)), "\\u0001\\t");
}

// A child's output goes to its log, its exit code and peak memory come back, the environment
// given replaces the same variable; a program that does not exist, or an entry that is not
// NAME=value, is an InputError.
TEST(ProcessTest, RunsAChildIntoItsLog) {
  const std::string dir = test::MakeTempDir("process");
  setenv("RIGLOC_PROCESS_TEST", "outer", 1);
  int waits = 0;
  const ProcessResult result =
      RunProcess({"sh", "-c", "echo out; echo err >&2; echo $RIGLOC_PROCESS_TEST; sleep 0.3; exit 3"}, dir + "/log",
                 {"RIGLOC_PROCESS_TEST=inner"}, [&](double) { ++waits; });
  EXPECT_EQ(result.exit_code, 3);
  EXPECT_FALSE(result.ok());
  EXPECT_GT(result.peak_rss_mb, 0);
  EXPECT_GE(result.seconds, 0.3);
  EXPECT_GE(waits, 2);
  EXPECT_EQ(LastLines(dir + "/log", 3), "\n  out\n  err\n  inner");
  EXPECT_EQ(LastLines(dir + "/log", 1), "\n  inner");
  EXPECT_TRUE(RunProcess({"true"}, dir + "/log").ok());
  EXPECT_EQ(LastLines(dir + "/none", 2), "");
  test::ExpectInputError([&] { RunProcess({"/nonexistent/program"}, dir + "/log"); },
                         {"cannot run '/nonexistent/program'"});
  test::ExpectInputError([&] { RunProcess({"true"}, dir + "/log", {"NOEQUALS"}); }, {"'NOEQUALS' is not NAME=value"});
  test::ExpectInputError([&] { RunProcess({}, dir + "/log"); }, {"no program"});
}

}  // namespace
}  // namespace rigloc
