#include "core/util/process.h"

#include <fcntl.h>
#include <spawn.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstring>
#include <fstream>
#include <thread>

#include "core/util/error.h"
#include "core/util/timer.h"

extern char** environ;

namespace rigloc {

ProcessResult RunProcess(const std::vector<std::string>& argv, const std::string& log_path,
                         const std::vector<std::string>& environment,
                         const std::function<void(double seconds)>& on_wait) {
  RIGLOC_CHECK_INPUT(!argv.empty() && !argv[0].empty(), "no program to run");
  std::vector<std::string> argv_storage = argv;
  std::vector<char*> args;
  for (auto& arg : argv_storage) args.push_back(arg.data());
  args.push_back(nullptr);
  std::vector<std::string> prefixes;  // "NAME=" of each variable set
  for (const std::string& set : environment) {
    const size_t equals = set.find('=');
    RIGLOC_CHECK_INPUT(equals != std::string::npos && equals > 0, "environment entry '", set,
                       "' is not NAME=value");
    prefixes.push_back(set.substr(0, equals + 1));
  }
  std::vector<std::string> env_storage;
  for (char** e = environ; *e; ++e) {
    const std::string entry = *e;
    bool replaced = false;
    for (const std::string& prefix : prefixes) replaced |= entry.rfind(prefix, 0) == 0;
    if (!replaced) env_storage.push_back(entry);
  }
  env_storage.insert(env_storage.end(), environment.begin(), environment.end());
  std::vector<char*> envp;
  for (auto& entry : env_storage) envp.push_back(entry.data());
  envp.push_back(nullptr);

  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, 1, log_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_adddup2(&actions, 1, 2);
  pid_t pid = 0;
  const Timer timer;
  const int spawned = posix_spawnp(&pid, args[0], &actions, nullptr, args.data(), envp.data());
  posix_spawn_file_actions_destroy(&actions);
  RIGLOC_CHECK_INPUT(spawned == 0, "cannot run '", argv[0], "': ", std::strerror(spawned));
  int status = 0;
  rusage usage{};
  while (wait4(pid, &status, WNOHANG, &usage) != pid) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    if (on_wait) on_wait(timer.ElapsedMs() / 1000);
  }
  ProcessResult result;
  result.seconds = timer.ElapsedMs() / 1000;
  result.peak_rss_mb = usage.ru_maxrss / 1024.0;
  result.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return result;
}

std::string LastLines(const std::string& path, size_t count) {
  std::ifstream file(path);
  std::vector<std::string> lines;
  std::string line;
  while (std::getline(file, line))
    if (!line.empty()) lines.push_back(line);
  std::string out;
  for (size_t k = lines.size() > count ? lines.size() - count : 0; k < lines.size(); ++k)
    out += "\n  " + lines[k];
  return out;
}

}  // namespace rigloc
