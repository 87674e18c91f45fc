// Per-vehicle sessions of the rigloc.v1.Localization/Session stream (docs/API.md, "Sessions").
//
// A session belongs to one vehicle (vehicle_id): its rig, its PoseFusion state (core/fusion) and
// at most two frames: one being localized and one waiting. A newer frame replaces the waiting
// one (counted as dropped), so a flood never grows a queue. Frames are localized on the
// manager's worker threads, shared by all sessions; a session's frames are localized one at a
// time, in order. VIO motions and GPS fixes are handled at once on the caller's thread; the
// window optimization after a localization runs on a copy outside the session's lock, so VIO
// updates never wait for it.
//
// Sessions are isolated: every failure of a message is reported to its own session only. A
// session whose stream ends without CloseSession is detached and can be resumed by the same
// vehicle_id; any session idle (no message) for idle_timeout_s is closed and forgotten.
#pragma once

#include <chrono>
#include <condition_variable>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "core/fusion/pose_fusion.h"
#include "core/geometry/geodetic.h"
#include "core/localizer/localizer.h"
#include "rigloc/v1/rigloc.pb.h"

namespace rigloc {

// Where a session's responses go: the stream of its current connection. Send never blocks.
class ResponseSink {
 public:
  virtual ~ResponseSink() = default;
  virtual void Send(v1::SessionResponse response) = 0;
  // Ends the stream after what was sent (session expired or taken over).
  virtual void End() = 0;
  // Responses dropped because the client did not read them fast enough.
  virtual size_t dropped() const { return 0; }
};

struct SessionOptions {
  double idle_timeout_s = 30;
  size_t max_sessions = 1000;
  int threads = 2;  // localization workers shared by all sessions
  // Nice value of the localization workers (and the RANSAC threads they start). > 0 lets the
  // stream threads that answer VIO updates go first (loopback VIO round-trip p99 ~1 ms lower),
  // but starves the workers when other work competes for the CPU (unary requests, other
  // processes): frames are dropped and the fused error grows. 0 (default) = equal priority.
  int worker_nice = 0;
  size_t max_features_per_camera = 20000;
  PoseFusionOptions fusion;

  bool IsValid(std::string* error) const;
};

class Session;

class SessionManager {
 public:
  // Throws InputError for invalid options. `localizer` must outlive the manager.
  SessionManager(const Localizer& localizer, std::optional<Geodetic> geodetic_origin,
                 SessionOptions options);
  ~SessionManager();

  struct OpenResult {
    std::shared_ptr<Session> session;  // null on error
    bool resumed = false;
    // On error: INVALID_ARGUMENT (bad open message), RESOURCE_EXHAUSTED (too many sessions).
    int error_code = 0;  // grpc::StatusCode
    std::string error;
  };
  // Opens a session, or resumes the vehicle's session (fusion state kept); a session still
  // attached to another connection is taken over (that stream ends). Sends SessionOpened.
  OpenResult Open(const v1::OpenSession& request, std::shared_ptr<ResponseSink> sink);

  // One message of an open session (frame, vio or gps). Bad input is answered with
  // SessionError on the session's sink; nothing throws.
  void Handle(const std::shared_ptr<Session>& session, const v1::SessionRequest& request);
  // CloseSession: sends SessionClosed with the final statistics and forgets the session.
  void Close(const std::shared_ptr<Session>& session);
  // The connection ended without CloseSession: the session stays resumable until it expires.
  void Detach(const std::shared_ptr<Session>& session, const ResponseSink* sink);

  // Closes sessions idle for longer than the timeout (the manager's own thread calls this
  // twice per second; tests call it directly). Returns how many.
  size_t ExpireIdle(std::chrono::steady_clock::time_point now);
  size_t num_sessions() const;
  // Waits until no frame is waiting or being localized (tests, shutdown).
  void WaitIdle() const;

  static v1::SessionStats Stats(const Session& session);
  // The session fields of ServerStats (sessions_* and session_totals).
  void AddServerStats(v1::ServerStats* out) const;

 private:
  void Work();
  void Localize(const std::shared_ptr<Session>& session);
  void HandleFrame(Session& session, const v1::RigFrame& frame, std::shared_ptr<Session> shared);
  void HandleVio(Session& session, const v1::VioMotion& motion);
  void HandleGps(Session& session, const v1::GpsFix& fix);
  void Reap();

  const Localizer& localizer_;
  std::optional<Geodetic> geodetic_origin_;
  SessionOptions options_;

  mutable std::mutex sessions_mutex_;
  std::map<std::string, std::shared_ptr<Session>> sessions_;

  // Server-wide counters; `ended_` sums the statistics of closed and expired sessions.
  mutable std::mutex totals_mutex_;
  uint64_t opened_ = 0, resumed_ = 0, closed_ = 0, expired_ = 0, refused_ = 0;
  v1::SessionStats ended_;
  void CountEnded(const v1::SessionStats& stats, bool expired);

  mutable std::mutex work_mutex_;
  std::condition_variable work_ready_;   // workers only
  std::condition_variable reaper_wake_;  // the reaper only (stop)
  mutable std::condition_variable work_done_;
  std::deque<std::shared_ptr<Session>> work_;
  size_t busy_ = 0;
  bool stop_ = false;
  std::vector<std::thread> workers_;
  std::thread reaper_;
};

}  // namespace rigloc
