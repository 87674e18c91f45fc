#include "tests/test_support.h"

#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <fstream>
#include <mutex>

#include <fcntl.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/file.h>
#include <unistd.h>


namespace rigloc::test {
namespace fs = std::filesystem;

uint64_t TestSeed() {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  const std::string name =
      info ? std::string(info->test_suite_name()) + "." + info->name() : "no-test";
  const uint64_t seed = std::hash<std::string>()(name) & 0xFFFFFFFFull;
  std::printf("[ seed     ] %s: %llu\n", name.c_str(), static_cast<unsigned long long>(seed));
  return seed;
}

namespace {
struct TempDirs {
  std::vector<std::string> paths;
  ~TempDirs() {
    if (std::getenv("RIGLOC_KEEP_TEST_FILES")) return;
    for (const auto& path : paths) {
      std::error_code ignored;
      fs::remove_all(path, ignored);
    }
  }
};
TempDirs& Dirs() {
  static TempDirs dirs;
  return dirs;
}
}  // namespace

std::string MakeTempDir(const std::string& tag) {
  std::string pattern = (fs::temp_directory_path() / ("rigloc-" + tag + "-XXXXXX")).string();
  char* made = ::mkdtemp(pattern.data());
  if (!made) std::abort();
  Dirs().paths.push_back(made);
  return made;
}

double Slowdown() {
  const char* text = std::getenv("RIGLOC_TEST_SLOWDOWN");
  const double slowdown = text ? std::atof(text) : 1.0;
  return slowdown >= 1 ? slowdown : 1.0;
}

std::string BinDir() {
  const char* dir = std::getenv("RIGLOC_BIN_DIR");
  return dir ? dir : ".";
}

int ConnectLoopback(int port) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return -1;
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_port = htons(static_cast<uint16_t>(port));
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (connect(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)) != 0) {
    close(fd);
    return -1;
  }
  return fd;
}

int RunCommand(const std::string& command, std::string* output) {
  output->clear();
  FILE* pipe = ::popen((command + " 2>&1").c_str(), "r");
  if (!pipe) return -1;
  std::array<char, 4096> buffer;
  size_t n;
  while ((n = std::fread(buffer.data(), 1, buffer.size(), pipe)) > 0) output->append(buffer.data(), n);
  const int status = ::pclose(pipe);
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

}  // namespace rigloc::test
