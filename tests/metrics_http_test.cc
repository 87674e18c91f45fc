// The metrics endpoint's HTTP server (server/metrics_http.h): what it answers, and that bad,
// silent or too many clients neither stop it nor delay a scrape past their timeout.
#include <gtest/gtest.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <stdexcept>
#include <thread>
#include <ctime>
#include <string>
#include <vector>

#include "core/util/error.h"
#include "server/metrics_http.h"
#include "tests/test_support.h"

namespace rigloc {
namespace {

// Reads until the server closes (or 5 s pass with nothing): everything it sent.
std::string ReadToClose(int fd) {
  timeval timeout{5, 0};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &timeout, sizeof(timeout));
  std::string out;
  char buffer[4096];
  for (ssize_t n; (n = recv(fd, buffer, sizeof(buffer), 0)) > 0;) out.append(buffer, static_cast<size_t>(n));
  return out;
}

// Sends `request` on a new connection and returns the whole answer.
std::string Exchange(int port, const std::string& request) {
  const int fd = test::ConnectLoopback(port);
  if (fd < 0) return "";
  send(fd, request.data(), request.size(), MSG_NOSIGNAL);
  const std::string answer = ReadToClose(fd);
  close(fd);
  return answer;
}

std::string StatusLine(const std::string& answer) { return answer.substr(0, answer.find("\r\n")); }

TEST(MetricsHttpTest, AnswersMetricsAndNamesWhatElseIsWrong) {
  int renders = 0;
  const auto render = [&renders] {
    ++renders;
    return std::string("rigloc_up 1\n");
  };
  const std::string ok = AnswerMetricsRequest("GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n", render);
  EXPECT_EQ(StatusLine(ok), "HTTP/1.1 200 OK");
  EXPECT_NE(ok.find("Content-Type: text/plain; version=0.0.4"), std::string::npos) << ok;
  EXPECT_NE(ok.find("Content-Length: 12\r\n"), std::string::npos) << ok;
  EXPECT_EQ(ok.substr(ok.size() - 12), "rigloc_up 1\n");
  EXPECT_EQ(StatusLine(AnswerMetricsRequest("GET /metrics?x=1 HTTP/1.0\r\n\r\n", render)), "HTTP/1.1 200 OK");
  const std::string head = AnswerMetricsRequest("HEAD /metrics HTTP/1.1\r\n\r\n", render);
  EXPECT_EQ(StatusLine(head), "HTTP/1.1 200 OK");
  EXPECT_NE(head.find("Content-Length: 12\r\n"), std::string::npos);
  EXPECT_EQ(head.substr(head.size() - 4), "\r\n\r\n");  // no body
  EXPECT_EQ(renders, 3);

  const std::string favicon = AnswerMetricsRequest("GET /favicon.ico HTTP/1.1\r\n\r\n", render);
  EXPECT_EQ(StatusLine(favicon), "HTTP/1.1 404 Not Found");
  EXPECT_NE(favicon.find("at /metrics"), std::string::npos) << favicon;
  const std::string post = AnswerMetricsRequest("POST /metrics HTTP/1.1\r\n\r\n", render);
  EXPECT_EQ(StatusLine(post), "HTTP/1.1 405 Method Not Allowed");
  EXPECT_NE(post.find("Allow: GET, HEAD\r\n"), std::string::npos) << post;
  for (const char* bad : {"GARBAGE\r\n\r\n", "GET /metrics\r\n\r\n", "GET /metrics HTTP/2.0\r\n\r\n",
                          "GET  /metrics HTTP/1.1\r\n\r\n", " GET /metrics HTTP/1.1\r\n\r\n", "\r\n\r\n"})
    EXPECT_EQ(StatusLine(AnswerMetricsRequest(bad, render)), "HTTP/1.1 400 Bad Request") << bad;
  EXPECT_EQ(renders, 3);  // rendered only for GET and HEAD of /metrics

  const std::string failed = AnswerMetricsRequest("GET /metrics HTTP/1.1\r\n\r\n", []() -> std::string {
    throw std::runtime_error("registry gone");
  });
  EXPECT_EQ(StatusLine(failed), "HTTP/1.1 500 Internal Server Error");
  EXPECT_NE(failed.find("registry gone"), std::string::npos);
}

TEST(MetricsHttpTest, SilentBadAndTooManyClientsDelayNoScrapePastTheirTimeout) {
  MetricsHttpOptions options;
  options.max_connections = 4;
  const double slowdown = test::Slowdown();  // ThreadSanitizer: every bound scaled alike
  options.connection_timeout_s = 0.5 * slowdown;
  std::atomic<int> renders{0};
  MetricsHttpServer server("127.0.0.1:0", [&renders] { return "rigloc_renders " + std::to_string(++renders) + "\n"; },
                           options);
  ASSERT_GT(server.port(), 0);
  // A client that connects and says nothing: a scrape meanwhile is answered at once, and the
  // silent one is closed after its timeout.
  const int silent = test::ConnectLoopback(server.port());
  ASSERT_GE(silent, 0);
  auto start = std::chrono::steady_clock::now();
  EXPECT_EQ(StatusLine(Exchange(server.port(), "GET /metrics HTTP/1.1\r\n\r\n")), "HTTP/1.1 200 OK");
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 0.4 * slowdown);
  start = std::chrono::steady_clock::now();
  EXPECT_EQ(ReadToClose(silent), "");
  const double closed_after = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  EXPECT_LT(closed_after, 2.0 * slowdown);
  close(silent);
  // A head over 8 KiB, and a request with a body the server does not read (answered, not reset).
  EXPECT_EQ(StatusLine(Exchange(server.port(), "GET /" + std::string(9000, 'a') + " HTTP/1.1\r\n\r\n")),
            "HTTP/1.1 431 Request Header Fields Too Large");
  EXPECT_EQ(StatusLine(Exchange(server.port(), "POST /metrics HTTP/1.1\r\nContent-Length: 20000\r\n\r\n" +
                                                   std::string(20000, 'x'))),
            "HTTP/1.1 405 Method Not Allowed");
  // More silent clients than it serves at once: the next scrape waits in the listen queue until
  // their timeout, then is answered.
  std::vector<int> crowd;
  for (int i = 0; i < options.max_connections + 2; ++i) crowd.push_back(test::ConnectLoopback(server.port()));
  start = std::chrono::steady_clock::now();
  const std::string late = Exchange(server.port(), "GET /metrics HTTP/1.1\r\n\r\n");
  const double waited = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  EXPECT_EQ(StatusLine(late), "HTTP/1.1 200 OK");
  EXPECT_LT(waited, 3.0 * slowdown);
  std::printf("silent client closed after %.2f s; a scrape behind %zu silent clients answered after %.2f s\n",
              closed_after, crowd.size(), waited);
  for (const int fd : crowd) close(fd);
  EXPECT_EQ(StatusLine(Exchange(server.port(), "GET /metrics HTTP/1.1\r\n\r\n")), "HTTP/1.1 200 OK");
}

// Out of open files, accept fails and the connection stays queued: the listener rests instead
// of being polled again at once (the thread spun a core: a concurrency review's finding), and
// the queued scrape is answered once files are free again.
TEST(MetricsHttpTest, OutOfFilesTheListenerRestsAndServesAfter) {
  // (Not under ThreadSanitizer, whose runtime may need a file of its own.)
  if (test::Slowdown() > 1) GTEST_SKIP() << "a release build's test (RIGLOC_TEST_SLOWDOWN set)";
  MetricsHttpServer server("127.0.0.1:0", [] { return std::string("rigloc_up 1\n"); });
  std::vector<int> spare;
  for (int fd; (fd = dup(0)) >= 0;) spare.push_back(fd);  // every file this process may open
  ASSERT_FALSE(spare.empty());
  close(spare.back());  // one for the client's socket
  spare.pop_back();
  const int client = test::ConnectLoopback(server.port());
  ASSERT_GE(client, 0);
  const std::string request = "GET /metrics HTTP/1.1\r\n\r\n";
  send(client, request.data(), request.size(), MSG_NOSIGNAL);
  const auto cpu_seconds = [] {
    timespec t{};
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
    return static_cast<double>(t.tv_sec) + 1e-9 * static_cast<double>(t.tv_nsec);
  };
  const double before = cpu_seconds();
  std::this_thread::sleep_for(std::chrono::seconds(1));
  const double spent = cpu_seconds() - before;
  for (const int fd : spare) close(fd);
  const std::string answer = ReadToClose(client);
  close(client);
  std::printf("1 s out of files: %.3f s of CPU\n", spent);
  EXPECT_LT(spent, 0.3 * test::Slowdown());
  EXPECT_EQ(StatusLine(answer), "HTTP/1.1 200 OK");
}

TEST(MetricsHttpTest, AnAddressItCannotListenOnIsNamed) {
  const MetricsHttpServer first("127.0.0.1:0", [] { return std::string(); });
  const std::string taken = "127.0.0.1:" + std::to_string(first.port());
  for (const std::string& address : {taken, std::string("256.1.1.1:0"), std::string("nohost")}) {
    try {
      const MetricsHttpServer second(address, [] { return std::string(); });
      ADD_FAILURE() << address << " was accepted";
    } catch (const InputError& error) {
      EXPECT_NE(std::string(error.what()).find(address), std::string::npos) << error.what();
    }
  }
}

}  // namespace
}  // namespace rigloc
