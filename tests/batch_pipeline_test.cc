// The rig mode's hand-off between matching and pose estimation (core/localizer/batch_pipeline.h),
// on both threads and interleaved; run under ThreadSanitizer by the test command.
#include <gtest/gtest.h>

#include <atomic>
#include <thread>

#include "core/localizer/batch_pipeline.h"

namespace rigloc {
namespace {

// Batches of `batch_size` matches numbered 0, 1, 2, ... up to `total`.
ProduceBatch Numbered(size_t total, size_t batch_size, size_t* made) {
  return [=](std::vector<Match2D3D>* batch) {
    if (*made >= total) return false;
    for (size_t k = 0; k < batch_size && *made < total; ++k) {
      Match2D3D match;
      match.feature = static_cast<uint32_t>((*made)++);
      batch->push_back(match);
    }
    return true;
  };
}

TEST(BatchPipelineTest, TheConsumerSeesEveryMatchInOrderAndStopsProduction) {
  for (const bool parallel : {true, false}) {
    for (const size_t accept_at : {size_t{40}, size_t{100000}}) {  // accepted early, or never
      size_t made = 0;
      std::vector<Match2D3D> seen, produced;
      const ConsumeBatch consume = [&](const std::vector<Match2D3D>& batch) {
        seen.insert(seen.end(), batch.begin(), batch.end());
        // Slower than the producer, so that batches wait and are merged.
        std::this_thread::sleep_for(std::chrono::microseconds(200));
        return seen.size() >= accept_at;
      };
      if (parallel) {
        RunPipelined(Numbered(2000, 8, &made), consume, &produced);
      } else {
        ASSERT_TRUE(RunInterleaved(Numbered(2000, 8, &made), consume, nullptr, &produced));
      }
      SCOPED_TRACE(std::string(parallel ? "pipelined" : "interleaved") + ", accept at " +
                   std::to_string(accept_at));
      // What the consumer saw is a prefix of what was produced, in order.
      ASSERT_LE(seen.size(), produced.size());
      for (size_t k = 0; k < seen.size(); ++k) {
        ASSERT_EQ(seen[k].feature, k);
        ASSERT_EQ(produced[k].feature, k);
      }
      if (accept_at > 2000) {
        EXPECT_EQ(seen.size(), 2000u);  // never accepted: everything consumed
        EXPECT_EQ(produced.size(), 2000u);
      } else {
        EXPECT_GE(seen.size(), accept_at);
        // Back-pressure: production stops within a few batches of the acceptance.
        EXPECT_LE(produced.size(), seen.size() + 6 * 8) << "produced " << produced.size();
      }
    }
  }
}

TEST(BatchPipelineTest, InterleavedStopsWhenCancelled) {
  size_t made = 0;
  std::vector<Match2D3D> produced;
  int polls = 0;
  const bool finished = RunInterleaved(
      Numbered(1000, 8, &made), [](const std::vector<Match2D3D>&) { return false; },
      [&] { return ++polls > 3; }, &produced);
  EXPECT_FALSE(finished);
  EXPECT_EQ(produced.size(), 3u * 8);
}

TEST(BatchPipelineTest, NothingToProduce) {
  size_t made = 0;
  std::vector<Match2D3D> produced;
  std::atomic<int> calls{0};
  RunPipelined(Numbered(0, 8, &made), [&](const std::vector<Match2D3D>&) { return ++calls > 0; }, &produced);
  EXPECT_TRUE(produced.empty());
  EXPECT_EQ(calls.load(), 0);
}

}  // namespace
}  // namespace rigloc
