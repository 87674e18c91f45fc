// The sessions of a server: vehicle id -> Session (server/session.h), with admission (a total
// and a per-peer limit; detached sessions are the first to go when a new vehicle needs a slot),
// resume, take-over, idle expiry, draining for shutdown, and the watchdog over localizations.
//
// Who owns what: the map of sessions and the counters are guarded by `mutex_` (never held while
// a session's own lock is taken, except in Open/ExpireIdle where the order is registry ->
// session); the localization pool runs the sessions' strands; the reaper thread expires idle
// sessions and checks the watchdog twice a second.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "core/util/executor.h"
#include "core/util/logging.h"
#include "core/util/strings.h"
#include "server/credentials.h"  // CheckVehicleId
#include "server/metrics.h"
#include "server/session.h"
#include "server/watchdog.h"

namespace rigloc {

class SessionRegistry {
 public:
  // Throws InputError for invalid options. `maps` (and `metrics`, which may be null) must
  // outlive the registry.
  // `store` (may be null: sessions in memory only) must outlive the registry; the registry
  // takes its lease-lost callback.
  SessionRegistry(const MapStore& maps, SessionOptions options, ServerMetrics* metrics = nullptr,
                  SessionStore* store = nullptr);
  // Ends every session (their streams end), then stops the pool and the reaper.
  ~SessionRegistry();

  // A new stream's id (never 0).
  StreamId NewStream() { return next_stream_++; }

  struct OpenResult {
    std::shared_ptr<Session> session;  // null on error
    bool resumed = false;
    // On error: INVALID_ARGUMENT (bad open message), RESOURCE_EXHAUSTED (too many sessions, in
    // all or for this peer), UNAVAILABLE (draining).
    int error_code = 0;  // grpc::StatusCode
    std::string error;
  };
  // Opens a session for `stream`, or resumes the vehicle's session (fusion state kept); a
  // session still attached to another stream is taken over (that stream ends). `peer` is the
  // client's address without its port (PeerAddress). Sends SessionOpened on `sink`.
  OpenResult Open(const v1::OpenSession& request, const std::string& peer, StreamId stream,
                  std::shared_ptr<ResponseSink> sink);
  // CloseSession from `stream`; the session is forgotten. False when the stream does not own it.
  bool Close(const std::shared_ptr<Session>& session, StreamId stream);

  // Ends sessions idle for longer than the idle timeout and detached ones older than the
  // detached timeout (the reaper calls this twice per second; tests call it directly).
  size_t ExpireIdle(std::chrono::steady_clock::time_point now);
  // Checks the watchdog: calls the stall callback when localizations start or stop running
  // past their budget (the reaper calls this; tests call it directly).
  void CheckWatchdog(std::chrono::steady_clock::time_point now);
  void SetStallCallback(std::function<void(bool stalled)> callback);

  // Draining: new opens are refused (UNAVAILABLE); every session ends with CLOSE_CODE_DRAINING
  // once the work already on its strand is done. Returns at once.
  void StartDrain();
  // Waits until every session has ended and the pool is idle, or until `deadline`. True when
  // drained.
  bool WaitDrained(std::chrono::steady_clock::time_point deadline) const;
  // Ends every session with CLOSE_CODE_MAP_CHANGED once the work on its strand is done (a
  // forced reload changed the map's frame). Returns how many it ends.
  size_t EndAllForMapChange(const std::string& reason);

  size_t num_sessions() const;
  // Waits until no localization is queued or running (tests).
  void WaitIdle() const { pool_.WaitIdle(); }
  Watchdog& watchdog() { return watchdog_; }
  ServerMetrics* metrics() const { return context_.metrics; }
  SessionStore* store() const { return context_.store; }
  WorkerPool& pool() { return pool_; }

  // The session fields of ServerStats (sessions_* and session_totals).
  void AddServerStats(v1::ServerStats* out) const;

 private:
  void CountEnded(const v1::SessionStats& stats, uint64_t* counter);  // takes mutex_
  OpenResult Refuse(OpenResult result, int code, std::string message, const std::string& peer);
  // The detached session of `peer` (or of anyone, when peer is empty) detached the longest;
  // under mutex_.
  std::map<std::string, std::shared_ptr<Session>>::iterator OldestDetached(
      const std::string& peer, const std::vector<std::shared_ptr<Session>>& excluded);
  // Admission of a new session of `peer`, under mutex_: the detached sessions to evict (oldest
  // first) so that it fits the limits, into *evicted; the refusal's message when it cannot fit.
  std::optional<std::string> AdmitLocked(const std::string& peer,
                                         std::vector<std::shared_ptr<Session>>* evicted);
  void Reap();
  struct StoredSession;
  // The vehicle's lease and stored snapshot (no registry lock held while Redis answers).
  StoredSession LookUpStore(const std::string& id, const std::string& rig_bytes);
  // The store refused a write of `id` under `generation`: the session (if still that one) ends.
  void OnLeaseLost(const std::string& id, uint64_t generation, const std::string& owner);

  const MapStore& maps_;
  const SessionOptions options_;
  WorkerPool pool_;
  Watchdog watchdog_;
  const SessionContext context_;
  std::atomic<StreamId> next_stream_{1};
  std::atomic<bool> draining_{false};  // set under mutex_ (Open checks it there)

  mutable std::mutex mutex_;  // guards sessions_, the counters, ended_, stalled_
  std::map<std::string, std::shared_ptr<Session>> sessions_;
  uint64_t opened_ = 0, resumed_ = 0, closed_ = 0, expired_ = 0, refused_ = 0, evicted_ = 0,
           drained_ = 0, map_changed_ = 0, moved_ = 0, region_left_ = 0;
  uint64_t overdue_ = 0;
  v1::SessionStats ended_;  // the counters of ended sessions, summed
  bool stalled_ = false;
  std::mutex callback_mutex_;  // guards on_stall_ and is held while it runs
  std::function<void(bool)> on_stall_;
  RateLimiter refusal_log_;

  std::mutex reaper_mutex_;  // guards stop_
  std::condition_variable reaper_wake_;
  bool stop_ = false;
  std::thread reaper_;
};

// The client's address of a gRPC peer string without its port ("ipv4:10.0.0.7:51234" ->
// "ipv4:10.0.0.7", "ipv6:[::1]:5000" -> "ipv6:[::1]").
std::string PeerAddress(const std::string& peer);


}  // namespace rigloc
