// Child processes with their output in a log file: COLMAP's CLI (core/mapping/colmap_cli) and the
// steps rigloc-scale-bench measures (their own wall time and peak memory).
#pragma once

#include <functional>
#include <string>
#include <vector>

namespace rigloc {

struct ProcessResult {
  double seconds = 0;      // wall time from the start to the exit
  double peak_rss_mb = 0;  // the child's peak resident memory (wait4's ru_maxrss)
  int exit_code = -1;      // -1: ended by a signal
  bool ok() const { return exit_code == 0; }
};

// Runs argv[0] (searched in PATH) with argv, stdout and stderr appended to nothing but
// `log_path` (truncated first), in this process's environment with each "NAME=value" of
// `environment` replacing (or adding) that variable. While it runs, `on_wait` (when given) is
// called about every 100 ms with the seconds elapsed. Throws InputError naming the program when
// it cannot be started.
ProcessResult RunProcess(const std::vector<std::string>& argv, const std::string& log_path,
                         const std::vector<std::string>& environment = {},
                         const std::function<void(double seconds)>& on_wait = nullptr);

// The last `count` non-empty lines of a text file, each on a line of its own indented by two
// spaces (for an error message quoting a log); empty when the file cannot be read.
std::string LastLines(const std::string& path, size_t count);

}  // namespace rigloc
