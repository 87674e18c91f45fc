// Progress lines for long work (simulation, map building, benchmarks), through the default
// logger (on stderr once main called LogToStderr, core/util/logging.h).
#pragma once

#include <chrono>
#include <cstddef>
#include <string>

namespace rigloc {

class Progress {
 public:
  Progress(std::string task, size_t total);
  // Reports at most every ~1 s and at completion.
  void Update(size_t done);
  void Done();

 private:
  std::string task_;
  size_t total_;
  std::chrono::steady_clock::time_point start_;
  std::chrono::steady_clock::time_point last_;
  bool finished_ = false;
};

}  // namespace rigloc
