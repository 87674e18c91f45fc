// A redis-server of a test's own (Debian's redis-server), on a free loopback port, without
// persistence; stopped (SIGKILL, as a crash) and restarted on the same port to test a store
// that goes away. Fails the test with a clear message when redis-server is not installed.
#pragma once

#include <sys/types.h>

#include <string>

namespace rigloc::test {

class RedisProcess {
 public:
  // Starts it (ADD_FAILURE when it cannot); with `password`, it requires it (requirepass).
  explicit RedisProcess(std::string password = "");
  ~RedisProcess();
  RedisProcess(const RedisProcess&) = delete;
  RedisProcess& operator=(const RedisProcess&) = delete;

  bool running() const { return pid_ > 0; }
  int port() const { return port_; }
  std::string address() const { return "redis://127.0.0.1:" + std::to_string(port_); }
  // SIGKILL, and waits for the process to end.
  void Kill();
  // Starts again on the same port (an empty store); false when it does not answer within 5 s.
  bool Start();

 private:
  pid_t pid_ = -1;
  int port_ = 0;
  std::string log_;
  std::string password_;
};

}  // namespace rigloc::test
