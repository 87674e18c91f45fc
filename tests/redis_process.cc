#include "tests/redis_process.h"

#include <gtest/gtest.h>
#include <hiredis/hiredis.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <thread>
#include <vector>

#include "tests/test_support.h"

namespace rigloc::test {
namespace {

int FreePort() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  address.sin_port = 0;
  socklen_t length = sizeof(address);
  int port = 0;
  if (bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)) == 0 &&
      getsockname(fd, reinterpret_cast<sockaddr*>(&address), &length) == 0)
    port = ntohs(address.sin_port);
  close(fd);
  return port;
}

bool Answers(int port, const std::string& password) {
  timeval timeout{0, 200000};
  redisContext* context = redisConnectWithTimeout("127.0.0.1", port, timeout);
  bool ok = false;
  if (context && !context->err && !password.empty()) {
    auto* reply = static_cast<redisReply*>(redisCommand(context, "AUTH %s", password.c_str()));
    if (reply) freeReplyObject(reply);
  }
  if (context && !context->err) {
    auto* reply = static_cast<redisReply*>(redisCommand(context, "PING"));
    ok = reply && reply->type == REDIS_REPLY_STATUS;
    if (reply) freeReplyObject(reply);
  }
  if (context) redisFree(context);
  return ok;
}

}  // namespace

RedisProcess::RedisProcess(std::string password) : password_(std::move(password)) {
  port_ = FreePort();
  log_ = MakeTempDir("redis") + "/redis.log";
  if (!Start())
    ADD_FAILURE() << "could not start redis-server on 127.0.0.1:" << port_
                  << " (is Debian's redis-server installed? scripts/install_deps.sh installs it); log: " << log_;
}

RedisProcess::~RedisProcess() { Kill(); }

bool RedisProcess::Start() {
  if (pid_ > 0) return true;
  const std::string port = std::to_string(port_);
  std::vector<std::string> arguments = {"redis-server", "--port", port, "--bind", "127.0.0.1",
                                        "--save", "", "--appendonly", "no", "--logfile", log_};
  if (!password_.empty()) {
    arguments.push_back("--requirepass");
    arguments.push_back(password_);
  }
  pid_ = fork();
  if (pid_ == 0) {
    std::vector<char*> argv;
    for (std::string& argument : arguments) argv.push_back(argument.data());
    argv.push_back(nullptr);
    execvp("redis-server", argv.data());
    _exit(127);
  }
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (std::chrono::steady_clock::now() < deadline) {
    if (Answers(port_, password_)) return true;
    int status = 0;
    if (waitpid(pid_, &status, WNOHANG) == pid_) {  // exited (not installed, port taken)
      pid_ = -1;
      return false;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  Kill();
  return false;
}

void RedisProcess::Kill() {
  if (pid_ <= 0) return;
  kill(pid_, SIGKILL);
  int status = 0;
  waitpid(pid_, &status, 0);
  pid_ = -1;
}

}  // namespace rigloc::test
