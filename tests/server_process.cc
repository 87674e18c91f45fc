#include "tests/server_process.h"

#include <fcntl.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <thread>

#include "tests/test_support.h"
#include "tests/test_world.h"

extern char** environ;

namespace rigloc {
namespace fs = std::filesystem;

OwnServer StartOwnServer(const std::vector<std::string>& extra, const std::string& listen,
                         const std::string& map, bool wait_for_port) {
  OwnServer server;
  const std::string dir = test::MakeTempDir("own-server");
  const std::string port_file = dir + "/port";
  server.log = dir + "/server.log";
  const std::string binary = test::BinDir() + "/server/rigloc-server";
  std::vector<std::string> args = {binary, "--map", map.empty() ? test::GetSmallWorld().map_path : map,
                                   "--listen", listen, "--port-file", port_file, "--log-level", "info"};
  // Plaintext unless the test asks for TLS.
  if (std::find(extra.begin(), extra.end(), "--tls-cert") == extra.end()) args.push_back("--insecure");
  args.insert(args.end(), extra.begin(), extra.end());
  std::vector<char*> argv;
  for (auto& arg : args) argv.push_back(arg.data());
  argv.push_back(nullptr);
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, 2, server.log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  EXPECT_EQ(posix_spawn(&server.pid, binary.c_str(), &actions, nullptr, argv.data(), environ), 0);
  posix_spawn_file_actions_destroy(&actions);
  if (!wait_for_port) return server;
  for (int i = 0; i < 600 && !fs::exists(port_file); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_TRUE(fs::exists(port_file)) << "server did not start";
  std::ifstream(port_file) >> server.port;
  server.address = "127.0.0.1:" + std::to_string(server.port);
  return server;
}
int WaitForExit(pid_t pid, double timeout_s, double* seconds) {
  const auto start = std::chrono::steady_clock::now();
  int status = 0;
  while (std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() < timeout_s) {
    if (waitpid(pid, &status, WNOHANG) == pid) {
      if (seconds) *seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
      return WIFEXITED(status) ? WEXITSTATUS(status) : -2;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  kill(pid, SIGKILL);
  waitpid(pid, &status, 0);
  return -1;
}
std::string ReadAll(const std::string& path) {
  std::ifstream in(path);
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}


}  // namespace rigloc
