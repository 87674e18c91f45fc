#include "core/util/progress.h"

#include <spdlog/spdlog.h>

namespace rigloc {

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
  spdlog::info("{}: {}/{} ({:.0f}%, {:.1f} s)", task_, done, total_,
               total_ ? 100.0 * done / total_ : 100.0, seconds);
  if (done >= total_) finished_ = true;
}

void Progress::Done() {
  if (finished_) return;
  last_ = {};
  Update(total_);
}

}  // namespace rigloc
