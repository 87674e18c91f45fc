#include "core/util/progress.h"

#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

namespace rigloc {
namespace {

// Progress goes to stderr, so that a command's table or output on stdout stays clean.
spdlog::logger& ProgressLogger() {
  static const std::shared_ptr<spdlog::logger> logger = [] {
    auto existing = spdlog::get("progress");
    return existing ? existing : spdlog::stderr_color_mt("progress");
  }();
  return *logger;
}

}  // namespace

Progress::Progress(std::string task, size_t total)
    : task_(std::move(task)),
      total_(total),
      start_(std::chrono::steady_clock::now()),
      last_(start_) {}

void Progress::Update(size_t done) {
  const auto now = std::chrono::steady_clock::now();
  if (now - last_ < std::chrono::seconds(1) && done < total_) return;
  last_ = now;
  const double seconds = std::chrono::duration<double>(now - start_).count();
  ProgressLogger().info("{}: {}/{} ({:.0f}%, {:.1f} s)", task_, done, total_,
               total_ ? 100.0 * done / total_ : 100.0, seconds);
  if (done >= total_) finished_ = true;
}

void Progress::Done() {
  if (finished_) return;
  last_ = {};
  Update(total_);
}

}  // namespace rigloc
