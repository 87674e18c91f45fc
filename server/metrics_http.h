// The HTTP endpoint of --metrics-listen: a minimal HTTP/1.1 server of its own for Prometheus
// scrapes. It replaced prometheus-cpp's Exposer, whose civetweb (Debian's 1.15, 100 KB worker
// stacks) overflowed its stack on every error page: one GET of /favicon.ico, or a POST to
// /metrics, killed the whole server (SIGSEGV).
//
// GET or HEAD of /metrics is answered 200 with `render()`'s text exposition; another path 404,
// another method 405, a request line it cannot read 400, a request head over 8 KiB 431, a
// failed render 500. Every answer closes its connection. One thread, non-blocking sockets: at
// most max_connections at once (more wait in the listen queue), each closed when its request has
// not arrived and been answered within connection_timeout_s, so a client that connects and says
// nothing delays no scrape.
//
// Thread-safety: the constructor and destructor on one thread; `render` is called on the
// server's own thread (ServerMetrics::Render is safe to call from any thread).
#pragma once

#include <functional>
#include <string>
#include <thread>

namespace rigloc {

struct MetricsHttpOptions {
  int max_connections = 16;
  double connection_timeout_s = 10;
};

class MetricsHttpServer {
 public:
  // Listens on `address` (host:port, port 0 for any; host an IPv4 or IPv6 address or a name,
  // IPv6 in brackets). Throws InputError naming the address when it cannot listen there.
  MetricsHttpServer(const std::string& address, std::function<std::string()> render,
                    MetricsHttpOptions options = {});
  ~MetricsHttpServer();  // stops the thread and closes every socket
  MetricsHttpServer(const MetricsHttpServer&) = delete;
  MetricsHttpServer& operator=(const MetricsHttpServer&) = delete;

  int port() const { return port_; }

 private:
  void Run();

  const std::function<std::string()> render_;
  const MetricsHttpOptions options_;
  int listener_ = -1;
  int wake_[2] = {-1, -1};  // a pipe: the destructor writes, the thread wakes and stops
  int port_ = 0;
  std::thread thread_;
};

// The answer to one request head (everything up to and including the blank line): the whole
// HTTP response. Pure (for tests); `render` is called only for GET of /metrics (HEAD: its size).
std::string AnswerMetricsRequest(const std::string& head, const std::function<std::string()>& render);

}  // namespace rigloc
