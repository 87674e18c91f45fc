#include "core/util/executor.h"

#include <spdlog/spdlog.h>

#include "core/util/error.h"

namespace rigloc {

WorkerPool::WorkerPool(std::string name, int threads, size_t max_queued,
                       std::function<void()> on_start)
    : name_(std::move(name)), max_queued_(max_queued), on_start_(std::move(on_start)) {
  RIGLOC_CHECK_INPUT(threads >= 1, name_, ": threads = ", threads, ". Violated constraint: threads >= 1");
  RIGLOC_CHECK_INPUT(max_queued >= 1, name_, ": max_queued = 0. Violated constraint: max_queued >= 1");
  std::lock_guard<std::mutex> lock(mutex_);
  for (int k = 0; k < threads; ++k) workers_.emplace_back([this] { Work(); });
}

WorkerPool::~WorkerPool() { Stop(); }

bool WorkerPool::Push(Task task, bool bounded) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (stopped_ || (bounded && queue_.size() >= max_queued_)) return false;
    queue_.push_back(std::move(task));
  }
  ready_.notify_one();
  return true;
}

bool WorkerPool::TryPost(Task task) { return Push(std::move(task), /*bounded=*/true); }
bool WorkerPool::Post(Task task) { return Push(std::move(task), /*bounded=*/false); }

void WorkerPool::Stop() {
  std::vector<std::thread> workers;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stopped_ = true;
    workers.swap(workers_);  // a second caller finds none to join
  }
  ready_.notify_all();
  for (std::thread& worker : workers) worker.join();
}

void WorkerPool::WaitIdle() const {
  std::unique_lock<std::mutex> lock(mutex_);
  idle_.wait(lock, [this] { return queue_.empty() && running_ == 0; });
}

size_t WorkerPool::queued() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return queue_.size();
}

size_t WorkerPool::running() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return running_;
}

void WorkerPool::Work() {
  if (on_start_) on_start_();
  std::unique_lock<std::mutex> lock(mutex_);
  while (true) {
    ready_.wait(lock, [this] { return stopped_ || !queue_.empty(); });
    if (queue_.empty()) return;  // stopped and nothing left to run
    Task task = std::move(queue_.front());
    queue_.pop_front();
    ++running_;
    lock.unlock();
    try {
      task();
    } catch (const std::exception& error) {
      spdlog::error("{}: a task failed: {}", name_, error.what());
    }
    task = nullptr;  // release what it captured outside the lock
    lock.lock();
    --running_;
    if (queue_.empty() && running_ == 0) idle_.notify_all();
  }
}

bool Strand::Post(WorkerPool::Task task) {
  std::lock_guard<std::mutex> lock(mutex_);
  tasks_.push_back(std::move(task));
  ++pending_;
  if (scheduled_) return true;
  scheduled_ = true;
  if (pool_->Post([self = shared_from_this()] { self->Drain(); })) return true;
  tasks_.clear();
  pending_ = 0;
  scheduled_ = false;
  return false;
}

size_t Strand::pending() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return pending_;
}

void Strand::Drain() {
  // One task per turn on the pool, so a busy strand does not hold a worker away from others.
  WorkerPool::Task task;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    task = std::move(tasks_.front());
    tasks_.pop_front();
  }
  try {
    task();
  } catch (const std::exception& error) {
    spdlog::error("{}: a strand task failed: {}", pool_->name(), error.what());
  }
  task = nullptr;
  std::lock_guard<std::mutex> lock(mutex_);
  --pending_;
  if (tasks_.empty()) {
    scheduled_ = false;
    return;
  }
  if (!pool_->Post([self = shared_from_this()] { self->Drain(); })) {
    tasks_.clear();
    pending_ = 0;
    scheduled_ = false;
  }
}

}  // namespace rigloc
