// Where log lines go, and how often a repeated warning is written.
#pragma once

#include <chrono>
#include <cstdint>
#include <mutex>

namespace rigloc {

// Sends spdlog's default logger (log and progress lines) to stderr, so that what a command
// prints on stdout (a table, a map description) stays clean when redirected. Call first in main.
void LogToStderr();

// Lets one line through per interval and counts the others, so that a client repeating a bad
// request cannot flood the log:
//   uint64_t suppressed;
//   if (limiter.Allow(&suppressed)) spdlog::warn("... ({} similar suppressed)", suppressed);
// Thread-safe.
class RateLimiter {
 public:
  explicit RateLimiter(std::chrono::steady_clock::duration interval = std::chrono::seconds(5))
      : interval_(interval) {}
  // True when a line may be written; `suppressed` receives how many were held back since the
  // last one.
  bool Allow(uint64_t* suppressed);

 private:
  const std::chrono::steady_clock::duration interval_;
  std::mutex mutex_;  // guards the two below
  std::chrono::steady_clock::time_point next_{};
  uint64_t suppressed_ = 0;
};

}  // namespace rigloc
