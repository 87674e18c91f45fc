#include "server/watchdog.h"

namespace rigloc {

uint64_t Watchdog::Start(std::string what) {
  const auto now = Clock::now();
  std::lock_guard<std::mutex> lock(mutex_);
  const uint64_t id = next_id_++;
  running_.emplace(id, std::make_pair(std::move(what), now));
  return id;
}

void Watchdog::Finish(uint64_t id) {
  std::lock_guard<std::mutex> lock(mutex_);
  running_.erase(id);
}

std::vector<Watchdog::Overdue> Watchdog::OverdueAt(Clock::time_point now, double budget_s) const {
  std::vector<Overdue> overdue;
  std::lock_guard<std::mutex> lock(mutex_);
  for (const auto& [id, task] : running_) {
    const double seconds = std::chrono::duration<double>(now - task.second).count();
    if (seconds > budget_s) overdue.push_back({task.first, seconds});
  }
  return overdue;
}

size_t Watchdog::running() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return running_.size();
}

}  // namespace rigloc
