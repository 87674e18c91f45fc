#include "server/metrics_http.h"

#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <list>
#include <sstream>
#include <vector>

#include <spdlog/spdlog.h>

#include <thread>

#include "core/util/error.h"

namespace rigloc {
namespace {

constexpr size_t kMaxHead = 8192;

std::string Response(int code, const char* reason, const std::string& content_type, const std::string& body,
                     bool send_body, const char* extra_header = nullptr) {
  std::ostringstream out;
  out << "HTTP/1.1 " << code << ' ' << reason << "\r\n"
      << "Content-Type: " << content_type << "\r\n"
      << "Content-Length: " << body.size() << "\r\n"
      << "Connection: close\r\n";
  if (extra_header) out << extra_header << "\r\n";
  out << "\r\n";
  if (send_body) out << body;
  return out.str();
}

std::string Plain(int code, const char* reason, const std::string& text, bool send_body = true,
                  const char* extra_header = nullptr) {
  return Response(code, reason, "text/plain; charset=utf-8", text + "\n", send_body, extra_header);
}

using Clock = std::chrono::steady_clock;

// A connection reads its request head, writes the answer, then reads and drops what the client
// still sends until it closes (closing with unread bytes would reset the connection, and the
// client could lose the answer), each within its deadline.
struct Connection {
  enum class State { kReading, kWriting, kDraining };
  int fd = -1;
  State state = State::kReading;
  std::string in;
  std::string out;
  size_t sent = 0;
  Clock::time_point deadline;
};

void CloseFd(int* fd) {
  if (*fd >= 0) ::close(*fd);
  *fd = -1;
}

}  // namespace

std::string AnswerMetricsRequest(const std::string& head, const std::function<std::string()>& render) {
  const size_t end = head.find("\r\n");
  const std::string line = head.substr(0, end);
  const size_t first = line.find(' ');
  const size_t second = first == std::string::npos ? std::string::npos : line.find(' ', first + 1);
  if (first == 0 || second == std::string::npos || line.find(' ', second + 1) != std::string::npos ||
      line.compare(second + 1, 7, "HTTP/1.") != 0 || line.size() != second + 9)
    return Plain(400, "Bad Request", "not an HTTP/1.x request line");
  const std::string method = line.substr(0, first);
  std::string path = line.substr(first + 1, second - first - 1);
  path = path.substr(0, path.find('?'));
  const bool head_only = method == "HEAD";
  if (method != "GET" && !head_only)
    return Plain(405, "Method Not Allowed", "the metrics are read with GET /metrics", true, "Allow: GET, HEAD");
  if (path != "/metrics" && path != "/metrics/")
    return Plain(404, "Not Found", "rigloc serves its metrics at /metrics", !head_only);
  std::string body;
  try {
    body = render();
  } catch (const std::exception& error) {
    return Plain(500, "Internal Server Error", std::string("the metrics could not be collected: ") + error.what(),
                 !head_only);
  }
  return Response(200, "OK", "text/plain; version=0.0.4; charset=utf-8", body, !head_only);
}

MetricsHttpServer::MetricsHttpServer(const std::string& address, std::function<std::string()> render,
                                     MetricsHttpOptions options)
    : render_(std::move(render)), options_(options) {
  const size_t colon = address.rfind(':');
  RIGLOC_CHECK_INPUT(colon != std::string::npos && colon > 0, "metrics address '", address, "' is not host:port");
  std::string host = address.substr(0, colon);
  const std::string port = address.substr(colon + 1);
  if (host.size() >= 2 && host.front() == '[' && host.back() == ']') host = host.substr(1, host.size() - 2);
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  hints.ai_flags = AI_PASSIVE | AI_NUMERICSERV;
  addrinfo* found = nullptr;
  const int resolved = getaddrinfo(host.empty() ? nullptr : host.c_str(), port.c_str(), &hints, &found);
  RIGLOC_CHECK_INPUT(resolved == 0 && found != nullptr, "cannot serve metrics on ", address, ": ",
                     gai_strerror(resolved));
  std::string failure;
  for (addrinfo* at = found; at != nullptr && listener_ < 0; at = at->ai_next) {
    listener_ = socket(at->ai_family, at->ai_socktype | SOCK_NONBLOCK | SOCK_CLOEXEC, at->ai_protocol);
    if (listener_ < 0) continue;
    const int on = 1;
    setsockopt(listener_, SOL_SOCKET, SO_REUSEADDR, &on, sizeof(on));
    if (bind(listener_, at->ai_addr, at->ai_addrlen) != 0 || listen(listener_, 64) != 0) {
      failure = std::strerror(errno);
      CloseFd(&listener_);
    }
  }
  freeaddrinfo(found);
  RIGLOC_CHECK_INPUT(listener_ >= 0, "cannot serve metrics on ", address, ": ", failure);
  sockaddr_storage bound{};
  socklen_t length = sizeof(bound);
  getsockname(listener_, reinterpret_cast<sockaddr*>(&bound), &length);
  port_ = bound.ss_family == AF_INET6 ? ntohs(reinterpret_cast<sockaddr_in6*>(&bound)->sin6_port)
                                      : ntohs(reinterpret_cast<sockaddr_in*>(&bound)->sin_port);
  if (pipe2(wake_, O_CLOEXEC | O_NONBLOCK) != 0) {
    CloseFd(&listener_);
    ThrowInputError("cannot serve metrics on ", address, ": pipe: ", std::strerror(errno));
  }
  thread_ = std::thread([this] {
    // An exception (out of memory) must not end the process: the loop starts again, its
    // connections closed.
    while (true) {
      try {
        Run();
        return;
      } catch (const std::exception& error) {
        spdlog::error("metrics: {}; serving again in 0.1 s", error.what());
        std::this_thread::sleep_for(std::chrono::milliseconds(100));
      }
    }
  });
}

MetricsHttpServer::~MetricsHttpServer() {
  const char byte = 0;
  if (::write(wake_[1], &byte, 1) < 0) {
  }  // the pipe cannot be full: written once
  if (thread_.joinable()) thread_.join();
  CloseFd(&listener_);
  CloseFd(&wake_[0]);
  CloseFd(&wake_[1]);
}

// One poll loop: the wake pipe, the listener while there is room, every connection for reading
// its request or writing its answer, and the nearest deadline.
void MetricsHttpServer::Run() {
  std::list<Connection> connections;
  struct CloseAll {
    std::list<Connection>* connections;
    ~CloseAll() {
      for (Connection& connection : *connections) CloseFd(&connection.fd);
    }
  } close_all{&connections};
  std::vector<pollfd> polled;
  std::vector<Connection*> polled_connections;
  Clock::time_point listener_rests_until;
  const auto timeout = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(options_.connection_timeout_s));
  while (true) {
    polled.clear();
    polled_connections.clear();
    polled.push_back({wake_[0], POLLIN, 0});
    // The listener rests after accept failed for want of files or memory (its queue stays
    // readable: polled at once again, the thread would spin a core).
    const bool room = static_cast<int>(connections.size()) < options_.max_connections &&
                      Clock::now() >= listener_rests_until;
    polled.push_back({room ? listener_ : -1, POLLIN, 0});
    Clock::time_point nearest = Clock::now() + std::chrono::seconds(1);
    if (!room) nearest = std::min(nearest, listener_rests_until);
    for (Connection& connection : connections) {
      const bool writing = connection.state == Connection::State::kWriting;
      polled.push_back({connection.fd, static_cast<short>(writing ? POLLOUT : POLLIN), 0});
      polled_connections.push_back(&connection);
      nearest = std::min(nearest, connection.deadline);
    }
    const auto wait = std::chrono::duration_cast<std::chrono::milliseconds>(nearest - Clock::now()).count();
    const int ready = poll(polled.data(), polled.size(), static_cast<int>(std::clamp<long long>(wait, 0, 1000)));
    if (ready < 0) {  // EINTR, or ENOMEM: try again shortly
      if (errno != EINTR) std::this_thread::sleep_for(std::chrono::milliseconds(100));
      continue;
    }
    if (polled[0].revents != 0) return;  // the destructor
    if (polled[1].revents & POLLIN) {
      while (static_cast<int>(connections.size()) < options_.max_connections) {
        const int fd = accept4(listener_, nullptr, nullptr, SOCK_NONBLOCK | SOCK_CLOEXEC);
        if (fd < 0) {
          if (errno == EMFILE || errno == ENFILE || errno == ENOBUFS || errno == ENOMEM) {
            listener_rests_until = Clock::now() + std::chrono::milliseconds(200);
            spdlog::warn("metrics: cannot accept a scrape ({}); retrying in 0.2 s", std::strerror(errno));
          }
          break;  // EAGAIN: nothing more queued
        }
        Connection connection;
        connection.fd = fd;
        connection.deadline = Clock::now() + timeout;
        connections.push_back(std::move(connection));
      }
    }
    for (size_t k = 0; k < polled_connections.size(); ++k) {
      Connection& connection = *polled_connections[k];
      const short events = polled[k + 2].revents;
      if (events == 0) continue;
      if (connection.state != Connection::State::kWriting) {
        char buffer[4096];
        const ssize_t got = recv(connection.fd, buffer, sizeof(buffer), 0);
        if (got == 0 || (got < 0 && errno != EAGAIN && errno != EINTR)) {
          CloseFd(&connection.fd);
          continue;
        }
        if (got <= 0 || connection.state == Connection::State::kDraining) continue;
        connection.in.append(buffer, static_cast<size_t>(std::min<ssize_t>(got, kMaxHead)));
        const size_t end = connection.in.find("\r\n\r\n");
        if (end != std::string::npos && end + 4 <= kMaxHead) {
          connection.out = AnswerMetricsRequest(connection.in.substr(0, end + 4), render_);
          connection.state = Connection::State::kWriting;
        } else if (connection.in.size() >= kMaxHead) {
          connection.out = Plain(431, "Request Header Fields Too Large", "the request head is over 8 KiB");
          connection.state = Connection::State::kWriting;
        }
        if (connection.state == Connection::State::kWriting) std::string().swap(connection.in);
      } else {
        const ssize_t put = send(connection.fd, connection.out.data() + connection.sent,
                                 connection.out.size() - connection.sent, MSG_NOSIGNAL);
        if (put < 0 && errno != EAGAIN && errno != EINTR) {
          CloseFd(&connection.fd);
          continue;
        }
        if (put > 0) connection.sent += static_cast<size_t>(put);
        if (connection.sent == connection.out.size()) {
          shutdown(connection.fd, SHUT_WR);
          connection.state = Connection::State::kDraining;
          connection.deadline = std::min(connection.deadline, Clock::now() + std::chrono::seconds(1));
        }
      }
    }
    const Clock::time_point now = Clock::now();
    for (auto it = connections.begin(); it != connections.end();) {
      if (it->fd >= 0 && now >= it->deadline) CloseFd(&it->fd);
      it = it->fd < 0 ? connections.erase(it) : std::next(it);
    }
  }
}

}  // namespace rigloc
