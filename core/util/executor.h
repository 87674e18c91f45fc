// Executors for the server's long-lived work: a fixed pool of worker threads with a FIFO of
// tasks, and strands on it (tasks of one strand run one at a time, in the order posted, on
// whichever worker is free; different strands run in parallel). A session is an actor on a
// strand: its state is touched only by its strand's tasks, so it needs no lock of its own.
//
// PooledParallelFor (parallel.h) is the other executor: short data-parallel loops inside one
// request. This one runs whole requests and session steps.
#pragma once

#include <condition_variable>
#include <cstddef>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

namespace rigloc {

class WorkerPool {
 public:
  using Task = std::function<void()>;

  // `on_start` runs first on every worker thread (e.g. to lower its priority). Throws
  // InputError for threads < 1 or max_queued < 1.
  WorkerPool(std::string name, int threads, size_t max_queued,
             std::function<void()> on_start = nullptr);
  // Runs the tasks already queued, then joins the workers (Stop()).
  ~WorkerPool();

  // Queues a task. False (task not queued) when max_queued tasks are waiting or the pool was
  // stopped. A task that throws is logged and the worker goes on.
  bool TryPost(Task task);
  // Queues a task whatever the queue length (strands: their tasks are bounded by their owner).
  // False only once the pool was stopped.
  bool Post(Task task);

  // No new tasks are accepted; queued ones still run; joins the workers. Idempotent; not from
  // a task of this pool.
  void Stop();
  // Waits until no task is queued or running (tests, drain).
  void WaitIdle() const;

  size_t queued() const;
  size_t running() const;
  const std::string& name() const { return name_; }

 private:
  bool Push(Task task, bool bounded);
  void Work();

  const std::string name_;
  const size_t max_queued_;
  std::function<void()> on_start_;
  mutable std::mutex mutex_;  // guards queue_, running_, stopped_, workers_
  std::condition_variable ready_;
  mutable std::condition_variable idle_;
  std::deque<Task> queue_;
  size_t running_ = 0;
  bool stopped_ = false;
  std::vector<std::thread> workers_;  // guarded by mutex_ (Stop takes them)
};

// Tasks of one strand run one at a time, in order, on a WorkerPool. Post is thread-safe. A
// strand must outlive its queued tasks: its owner holds it in a shared_ptr captured by the
// tasks (Session does), or waits (WaitIdle) before destroying it.
class Strand : public std::enable_shared_from_this<Strand> {
 public:
  explicit Strand(WorkerPool* pool) : pool_(pool) {}

  // False when the pool was stopped (the task will not run).
  bool Post(WorkerPool::Task task);
  // Tasks posted and not yet finished.
  size_t pending() const;

 private:
  void Drain();

  WorkerPool* pool_;
  mutable std::mutex mutex_;  // guards tasks_, pending_, scheduled_
  std::deque<WorkerPool::Task> tasks_;
  size_t pending_ = 0;      // posted and not finished
  bool scheduled_ = false;  // a Drain is queued on or running on the pool
};

}  // namespace rigloc
