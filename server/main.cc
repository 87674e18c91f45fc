// rigloc-server: loads a map once and serves rigloc.v1.Localization, grpc.health.v1 and server
// reflection (for grpcurl) on one address. SIGTERM or SIGINT, at any time from the process's
// first instant, drains it (docs/API.md, "Shutdown"): health NOT_SERVING, no new sessions, open
// sessions closed with CLOSE_CODE_DRAINING after their frames in flight, exit 0 within
// --drain-timeout (and at most 1 s after it). SIGHUP reloads the --tokens file and the map file when it changed on disk
// (ReloadMap's rules). --metrics-listen serves Prometheus metrics over HTTP.
#include <grpc/grpc.h>
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <unistd.h>
#include <pthread.h>
#include <sys/resource.h>
#include <spdlog/spdlog.h>

#include <atomic>
#include <condition_variable>
#include <chrono>
#include <csignal>
#include <cstdlib>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iostream>
#include <sstream>
#include <mutex>
#include <optional>
#include <thread>

#include "core/util/allocator.h"
#include "core/io/binary_io.h"
#include "core/map/map_file.h"
#include "core/util/error.h"
#include "core/localizer/localizer_flags.h"
#include "core/util/flags.h"
#include "core/util/timer.h"
#include "core/util/logging.h"
#include "grpc/health/v1/health.pb.h"
#include "server/localization_service.h"
#include "server/metrics_http.h"

namespace {

// Signals are blocked in every thread (the mask is set before any thread starts) and taken by
// one thread with sigwait, so none is lost during the map load and none runs in a handler.
class SignalWatcher {
 public:
  SignalWatcher() {
    sigemptyset(&set_);
    sigaddset(&set_, SIGTERM);
    sigaddset(&set_, SIGINT);
    sigaddset(&set_, SIGHUP);
    pthread_sigmask(SIG_BLOCK, &set_, nullptr);
    thread_ = std::thread([this] { Watch(); });
  }
  ~SignalWatcher() {
    // Wakes the watcher if no signal came (normal return from main after an error).
    quit_ = true;
    if (!stop_) pthread_kill(thread_.native_handle(), SIGTERM);
    thread_.join();
  }
  bool stop_requested() const { return stop_; }
  // What SIGHUP does (reload the credentials and the map); runs on the signal thread. Returns
  // once a handler already running has returned, so that what the old one refers to may go.
  void SetHangupHandler(std::function<void()> handler) {
    std::unique_lock<std::mutex> lock(mutex_);
    changed_.wait(lock, [this] { return !hangup_running_; });
    on_hangup_ = std::move(handler);
  }
  // Waits up to `timeout` for a stop request.
  bool WaitForStop(std::chrono::milliseconds timeout) {
    std::unique_lock<std::mutex> lock(mutex_);
    return changed_.wait_for(lock, timeout, [this] { return stop_.load(); });
  }

 private:
  void Watch() {
    while (true) {
      int signal = 0;
      if (sigwait(&set_, &signal) != 0) continue;
      if (quit_) return;
      if (signal == SIGHUP) {
        std::function<void()> handler;
        {
          std::lock_guard<std::mutex> lock(mutex_);
          handler = on_hangup_;
          hangup_running_ = static_cast<bool>(handler);
        }
        if (handler) handler();
        else spdlog::warn("SIGHUP received: ignored (the server is still starting)");
        {
          std::lock_guard<std::mutex> lock(mutex_);
          hangup_running_ = false;
        }
        changed_.notify_all();
        continue;
      }
      spdlog::info("{} received: draining", signal == SIGTERM ? "SIGTERM" : "SIGINT");
      {
        std::lock_guard<std::mutex> lock(mutex_);
        stop_ = true;
      }
      changed_.notify_all();
      return;
    }
  }
  sigset_t set_;
  std::atomic<bool> stop_{false};
  std::atomic<bool> quit_{false};  // main is returning
  std::mutex mutex_;  // guards on_hangup_, hangup_running_ (and pairs with changed_)
  std::function<void()> on_hangup_;
  bool hangup_running_ = false;
  std::condition_variable changed_;
  std::thread thread_;
};

// A listen address must be host:port with a port in 0..65535 (gRPC took 99999 modulo 65536).
void CheckListenAddress(const std::string& address, const char* flag) {
  const size_t colon = address.rfind(':');
  RIGLOC_CHECK_INPUT(colon != std::string::npos && colon > 0, "flag --", flag, ": '", address,
                     "' is not host:port");
  const std::string port = address.substr(colon + 1);
  RIGLOC_CHECK_INPUT(!port.empty() && port.size() <= 5 &&
                         port.find_first_not_of("0123456789") == std::string::npos &&
                         std::stol(port) <= 65535,
                     "flag --", flag, ": port '", port, "' is not within 0..65535");
}

// The state of the listening socket on `port`, from /proc/net/tcp and tcp6 (state 0A; for a
// listening socket rx_queue is its accept queue). gRPC 1.51 stops accepting for good when accept
// fails with EMFILE (open files exhausted): its socket stays, its queue fills. The main loop
// restarts the server when the listener is not accepting for 2 s.
enum class Listener { kAccepting, kBacklogged, kGone, kUnreadable };
const char* ListenerName(Listener state) {
  switch (state) {
    case Listener::kAccepting: return "accepting";
    case Listener::kBacklogged: return "not accepting (connections wait in its queue)";
    case Listener::kGone: return "gone";
    case Listener::kUnreadable: return "unknown (/proc/net/tcp cannot be opened: no open files left)";
  }
  return "";
}
Listener CheckListener(int port) {
  char wanted[8];
  std::snprintf(wanted, sizeof(wanted), ":%04X", port);
  bool read = false;
  for (const char* table : {"/proc/net/tcp", "/proc/net/tcp6"}) {
    std::ifstream file(table);
    if (!file) continue;
    read = true;
    std::string line;
    std::getline(file, line);  // header
    while (std::getline(file, line)) {
      std::istringstream fields(line);
      std::string slot, local, remote, state, queues;
      if (!(fields >> slot >> local >> remote >> state >> queues)) continue;
      if (state != "0A" || local.size() <= 5 || local.compare(local.size() - 5, 5, wanted) != 0) continue;
      const size_t colon = queues.find(':');
      const unsigned long backlog =
          colon == std::string::npos ? 0 : std::strtoul(queues.c_str() + colon + 1, nullptr, 16);
      return backlog > 0 ? Listener::kBacklogged : Listener::kAccepting;
    }
  }
  return read ? Listener::kGone : Listener::kUnreadable;
}

// The soft limit of open files, and how many this process has open (the limit when even
// /proc/self/fd cannot be opened: none left).
size_t OpenFilesLimit() {
  rlimit limit{};
  getrlimit(RLIMIT_NOFILE, &limit);
  return limit.rlim_cur == RLIM_INFINITY ? size_t{1} << 20 : static_cast<size_t>(limit.rlim_cur);
}
size_t OpenFiles() {
  size_t count = 0;
  std::error_code error;
  auto it = std::filesystem::directory_iterator("/proc/self/fd", error);
  if (error) return OpenFilesLimit();
  for (; !error && it != std::filesystem::directory_iterator(); it.increment(error)) ++count;
  return count;
}

// Health: SERVING unless draining, a localization is past the watchdog's budget, or unary calls
// are refused for lack of room. Set from the stall callback, the main loop and the drain.
class Health {
 public:
  explicit Health(grpc::HealthCheckServiceInterface* service) : service_(service) {}
  // A restarted server's health service, given the current status; null while there is no
  // server (the old one's service is freed with it).
  void Rebind(grpc::HealthCheckServiceInterface* service) {
    std::lock_guard<std::mutex> lock(mutex_);
    service_ = service;
    Publish(service_);
  }
  // The plaintext --health-listen server's service, which mirrors every status (null: none).
  void SetProbe(grpc::HealthCheckServiceInterface* probe) {
    std::lock_guard<std::mutex> lock(mutex_);
    probe_ = probe;
    Publish(probe_);
  }
  void SetStalled(bool stalled) { Update([&] { stalled_ = stalled; }); }
  void SetSaturated(bool saturated) { Update([&] { saturated_ = saturated; }); }
  void SetDraining() { Update([&] { draining_ = true; }); }
  // The session store's own status, as the service "rigloc.v1.SessionStore" (the server's
  // overall status does not depend on it: sessions go on in memory while it is away).
  void SetStoreUp(bool up) {
    std::lock_guard<std::mutex> lock(mutex_);
    if (store_set_ && store_up_ == up) return;
    store_up_ = up;
    store_set_ = true;
    for (auto* service : {service_, probe_})
      if (service) service->SetServingStatus("rigloc.v1.SessionStore", up);
  }

 private:
  void Publish(grpc::HealthCheckServiceInterface* service) {
    if (!service) return;
    if (set_) service->SetServingStatus(serving_);
    if (store_set_) service->SetServingStatus("rigloc.v1.SessionStore", store_up_);
  }
  template <typename Change>
  void Update(Change change) {
    std::lock_guard<std::mutex> lock(mutex_);
    const bool before = serving_;
    change();
    serving_ = !stalled_ && !draining_ && !saturated_;
    if (serving_ != before || !set_)
      for (auto* service : {service_, probe_})
        if (service) service->SetServingStatus(serving_);
    if (set_ && serving_ != before && !draining_)
      spdlog::warn("health {}{}", serving_ ? "SERVING again" : "NOT_SERVING: ",
                   serving_ ? "" : (stalled_ ? "a localization is overdue" : "Localize calls are refused for lack of room"));
    set_ = true;
  }
  grpc::HealthCheckServiceInterface* service_;
  grpc::HealthCheckServiceInterface* probe_ = nullptr;
  std::mutex mutex_;  // guards the flags and the services; held while the status is set
  bool stalled_ = false, draining_ = false, saturated_ = false, serving_ = false, set_ = false;
  bool store_up_ = false, store_set_ = false;
};

// Every session holds a connection: the open-files limit must cover them with headroom (after
// running out, gRPC may stop accepting for good). Raises the soft limit up to the hard one.
void EnsureFileDescriptors(size_t max_sessions) {
  constexpr rlim_t kHeadroom = 128;
  const rlim_t needed = static_cast<rlim_t>(max_sessions) + kHeadroom;
  rlimit limit{};
  RIGLOC_CHECK_INPUT(getrlimit(RLIMIT_NOFILE, &limit) == 0, "getrlimit(RLIMIT_NOFILE) failed");
  if (limit.rlim_cur >= needed) return;
  RIGLOC_CHECK_INPUT(limit.rlim_max == RLIM_INFINITY || limit.rlim_max >= needed,
                     "the open-files limit (hard ", limit.rlim_max, ") is below --max-sessions + ",
                     kHeadroom, " = ", needed,
                     ": raise it (ulimit -n, systemd LimitNOFILE, podman --ulimit nofile) or lower "
                     "--max-sessions");
  const rlim_t before = limit.rlim_cur;
  limit.rlim_cur = needed;
  RIGLOC_CHECK_INPUT(setrlimit(RLIMIT_NOFILE, &limit) == 0, "cannot raise the open-files limit to ",
                     needed, " for --max-sessions ", max_sessions, " (setrlimit: ", std::strerror(errno), ")");
  spdlog::info("open-files limit raised from {} to {} (--max-sessions {} + {})", before, needed,
               max_sessions, kHeadroom);
}

using namespace rigloc;  // the stages of main below

// The server's flags (docs/API.md and --help list them). Over 80 lines: one declaration per flag.
Flags ServerFlags() {
  Flags flags(
      "rigloc-server --map FILE (--tls-cert FILE --tls-key FILE | --insecure) [--listen ADDR]\n"
      "Serves rigloc.v1.Localization over gRPC for the map in FILE (built by 'rigloc map build').");
  flags.AddString("map", "", "map file (.rlm) to load (or --maps)");
  flags.AddString("maps", "",
                  "tile directory to serve (rigloc map build --tile-size; docs/FORMATS.md): a frame is "
                  "matched against the tiles its prior reaches");
  flags.AddString("listen", "127.0.0.1:50051", "address to listen on, host:port");
  flags.AddString("tls-cert", "", "TLS: the server's certificate chain (PEM)");
  flags.AddString("tls-key", "", "TLS: the server's private key (PEM)");
  flags.AddString("tls-client-ca", "",
                  "mutual TLS: require client certificates signed by this CA (PEM); a "
                  "certificate's common name then stands for its vehicle when a call has no token");
  flags.AddBool("insecure", false, "serve plaintext (no TLS), e.g. on loopback; required without --tls-cert");
  flags.AddString("tokens", "",
                  "credentials file (rigloc token new); calls then need 'authorization: Bearer "
                  "TOKEN'; reloaded on SIGHUP");
  flags.AddInt("threads", 4, "workers for unary Localize calls");
  flags.AddInt("max-queued-requests", 256,
               "unary Localize calls waiting for a worker before RESOURCE_EXHAUSTED");
  flags.AddInt("max-features-per-camera", 20000, "reject frames with more keypoints per camera");
  flags.AddInt("max-message-mb", 64, "largest request accepted, MiB");
  AddLocalizerFlags(&flags);
  flags.AddString("mode", "rig",
                  "default mode: rig, exhaustive, active-search-gc or active-search-mono");
  flags.AddBool("pose-thread", false,
                "rig mode: pose estimation on its own thread, concurrently with matching");
  flags.AddInt("word-threads", 2,
               "threads assigning one frame's features to words (a process-wide pool)");
  flags.AddString("log-level", "info", "trace, debug, info, warn, error");
  flags.AddString("log-format", "text", "text, or json (one object per line, with the vehicle id)");
  flags.AddString("port-file", "", "write the bound port here once serving (for --listen host:0)");
  flags.AddString("metrics-listen", "",
                  "serve Prometheus metrics over HTTP at http://ADDR/metrics, host:port (off when "
                  "empty; plaintext: bind it to an internal address)");
  flags.AddString("metrics-port-file", "", "write the metrics port here once serving (for host:0)");
  flags.AddString("region", "",
                  "with --maps: serve only this region's tiles, rX_Y (docs/FORMATS.md, \"Regions\"); a "
                  "session that drives out of it is told which region to reconnect to");
  flags.AddInt("region-tiles", 0, "with --region: the regions' side in tiles");
  flags.AddString("tile-loading", "background",
                  "with --maps: when tiles are read: start (all before serving), background (checked "
                  "at start, read by a thread of their own while serving; a frame needing a tile not "
                  "yet read reads it), demand (each when a frame first needs it)");
  flags.AddString("health-listen", "",
                  "also serve grpc.health.v1 alone, plaintext and without credentials, on host:port "
                  "(for container and orchestrator probes, which speak neither TLS nor tokens)");
  flags.AddString("health-file", "",
                  "write, once serving, the host:port where a local probe asks for health "
                  "(rigloc-health reads it; removed at exit). The --health-listen address, else "
                  "--listen's when plaintext");
  flags.AddDouble("session-idle-timeout", 30, "seconds without a message before a session expires");
  flags.AddInt("session-threads", 2, "localization workers shared by all sessions");
  flags.AddInt("max-sessions", 1000, "sessions held at once");
  flags.AddInt("max-sessions-per-peer", 256, "sessions held at once for one client address");
  flags.AddDouble("session-detached-timeout", 10,
                  "seconds a session stays resumable after its stream ended without close");
  flags.AddDouble("localization-budget", 10,
                  "seconds a localization may run before health turns NOT_SERVING (watchdog)");
  flags.AddDouble("keepalive", 60,
                  "seconds between the server's keepalive pings on a quiet connection (0: none)");
  flags.AddDouble("max-connection-idle", 300,
                  "seconds a connection without any call is kept before it is closed");
  flags.AddInt("max-inflight-mb", 512,
               "request bytes being decoded and localized at once before Localize answers "
               "RESOURCE_EXHAUSTED (bounds the memory large requests can take)");
  flags.AddDouble("drain-timeout", 10,
                  "seconds from SIGTERM to exit: sessions drain, then calls still open are cancelled");
  flags.AddDouble("max-vio-speed", 100, "plausible VIO speed, m/s (faster motions are refused)");
  flags.AddDouble("max-vio-turn-rate", 360,
                  "plausible VIO turn rate, deg/s (faster motions are refused)");
  flags.AddInt("session-worker-nice", 0,
               "nice value of the localization workers, 0-19 (> 0: VIO answers go first, "
               "workers starve under competing load)");
  flags.AddInt("fusion-window", 10, "sliding-window nodes per session");
  flags.AddDouble("vio-yaw-bias-walk", SlidingWindowOptions().yaw_rate_bias_walk * 180 / M_PI,
                  "random walk of the VIO's yaw-rate bias, deg/s per sqrt(s) (the fusion's model of "
                  "its heading drift; the default is the simulated VIO's)");
  flags.AddString("session-store", "",
                  "redis://HOST:PORT: keep sessions' snapshots and ownership leases in Redis, so "
                  "that a vehicle resumes on any replica (default: sessions in memory only)");
  flags.AddString("replica-id", "",
                  "this server's name in the session store's leases (default: host name and pid)");
  flags.AddString("session-store-password-file", "",
                  "a file whose first line is the session store's Redis password (AUTH; requirepass)");
  flags.AddDouble("session-store-timeout", 0.25,
                  "seconds for a Redis connect or command before the store counts as degraded");
  return flags;
}

// The flags checked and turned into the service's options (before the map load); sets the log
// level and format first, so that what follows logs as asked.
ServiceOptions OptionsFromFlags(const Flags& flags) {
  const std::string level = flags.GetString("log-level");
  RIGLOC_CHECK_INPUT(level == "trace" || level == "debug" || level == "info" || level == "warn" ||
                         level == "error",
                     "flag --log-level: '", level, "' is not trace, debug, info, warn or error");
  spdlog::set_level(spdlog::level::from_str(level));
  SetLogFormat(LogFormatFromName(flags.GetString("log-format")));
  RIGLOC_CHECK_INPUT(flags.GetInt("threads") >= 1 && flags.GetInt("threads") <= 256,
                     "flag --threads must be within 1..256, got ", flags.GetInt("threads"));
  RIGLOC_CHECK_INPUT(flags.GetInt("max-queued-requests") >= 1,
                     "flag --max-queued-requests must be >= 1");
  RIGLOC_CHECK_INPUT(flags.GetDouble("keepalive") >= 0 && flags.GetDouble("keepalive") <= 86400,
                     "flag --keepalive must be within 0..86400 s, got ", flags.GetDouble("keepalive"));
  RIGLOC_CHECK_INPUT(flags.GetDouble("max-connection-idle") >= 1 &&
                         flags.GetDouble("max-connection-idle") <= 86400,
                     "flag --max-connection-idle must be within 1..86400 s, got ",
                     flags.GetDouble("max-connection-idle"));
  RIGLOC_CHECK_INPUT(flags.GetInt("max-inflight-mb") >= flags.GetInt("max-message-mb"),
                     "flag --max-inflight-mb (", flags.GetInt("max-inflight-mb"),
                     ") must be at least --max-message-mb (", flags.GetInt("max-message-mb"), ")");
  CheckListenAddress(flags.GetString("listen"), "listen");
  if (!flags.GetString("metrics-listen").empty())
    CheckListenAddress(flags.GetString("metrics-listen"), "metrics-listen");
  if (!flags.GetString("health-listen").empty())
    CheckListenAddress(flags.GetString("health-listen"), "health-listen");
  RIGLOC_CHECK_INPUT(flags.GetString("region").empty() == (flags.GetInt("region-tiles") == 0),
                     flags.GetString("region").empty() ? "flag --region-tiles needs --region"
                                                       : "flag --region needs --region-tiles (the regions' side in tiles)");

  if (!flags.GetString("health-file").empty()) {
    const std::filesystem::path parent =
        std::filesystem::absolute(flags.GetString("health-file")).parent_path();
    RIGLOC_CHECK_INPUT(std::filesystem::is_directory(parent), "flag --health-file ",
                       flags.GetString("health-file"), ": its folder ", parent.string(), " does not exist");
  }
  RIGLOC_CHECK_INPUT(flags.GetDouble("drain-timeout") > 0 && flags.GetDouble("drain-timeout") <= 3600,
                     "flag --drain-timeout must be within (0, 3600] s, got ",
                     flags.GetDouble("drain-timeout"));
  RIGLOC_CHECK_INPUT(flags.GetInt("max-features-per-camera") >= 1,
                     "flag --max-features-per-camera must be >= 1");
  RIGLOC_CHECK_INPUT(flags.GetInt("max-message-mb") >= 1 && flags.GetInt("max-message-mb") <= 1024,
                     "flag --max-message-mb must be within 1..1024");

  ServiceOptions options;
  if (!flags.GetString("region").empty())
    options.region = Region::Parse(flags.GetString("region"), static_cast<int>(flags.GetInt("region-tiles")),
                                   "flag --region");
  options.tile_loading = ParseTileLoading(flags.GetString("tile-loading"), "flag --tile-loading");
  options.max_features_per_camera = static_cast<size_t>(flags.GetInt("max-features-per-camera"));
  ApplyLocalizerFlags(flags, &options.localizer);
  options.localizer.mode = ModeFromName(flags.GetString("mode"));
  options.localizer.word_threads = static_cast<int>(flags.GetInt("word-threads"));
  options.localizer.parallel = flags.GetBool("pose-thread");
  std::string error;
  RIGLOC_CHECK_INPUT(options.localizer.IsValid(&error), "localizer options: ", error);
  RIGLOC_CHECK_INPUT(flags.GetInt("max-sessions") >= 1, "flag --max-sessions must be >= 1");
  options.sessions.idle_timeout_s = flags.GetDouble("session-idle-timeout");
  options.sessions.threads = static_cast<int>(flags.GetInt("session-threads"));
  options.sessions.max_sessions = static_cast<size_t>(flags.GetInt("max-sessions"));
  RIGLOC_CHECK_INPUT(flags.GetInt("max-sessions-per-peer") >= 1,
                     "flag --max-sessions-per-peer must be >= 1");
  options.sessions.max_sessions_per_peer = static_cast<size_t>(flags.GetInt("max-sessions-per-peer"));
  options.sessions.detached_timeout_s = flags.GetDouble("session-detached-timeout");
  options.sessions.localization_budget_s = flags.GetDouble("localization-budget");
  options.sessions.fusion.max_vio_speed_mps = flags.GetDouble("max-vio-speed");
  options.sessions.fusion.max_vio_turn_rate_deg_s = flags.GetDouble("max-vio-turn-rate");
  options.threads = static_cast<int>(flags.GetInt("threads"));
  options.max_queued_requests = static_cast<size_t>(flags.GetInt("max-queued-requests"));
  options.max_inflight_bytes = static_cast<size_t>(flags.GetInt("max-inflight-mb")) << 20;
  EnsureFileDescriptors(options.sessions.max_sessions);
  RIGLOC_CHECK_INPUT(flags.GetInt("session-worker-nice") >= 0 && flags.GetInt("session-worker-nice") <= 19,
                     "flag --session-worker-nice must be within 0-19, got ", flags.GetInt("session-worker-nice"));
  options.sessions.worker_nice = static_cast<int>(flags.GetInt("session-worker-nice"));
  options.sessions.fusion.window.window_size = static_cast<int>(flags.GetInt("fusion-window"));
  RIGLOC_CHECK_INPUT(std::isfinite(flags.GetDouble("vio-yaw-bias-walk")) && flags.GetDouble("vio-yaw-bias-walk") >= 0 &&
                         flags.GetDouble("vio-yaw-bias-walk") <= 10,
                     "flag --vio-yaw-bias-walk must be within 0-10 deg/s per sqrt(s), got ",
                     flags.GetDouble("vio-yaw-bias-walk"));
  options.sessions.fusion.window.yaw_rate_bias_walk = flags.GetDouble("vio-yaw-bias-walk") * M_PI / 180;
  RIGLOC_CHECK_INPUT(options.sessions.IsValid(&error), "session options: ", error);
  if (!flags.GetString("session-store").empty()) {
    SessionStoreOptions store;
    store.address = flags.GetString("session-store");
    store.replica_id = flags.GetString("replica-id");
    if (store.replica_id.empty()) {
      char host[256] = {0};
      gethostname(host, sizeof(host) - 1);
      store.replica_id = std::string(host) + "-" + std::to_string(getpid());
    }
    store.ttl_s = options.sessions.idle_timeout_s;
    store.timeout_s = flags.GetDouble("session-store-timeout");
    if (!flags.GetString("session-store-password-file").empty()) {
      const std::string path = flags.GetString("session-store-password-file");
      std::ifstream file(path);
      RIGLOC_CHECK_INPUT(file.good(), "flag --session-store-password-file ", path, ": cannot be read");
      std::getline(file, store.password);
      if (!store.password.empty() && store.password.back() == '\r') store.password.pop_back();
      RIGLOC_CHECK_INPUT(!store.password.empty(), "flag --session-store-password-file ", path,
                         ": its first line (the password) is empty");
    }
    store.Check();
    options.store = std::make_shared<SessionStore>(store);
  } else {
    RIGLOC_CHECK_INPUT(flags.GetString("replica-id").empty(), "flag --replica-id needs --session-store");
    RIGLOC_CHECK_INPUT(flags.GetString("session-store-password-file").empty(),
                       "flag --session-store-password-file needs --session-store");
  }

  return options;
}

// Transport security (TLS, mutual TLS or --insecure) and the authenticator (tokens, client
// certificates), checked before the (long) map load.
struct Security {
  bool tls = false;
  std::shared_ptr<grpc::ServerCredentials> credentials;
  std::shared_ptr<Authenticator> authenticator;  // null: every call is anonymous
};
Security SecurityFromFlags(const Flags& flags) {
  Security security;
  const bool tls = security.tls = !flags.GetString("tls-cert").empty() || !flags.GetString("tls-key").empty();
  RIGLOC_CHECK_INPUT(tls || flags.GetBool("insecure"),
                     "TLS is required: give --tls-cert and --tls-key, or --insecure to serve "
                     "plaintext (e.g. on loopback)");
  RIGLOC_CHECK_INPUT(!(tls && flags.GetBool("insecure")), "--insecure and --tls-cert/--tls-key exclude each other");
  RIGLOC_CHECK_INPUT(!tls || (!flags.GetString("tls-cert").empty() && !flags.GetString("tls-key").empty()),
                     "TLS needs both --tls-cert and --tls-key");
  RIGLOC_CHECK_INPUT(flags.GetString("tls-client-ca").empty() || tls, "--tls-client-ca needs --tls-cert and --tls-key");
  security.credentials = grpc::InsecureServerCredentials();
  if (tls) {
    grpc::SslServerCredentialsOptions ssl;
    const std::string certificate = ReadFileBytes(flags.GetString("tls-cert"));
    ssl.pem_key_cert_pairs.push_back({ReadFileBytes(flags.GetString("tls-key")), certificate});
    if (!flags.GetString("tls-client-ca").empty()) {
      ssl.pem_root_certs = ReadFileBytes(flags.GetString("tls-client-ca"));
      ssl.client_certificate_request = GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY;
    }
    security.credentials = grpc::SslServerCredentials(ssl);
  }
  if (!flags.GetString("tokens").empty() || !flags.GetString("tls-client-ca").empty())
    security.authenticator = std::make_shared<Authenticator>(flags.GetString("tokens"),
                                                             !flags.GetString("tls-client-ca").empty());
  return security;
}

// --metrics-listen: Prometheus metrics over HTTP (null when off).
std::unique_ptr<MetricsHttpServer> ServeMetrics(const Flags& flags, LocalizationService& service) {
  if (flags.GetString("metrics-listen").empty()) return nullptr;
  std::unique_ptr<MetricsHttpServer> exposer;
  try {
    exposer = std::make_unique<MetricsHttpServer>(flags.GetString("metrics-listen"),
                                                  [&service] { return service.metrics().Render(); });
  } catch (const InputError& error) {
    ThrowInputError("flag --metrics-listen: ", error.what());
  }
  spdlog::info("metrics at http://{}/metrics (port {})", flags.GetString("metrics-listen"), exposer->port());
  if (!flags.GetString("metrics-port-file").empty())
    WriteFileAtomically(flags.GetString("metrics-port-file"), std::to_string(exposer->port()) + "\n");
  return exposer;
}

// Builds and starts the gRPC server on `address` (again after its listener died); *port gets
// the bound port (0 when it could not listen).
std::unique_ptr<grpc::Server> BuildServer(const std::string& address, const Flags& flags,
                                          const Security& security, LocalizationService& service,
                                          int* port) {
  grpc::ServerBuilder builder;
  builder.AddListeningPort(address, security.credentials, port);
  builder.RegisterService(&service);
  builder.SetMaxReceiveMessageSize(static_cast<int>(flags.GetInt("max-message-mb") << 20));
  // Connection hygiene: a second server on the same port fails instead of sharing it; quiet
  // connections are pinged (dead peers found), connections without calls are closed.
  builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  if (flags.GetDouble("keepalive") > 0) {
    builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIME_MS,
                               static_cast<int>(flags.GetDouble("keepalive") * 1000));
    builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIMEOUT_MS, 20000);
  }
  builder.AddChannelArgument(GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_WITHOUT_DATA_MS, 10000);
  builder.AddChannelArgument(GRPC_ARG_MAX_CONNECTION_IDLE_MS,
                             static_cast<int>(flags.GetDouble("max-connection-idle") * 1000));
  return builder.BuildAndStart();
}

// The main loop until SIGTERM or SIGINT: readiness follows saturation; a listener not accepting
// for 2 s (open files exhausted) is replaced by restarting the server once there is room again:
// its connections close (sessions detach and stay resumable), and clients reconnect. *server is
// null afterwards if it could not be restarted before the stop.
void ServeUntilStopped(SignalWatcher& signals, const Flags& flags, const Security& security,
                       LocalizationService& service, Health& health, const std::string& bound_address,
                       int port, std::unique_ptr<grpc::Server>* server_slot) {
  std::unique_ptr<grpc::Server>& server = *server_slot;
  uint64_t restarts = 0;
  int not_accepting = 0;
  while (!signals.WaitForStop(std::chrono::milliseconds(200))) {
    health.SetSaturated(service.Saturated());
    if (service.store()) health.SetStoreUp(service.store()->up());
    const Listener listener = CheckListener(port);
    not_accepting = listener == Listener::kAccepting ? 0 : not_accepting + 1;
    if (not_accepting < 10) continue;
    not_accepting = 0;
    spdlog::error("the gRPC listener on port {} is {} ({} of {} open files in use): "
                  "restarting the server; clients reconnect",
                  port, ListenerName(listener), OpenFiles(), OpenFilesLimit());
    server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(1));
    health.Rebind(nullptr);
    server.reset();
    while (!signals.stop_requested()) {
      if (OpenFiles() + 64 < OpenFilesLimit()) {
        const int previous_port = port;
        server = BuildServer(bound_address, flags, security, service, &port);
        if (server && port == previous_port) break;
        server.reset();
        port = previous_port;
      }
      spdlog::warn("restarting the server on {}: not possible yet ({} of {} open files); retrying",
                   bound_address, OpenFiles(), OpenFilesLimit());
      signals.WaitForStop(std::chrono::seconds(1));
    }
    if (!server) break;  // stopping
    health.Rebind(server->GetHealthCheckService());
    spdlog::warn("server restarted on {} (restart {})", bound_address, ++restarts);
  }
}

// Drains within --drain-timeout: health NOT_SERVING, sessions closed after their frames in
// flight, then the calls still open cancelled and the workers stopped. The gRPC server's
// Shutdown waits for every connection to close, even one that never made a call (a raw TCP
// connection held it for the whole --drain-timeout): once the service's own calls have all been
// done for a second (live_calls() == 0), what is left is cancelled; 1 s past the deadline the
// server exits whatever still holds it.
// `health_server` (--health-listen) answers NOT_SERVING until the main server is down, then goes
// within 0.5 s (an idle probe connection held it for 10 s in its destructor's unbounded
// shutdown).
void Drain(const Flags& flags, LocalizationService& service, Health& health, grpc::Server* server,
           grpc::Server* health_server) {
  const auto deadline = std::chrono::steady_clock::now() +
                        std::chrono::microseconds(static_cast<long long>(flags.GetDouble("drain-timeout") * 1e6));
  health.SetDraining();
  service.StartDrain();
  const bool drained = service.sessions().WaitDrained(
      deadline - std::chrono::milliseconds(static_cast<long long>(flags.GetDouble("drain-timeout") * 200)));
  spdlog::info("sessions {}; shutting down", drained ? "drained" : "not all drained in time");
  if (server) {
    // Checks every 50 ms while Shutdown waits; grpc_server_cancel_all_calls closes the
    // connections left, and may be repeated. Only once the count has been 0 for a second: a
    // call is counted from its handler on, so one matched just before Shutdown may not be yet,
    // and a call's OnDone comes when its last bytes are in the transport's buffer, not yet on
    // the wire (a concurrency review's findings).
    std::mutex mutex;
    std::condition_variable shut;
    bool done = false;
    // The bound: gRPC cancels the calls left at the deadline, but a stream whose connection
    // stopped taking bytes (a client or a network that stopped reading; found through a proxy
    // that stopped forwarding) kept Shutdown waiting for 13-16 s whatever --drain-timeout said.
    // A second past the deadline the server flushes the session store and exits without it.
    const auto hard_stop = deadline + std::chrono::seconds(1);
    std::thread canceller([&] {
      std::unique_lock<std::mutex> lock(mutex);
      std::optional<std::chrono::steady_clock::time_point> idle_since;
      while (!shut.wait_for(lock, std::chrono::milliseconds(50), [&] { return done; })) {
        const auto now = std::chrono::steady_clock::now();
        if (service.live_calls() != 0) idle_since.reset();
        else if (!idle_since) idle_since = now;
        else if (now - *idle_since >= std::chrono::seconds(1)) grpc_server_cancel_all_calls(server->c_server());
        if (now < hard_stop) continue;
        spdlog::error("shutdown: {} calls still open 1 s after --drain-timeout (a client or a network that "
                      "stopped reading); exiting without waiting for them",
                      service.live_calls());
        if (service.store() && !service.store()->Flush(std::chrono::steady_clock::now() + std::chrono::seconds(2)))
          spdlog::error("shutdown: the session store did not take every snapshot within 2 s");
        if (!flags.GetString("health-file").empty()) std::remove(flags.GetString("health-file").c_str());
        spdlog::default_logger()->flush();
        std::_Exit(0);
      }
    });
    server->Shutdown(std::chrono::system_clock::now() +
                     std::chrono::duration_cast<std::chrono::system_clock::duration>(
                         deadline - std::chrono::steady_clock::now()));
    {
      std::lock_guard<std::mutex> lock(mutex);
      done = true;
    }
    shut.notify_one();
    canceller.join();
  }
  if (health_server) health_server->Shutdown(std::chrono::system_clock::now() + std::chrono::milliseconds(500));
  service.StopWorkers();
}

// Where a probe on this host reaches `address` (host:port as bound): a wildcard host becomes
// the loopback address.
std::string LocalAddress(const std::string& address, int port) {
  std::string host = address.substr(0, address.rfind(':'));
  if (host.empty() || host == "0.0.0.0" || host == "[::]" || host == "::") host = "127.0.0.1";
  return host + ":" + std::to_string(port);
}

// --health-listen: grpc.health.v1 alone, plaintext, no credentials (null when off).
std::unique_ptr<grpc::Server> ServeHealthOnly(const Flags& flags, int* port) {
  if (flags.GetString("health-listen").empty()) return nullptr;
  grpc::ServerBuilder builder;
  builder.AddListeningPort(flags.GetString("health-listen"), grpc::InsecureServerCredentials(), port);
  builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  builder.AddChannelArgument(GRPC_ARG_MAX_CONNECTION_IDLE_MS, 60000);
  builder.SetMaxReceiveMessageSize(4096);
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  RIGLOC_CHECK_INPUT(server != nullptr && *port != 0 && server->GetHealthCheckService() != nullptr,
                     "cannot serve health on --health-listen ", flags.GetString("health-listen"),
                     " (address in use or invalid)");
  return server;
}

}  // namespace

int main(int argc, char** argv) {
  rigloc::KeepFreedMemoryForReuse();  // before any thread starts (core/util/allocator.h)
  rigloc::LogToStderr();  // before the signal thread, which logs (it replaces the default logger)
  SignalWatcher signals;  // before any other thread exists, so that every thread blocks them
  using namespace rigloc;
  Flags flags = ServerFlags();
  return RunReportingInputErrors("rigloc-server", [&]() -> int {
    if (!flags.Parse(std::vector<std::string>(argv + 1, argv + argc))) {
      std::cout << flags.Help();
      return 0;
    }
    RIGLOC_CHECK_INPUT(flags.GetString("map").empty() != flags.GetString("maps").empty(),
                       flags.GetString("map").empty() ? "flag --map (a map file) or --maps (a tile directory) is required"
                                                      : "flags --map and --maps exclude each other");
    ServiceOptions options = OptionsFromFlags(flags);
    RIGLOC_CHECK_INPUT(flags.GetString("health-file").empty() || !flags.GetString("health-listen").empty() ||
                           (flags.GetString("tls-cert").empty() && flags.GetString("tls-key").empty()),
                       "flag --health-file needs --health-listen when the server speaks TLS (a probe "
                       "asks plaintext)");
    const Security security = SecurityFromFlags(flags);
    options.authenticator = security.authenticator;
    // A file left by an earlier run must not point a probe at a server that is not up yet.
    struct HealthFileRemover {
      std::string path;
      ~HealthFileRemover() {
        if (!path.empty()) std::filesystem::remove(path);
      }
    } health_file{flags.GetString("health-file")};
    if (!health_file.path.empty()) std::filesystem::remove(health_file.path);

    Timer timer;
    const std::string map_path = flags.GetString("map").empty() ? flags.GetString("maps") : flags.GetString("map");
    RIGLOC_CHECK_INPUT(flags.GetString("maps").empty() || std::filesystem::is_directory(map_path),
                       "flag --maps ", map_path, ": not a directory (a tile directory, docs/FORMATS.md)");
    std::shared_ptr<const ServedMap> map = ServedMap::Load(map_path, options.localizer, 1, options.region, options.tile_loading);
    const v1::MapInfo loaded = map->info();
    if (loaded.num_tiles() > 1 && loaded.tiles_loaded() < loaded.num_tiles())
      spdlog::info("map {} (id {}): {} tiles, {} points, checked in {:.0f} ms; {} of them read so far, the rest "
                   "read {} (--tile-loading {})",
                   map_path, map->id(), loaded.num_tiles(), loaded.num_points(), timer.ElapsedMs(),
                   loaded.tiles_loaded(),
                   loaded.tile_loading() == "demand" ? "when a frame first needs them" : "in the background",
                   loaded.tile_loading());
    else
      spdlog::info("loaded map {} (id {}): {} tile{}, {} points, {} words, {} entries, index built ({}) and "
                 "warmed up ({:.0f} ms), in {:.0f} ms",
                 map_path, map->id(), map->info().num_tiles(), map->info().num_tiles() == 1 ? "" : "s",
                 map->info().num_points(), map->info().num_words(), map->info().num_entries(),
                 map->neighbors_from_file()
                     ? "co-visible neighbours stored in the map"
                     : "co-visible neighbours searched: the map stores none for this count",
                 map->warmup_ms(), timer.ElapsedMs());
    if (signals.stop_requested()) {
      spdlog::info("stopped during the map load; exiting without serving");
      return 0;
    }
    LocalizationService service(std::move(map), options);
    service.WarmUpWorkers();
    // SIGHUP: the credentials, then the map if its file changed (loaded on the reload thread;
    // the old map serves until the swap).
    signals.SetHangupHandler([authenticator = security.authenticator, &service] {
      if (authenticator) {
        if (const auto error = authenticator->Reload())
          spdlog::error("SIGHUP: credentials not reloaded, the old ones stay: {}", *error);
        else
          spdlog::info("SIGHUP: credentials reloaded");
      }
      const grpc::Status started = service.StartReload(
          v1::ReloadMapRequest(), /*skip_unchanged=*/true,
          [](const grpc::Status& status, const v1::ReloadMapResponse&) {
            if (!status.ok()) spdlog::error("SIGHUP: map not reloaded: {}", status.error_message());
          });
      if (!started.ok()) spdlog::warn("SIGHUP: map not reloaded: {}", started.error_message());
    });
    // Removed before `service` goes, on every path (the handler refers to it).
    struct HangupReset {
      SignalWatcher& signals;
      ~HangupReset() { signals.SetHangupHandler(nullptr); }
    } reset_hangup{signals};
    // Destroyed before `service`: no scrape outlives it.
    const std::unique_ptr<MetricsHttpServer> exposer = ServeMetrics(flags, service);

    grpc::EnableDefaultHealthCheckService(true);
    // gRPC's built-in health service encodes its messages itself and registers no descriptors,
    // so reflection listed grpc.health.v1.Health but could not describe it (grpcurl's describe
    // and invoke failed). Referencing the generated health.proto links it into the pool.
    RIGLOC_ASSERT(grpc::health::v1::HealthCheckRequest::descriptor() != nullptr);
    grpc::reflection::InitProtoReflectionServerBuilderPlugin();
    int port = 0;
    std::unique_ptr<grpc::Server> server = BuildServer(flags.GetString("listen"), flags, security, service, &port);
    RIGLOC_CHECK_INPUT(server != nullptr && port != 0, "cannot listen on ",
                       flags.GetString("listen"), " (address in use or invalid)");
    const std::string bound_address =
        flags.GetString("listen").substr(0, flags.GetString("listen").rfind(':') + 1) + std::to_string(port);
    Health health(server->GetHealthCheckService());
    service.sessions().SetStallCallback([&](bool stalled) { health.SetStalled(stalled); });
    // The callback refers to this scope: removed (waiting for a call in progress) before it
    // ends, on every path.
    struct StallCallbackReset {
      SessionRegistry& sessions;
      ~StallCallbackReset() { sessions.SetStallCallback(nullptr); }
    } reset_stall_callback{service.sessions()};
    health.SetSaturated(false);
    if (service.store()) {
      health.SetStoreUp(service.store()->up());
      spdlog::info("session store {} (replica '{}'): {}", service.store()->options().address,
                   service.store()->options().replica_id, service.store()->up() ? "up" : "degraded, retrying");
    }
    spdlog::info("rigloc-server listening on {} (port {}, {})", flags.GetString("listen"), port,
                 security.tls ? (flags.GetString("tls-client-ca").empty() ? "TLS" : "mutual TLS")
                              : "plaintext");
    if (!security.tls) spdlog::warn("serving plaintext (--insecure): no TLS, anyone on the network can read and send");
    if (!flags.GetString("port-file").empty())
      WriteFileAtomically(flags.GetString("port-file"), std::to_string(port) + "\n");
    int health_port = 0;
    const std::unique_ptr<grpc::Server> health_server = ServeHealthOnly(flags, &health_port);
    // Cleared (waiting for a status change in progress) before the health server goes.
    struct ProbeReset {
      Health& health;
      ~ProbeReset() { health.SetProbe(nullptr); }
    } reset_probe{health};
    if (health_server) {
      health.SetProbe(health_server->GetHealthCheckService());
      spdlog::info("health alone (plaintext, no credentials) on {} (port {})", flags.GetString("health-listen"),
                   health_port);
    }
    if (!health_file.path.empty())
      WriteFileAtomically(health_file.path,
                          (health_server ? LocalAddress(flags.GetString("health-listen"), health_port)
                                         : LocalAddress(flags.GetString("listen"), port)) + "\n");

    ServeUntilStopped(signals, flags, security, service, health, bound_address, port, &server);
    Drain(flags, service, health, server.get(), health_server.get());
    spdlog::info("stopped");
    return 0;
  });
}
