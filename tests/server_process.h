// rigloc-server processes of a test's own (server_test, server_ops_test): started on a free
// port with the small world's map unless told otherwise, their stderr kept in a log file.
#pragma once

#include <sys/types.h>

#include <string>
#include <vector>

namespace rigloc {

struct OwnServer {
  pid_t pid = -1;
  int port = 0;
  std::string address;
  std::string log;  // its stderr
};
// Plaintext (--insecure) unless `extra` has --tls-cert; waits for its port file unless told not.
OwnServer StartOwnServer(const std::vector<std::string>& extra, const std::string& listen = "127.0.0.1:0",
                         const std::string& map = "", bool wait_for_port = true);
// Waits up to `timeout_s` for the process to end: its exit code, -2 when it ended by a signal,
// -1 when it had not ended (it is then killed).
int WaitForExit(pid_t pid, double timeout_s, double* seconds = nullptr);
std::string ReadAll(const std::string& path);

}  // namespace rigloc
