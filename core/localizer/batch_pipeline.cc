#include "core/localizer/batch_pipeline.h"

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <mutex>
#include <thread>

namespace rigloc {

void RunPipelined(const ProduceBatch& produce, const ConsumeBatch& consume,
                  std::vector<Match2D3D>* produced) {
  std::mutex mutex;
  std::condition_variable ready, drained;
  std::deque<std::vector<Match2D3D>> queue;
  std::atomic<bool> done{false};  // set under the lock, read by the spin without it
  // A mirror of queue.size() for waiting without the lock.
  std::atomic<size_t> queued{0};
  std::atomic<bool> accepted{false};
  auto spin_until = [](const auto& condition) {
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::microseconds(100);
    while (!condition()) {
      if (std::chrono::steady_clock::now() > deadline) return;
      std::this_thread::yield();
    }
  };
  std::thread consumer([&] {
    while (true) {
      std::vector<Match2D3D> batch;
      spin_until([&] { return queued > 0 || done; });
      {
        std::unique_lock<std::mutex> lock(mutex);
        ready.wait(lock, [&] { return done || !queue.empty(); });
        if (queue.empty()) return;
        // Merge everything waiting: the estimator catches up with the matcher.
        batch = std::move(queue.front());
        queue.pop_front();
        while (!queue.empty()) {
          batch.insert(batch.end(), queue.front().begin(), queue.front().end());
          queue.pop_front();
        }
        queued = 0;
      }
      drained.notify_one();
      if (consume(batch)) {
        accepted = true;
        drained.notify_one();
        return;
      }
    }
  });
  std::vector<Match2D3D> batch;
  while (!accepted) {
    batch.clear();
    if (!produce(&batch)) break;
    produced->insert(produced->end(), batch.begin(), batch.end());
    {
      std::lock_guard<std::mutex> lock(mutex);
      queue.push_back(batch);
      queued = queue.size();
    }
    ready.notify_one();
    spin_until([&] { return queued < 2 || accepted; });
    std::unique_lock<std::mutex> lock(mutex);
    drained.wait_for(lock, std::chrono::milliseconds(20), [&] { return queue.size() < 2 || accepted; });
  }
  {
    std::lock_guard<std::mutex> lock(mutex);
    done = true;
  }
  ready.notify_one();
  consumer.join();
}

bool RunInterleaved(const ProduceBatch& produce, const ConsumeBatch& consume,
                    const std::function<bool()>& cancelled, std::vector<Match2D3D>* produced) {
  std::vector<Match2D3D> batch;
  while (true) {
    batch.clear();
    if (cancelled && cancelled()) return false;
    if (!produce(&batch)) return true;
    produced->insert(produced->end(), batch.begin(), batch.end());
    if (consume(batch)) return true;
  }
}

}  // namespace rigloc
