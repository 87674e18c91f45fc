// Where log lines go, and how often a repeated warning is written.
#pragma once

#include <chrono>
#include <cstdint>
#include <mutex>
#include <string>

namespace rigloc {

// Sends spdlog's default logger (log and progress lines) to stderr, so that what a command
// prints on stdout (a table, a map description) stays clean when redirected. Call first in main.
void LogToStderr();

// The default logger's line format: text (spdlog's, the default) or JSON, one object per line:
//   {"time":"2026-12-17T00:24:10.123Z","level":"info","msg":"...","vehicle":"car-1"}
// with every string escaped as JSON (a client-supplied newline cannot start a line of its own)
// and the fields of the LogFields in scope on the logging thread.
enum class LogFormat { kText, kJson };
// Throws InputError for anything but "text" or "json".
LogFormat LogFormatFromName(const std::string& name);
void SetLogFormat(LogFormat format);
// Text of `text` escaped for a JSON string (without the quotes).
std::string JsonEscape(const std::string& text);

// Fields added to the JSON lines logged on this thread while it lives (e.g. the vehicle a
// session line is about); nests. Text lines are unchanged.
class LogFields {
 public:
  explicit LogFields(std::string vehicle);
  ~LogFields();
  LogFields(const LogFields&) = delete;
  LogFields& operator=(const LogFields&) = delete;

 private:
  std::string previous_;
};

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
