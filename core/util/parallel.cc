#include "core/util/parallel.h"

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <deque>
#include <exception>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

namespace rigloc {

int DefaultNumThreads() { return std::max(1u, std::thread::hardware_concurrency()); }

void ParallelFor(size_t n, int num_threads, const std::function<void(size_t, size_t)>& body) {
  if (n == 0) return;
  const size_t threads = std::min<size_t>(std::max(1, num_threads), n);
  if (threads == 1) {
    body(0, n);
    return;
  }
  std::vector<std::thread> workers;
  std::vector<std::exception_ptr> errors(threads);
  const size_t chunk = (n + threads - 1) / threads;
  for (size_t t = 0; t < threads; ++t) {
    const size_t begin = t * chunk;
    const size_t end = std::min(n, begin + chunk);
    if (begin >= end) break;
    workers.emplace_back([&, t, begin, end] {
      try {
        body(begin, end);
      } catch (...) {
        errors[t] = std::current_exception();
      }
    });
  }
  for (auto& worker : workers) worker.join();
  for (auto& error : errors)
    if (error) std::rethrow_exception(error);
}

namespace {

// One PooledParallelFor call: its chunks are claimed through `next` by the caller and by pool
// threads alike; `finished` counts the chunks that ran.
struct PoolJob {
  size_t n = 0, parts = 0;
  const std::function<void(size_t, size_t)>* body = nullptr;
  std::atomic<size_t> next{0};
  std::mutex mutex;
  std::condition_variable all_finished;
  size_t finished = 0;
  std::exception_ptr error;

  // Runs chunks until none is left; false when there was none to claim.
  bool RunChunks() {
    bool ran = false;
    for (size_t part; (part = next.fetch_add(1)) < parts;) {
      ran = true;
      std::exception_ptr failure;
      try {
        const size_t begin = n * part / parts, end = n * (part + 1) / parts;
        if (begin < end) (*body)(begin, end);
      } catch (...) {
        failure = std::current_exception();
      }
      std::lock_guard<std::mutex> lock(mutex);
      if (failure && !error) error = failure;
      if (++finished == parts) all_finished.notify_all();
    }
    return ran;
  }
};

class Pool {
 public:
  explicit Pool(int threads) {
    for (int t = 0; t < threads; ++t) threads_.emplace_back([this] { Work(); });
  }
  ~Pool() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      stopping_ = true;
    }
    wake_.notify_all();
    for (auto& thread : threads_) thread.join();
  }
  void Offer(const std::shared_ptr<PoolJob>& job, size_t helpers) {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      for (size_t k = 0; k < helpers; ++k) jobs_.push_back(job);
    }
    if (helpers == 1)
      wake_.notify_one();
    else
      wake_.notify_all();
  }
  size_t size() const { return threads_.size(); }

 private:
  void Work() {
    while (true) {
      std::shared_ptr<PoolJob> job;
      {
        std::unique_lock<std::mutex> lock(mutex_);
        wake_.wait(lock, [&] { return stopping_ || !jobs_.empty(); });
        if (jobs_.empty()) return;
        job = std::move(jobs_.front());
        jobs_.pop_front();
      }
      job->RunChunks();
    }
  }
  std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<std::shared_ptr<PoolJob>> jobs_;  // one entry per helper a call asked for
  bool stopping_ = false;
  std::vector<std::thread> threads_;
};

Pool& SharedPool() {
  static Pool pool(DefaultNumThreads() - 1);
  return pool;
}

}  // namespace

void PooledParallelFor(size_t n, int threads, size_t chunks,
                       const std::function<void(size_t, size_t)>& body) {
  if (n == 0) return;
  chunks = std::clamp<size_t>(chunks, 1, n);
  Pool& pool = SharedPool();
  const size_t helpers = std::min({static_cast<size_t>(std::max(1, threads)) - 1, pool.size(), chunks - 1});
  if (helpers == 0) {
    body(0, n);
    return;
  }
  auto job = std::make_shared<PoolJob>();
  job->n = n;
  job->parts = chunks;
  job->body = &body;
  pool.Offer(job, helpers);
  job->RunChunks();
  std::unique_lock<std::mutex> lock(job->mutex);
  job->all_finished.wait(lock, [&] { return job->finished == job->parts; });
  if (job->error) std::rethrow_exception(job->error);
}

}  // namespace rigloc
