// Tracks the long-running work of the server (localizations) so that a stuck one is seen: the
// registry's reaper checks it twice a second and turns health NOT_SERVING while any task has run
// past its budget, naming the task in the log. Thread-safe.
#pragma once

#include <chrono>
#include <cstdint>
#include <map>
#include <mutex>
#include <string>
#include <vector>

namespace rigloc {

class Watchdog {
 public:
  using Clock = std::chrono::steady_clock;

  // Marks a task's start; pass the id to Finish. `what` names it in the log.
  uint64_t Start(std::string what);
  void Finish(uint64_t id);

  struct Overdue {
    std::string what;
    double seconds = 0;
  };
  // Tasks running for longer than budget_s at `now`.
  std::vector<Overdue> OverdueAt(Clock::time_point now, double budget_s) const;
  size_t running() const;

  // Start/Finish for one scope.
  class Scope {
   public:
    Scope(Watchdog* watchdog, std::string what)
        : watchdog_(watchdog), id_(watchdog ? watchdog->Start(std::move(what)) : 0) {}
    ~Scope() {
      if (watchdog_) watchdog_->Finish(id_);
    }
    Scope(const Scope&) = delete;
    Scope& operator=(const Scope&) = delete;

   private:
    Watchdog* watchdog_;
    uint64_t id_;
  };

 private:
  mutable std::mutex mutex_;  // guards the two below
  uint64_t next_id_ = 1;
  std::map<uint64_t, std::pair<std::string, Clock::time_point>> running_;
};

}  // namespace rigloc
