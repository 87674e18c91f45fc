// One vehicle's session of the rigloc.v1.Localization/Session stream (docs/API.md, "Sessions";
// docs/ARCHITECTURE.md, "Sessions"), an actor on a strand of the shared localization pool.
//
// Who owns what:
//   - the window back end (WindowBackEnd: the sliding window and its solve) belongs to the
//     session's strand: only its tasks (localize the newest frame, decide a released deferred
//     localization) touch it, one at a time, so it has no lock;
//   - the front end (FusionFrontEnd: VIO, GPS, gate, camera-rate pose), the frame mailbox, the
//     owning stream and the statistics are guarded by `mutex_`, taken by stream threads for
//     each message and by strand tasks around the gate and the two snapshot hand-overs; it is
//     never held during a localization or a window solve;
//   - rig, mode and vehicle id are immutable.
// A VIO update therefore never waits for a solve: the solve runs on the strand, by construction.
//
// A session has one owning stream (StreamId). Messages from any other stream, e.g. one that was
// taken over, are refused and counted. A frame waits in a one-frame mailbox: a newer frame
// replaces it (counted as dropped), so a flood never grows a queue.
#pragma once

#include <atomic>
#include <chrono>
#include <functional>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "core/fusion/pose_fusion.h"
#include "core/geometry/geodetic.h"
#include "core/localizer/localizer.h"
#include "core/util/executor.h"
#include "rigloc/v1/rigloc.pb.h"
#include "server/map_store.h"
#include "server/metrics.h"
#include "server/session_snapshot.h"
#include "server/session_store.h"
#include "server/watchdog.h"

namespace rigloc {

// Where a session's responses go: the stream of its current connection. Send never blocks.
class ResponseSink {
 public:
  virtual ~ResponseSink() = default;
  virtual void Send(v1::SessionResponse response) = 0;
  // Ends the stream (status OK) after what was sent.
  virtual void End() = 0;
  // Responses dropped because the client did not read them fast enough.
  virtual size_t dropped() const { return 0; }
};

using StreamId = uint64_t;  // 0: no stream

struct SessionOptions {
  double idle_timeout_s = 30;
  // A session whose stream ended without CloseSession stays resumable this long (and is the
  // first to go when a new vehicle needs its slot).
  double detached_timeout_s = 10;
  size_t max_sessions = 1000;
  // Sessions held at once for one client address (vehicles behind one NAT share it).
  size_t max_sessions_per_peer = 256;
  int threads = 2;  // localization workers shared by all sessions
  // Nice value of the localization workers (and the RANSAC threads they start). > 0 lets the
  // stream threads that answer VIO updates go first (loopback VIO round-trip p99 ~1 ms lower),
  // but starves the workers when other work competes for the CPU (unary requests, other
  // processes): frames are dropped and the fused error grows. 0 (default) = equal priority.
  int worker_nice = 0;
  size_t max_features_per_camera = 20000;
  // The watchdog's budget for one localization: past it, health turns NOT_SERVING and the
  // session is named in the log until the localization ends.
  double localization_budget_s = 10;
  PoseFusionOptions fusion;

  bool IsValid(std::string* error) const;
};

// What every session shares (owned by the SessionRegistry).
struct SessionContext {
  const MapStore* maps = nullptr;  // each localization runs on the map current at its start
  const SessionOptions* options = nullptr;
  WorkerPool* pool = nullptr;
  Watchdog* watchdog = nullptr;
  ServerMetrics* metrics = nullptr;  // null: not measured (tests)
  SessionStore* store = nullptr;     // null: sessions live in memory only
  // Called with its stats when a session ends because its vehicle left the served region.
  std::function<void(const v1::SessionStats&)> on_region_left;
};

// How an open found the session (SessionOpened's fields).
struct AttachInfo {
  bool resumed = false;
  std::string resumed_from;  // "memory" or "store"
  std::string note;
};

class Session : public std::enable_shared_from_this<Session> {
 public:
  // Throws InputError for an invalid rig or options.
  Session(std::string vehicle_id, std::string peer, RigCalibration rig, std::string rig_bytes,
          LocalizationMode mode, bool return_inliers, std::optional<double> ratio,
          const SessionContext& context);

  // Gives the session to `stream` and sends SessionOpened on `sink`. The stream that owned it
  // before, if any, gets SessionClosed (TAKEN_OVER) and its stream ends. False (nothing sent)
  // when the session has ended meanwhile.
  bool Attach(StreamId stream, std::shared_ptr<ResponseSink> sink, const AttachInfo& info);
  // Takes the state of a stored snapshot (before the first Attach). Throws InputError when its
  // rig or map frame is not this session's or its state does not fit the rig; the session is
  // then as constructed.
  void Restore(const SessionSnapshot& snapshot);
  // The session's state as a snapshot (on the strand, or before the session is shared).
  SessionSnapshot Snapshot();
  // The session store's fencing generation of the vehicle's lease (0: none).
  uint64_t lease_generation() const { return lease_generation_.load(); }
  void set_lease_generation(uint64_t generation) { lease_generation_ = generation; }
  // A frame, VIO motion or GPS fix from `stream`. Bad input is answered with SessionError on the
  // session's sink; nothing throws. False when `stream` does not own the session (refused).
  bool Handle(StreamId stream, const v1::SessionRequest& request);
  // CloseSession from `stream`: SessionClosed with the final statistics. False when refused.
  bool Close(StreamId stream);
  // `stream` ended without CloseSession: the session stays resumable (detached).
  void Detach(StreamId stream);
  // Ends the session now (expired, evicted): SessionClosed on its stream, if attached, which
  // then ends. Frames not yet localized are dropped.
  void End(v1::CloseCode code, const std::string& reason);
  // Ends the session after the work already on its strand (draining: frames in flight finish);
  // `on_ended` then receives its final statistics.
  void EndAfterPendingWork(v1::CloseCode code, const std::string& reason,
                           std::function<void(const v1::SessionStats&)> on_ended,
                           const std::string& region = "");

  const std::string& vehicle_id() const { return vehicle_id_; }
  const std::string& peer() const { return peer_; }
  const std::string& rig_bytes() const { return rig_bytes_; }
  bool closed() const;
  bool attached() const;
  // Seconds since the last message, and since the stream detached (-1 while attached).
  double idle_seconds(std::chrono::steady_clock::time_point now) const;
  double detached_seconds(std::chrono::steady_clock::time_point now) const;
  v1::SessionStats Stats() const;

 private:
  void LocalizeNext();     // strand
  void ReleaseDeferred();  // strand
  // The gate's command on the back end (strand; takes mutex_ around the hand-overs).
  void Apply(FusionFrontEnd::Decision* decision);
  void CountDecision(const FusionUpdate& update);  // under mutex_
  void Send(v1::SessionResponse response);         // under mutex_
  void SendError(const std::string& message);      // under mutex_
  // Ends the session (CLOSE_CODE_MAP_CHANGED) when `served` is in another frame than the map it
  // was opened on; takes mutex_.
  bool EndIfMapChanged(const ServedMap& served);
  // under mutex_; `region`: CLOSE_CODE_REGION's region to reconnect to
  void EndLocked(v1::CloseCode code, const std::string& reason, const std::string& region = "");
  // --region: when `position` is nearer another region's tiles than the served region's, by more
  // than half the tiles' margin (ServedMap::RegionFor), ends the session after its pending work
  // with CLOSE_CODE_REGION naming that region, its state written to the store first. Returns
  // whether the session is leaving. Not under mutex_.
  bool LeaveIfOutsideRegion(const ServedMap& served, const Eigen::Vector3d& position);
  v1::SessionStats StatsLocked() const;            // under mutex_
  // Each acts only if `stream` still owns the open session (checked under the same lock).
  bool HandleFrame(StreamId stream, const v1::RigFrame& frame);
  bool HandleVio(StreamId stream, const v1::VioMotion& motion,
                 std::chrono::steady_clock::time_point arrival);
  bool HandleGps(StreamId stream, const v1::GpsFix& fix);
  bool HandleOther(StreamId stream, const std::string& error);
  bool OwnedBy(StreamId stream);  // under mutex_; counts a refusal
  // Strand: decides the held localization if the VIO has reached it (before any newer one).
  void DecideReleased();
  // Strand: writes the session's snapshot to the store (if any, and leased).
  void SaveSnapshot();
  // Strand: Post, resetting `posted` when the pool no longer runs tasks.
  void PostToStrand(bool* posted, std::function<void()> task);

  const std::string vehicle_id_;
  const std::string peer_;
  const RigCalibration rig_;
  const std::string rig_bytes_;  // serialized v1::RigCalibration, to compare on resume
  const LocalizationMode mode_;
  const bool return_inliers_;
  const std::optional<double> ratio_;  // the session's own 2D->3D ratio test (open.options.ratio)
  const SessionContext context_;
  // The frame (ServedMap::frame) of the map the session was opened on: its fused state lives in
  // it. A map in another frame (a forced reload) ends the session at its next frame or fix,
  // before anything is localized or converted on the new map.
  const std::string map_frame_;
  const std::shared_ptr<Strand> strand_;
  std::atomic<uint64_t> lease_generation_{0};
  uint64_t snapshot_sequence_ = 0;  // the strand's
  std::set<std::string> stored_nodes_;  // the strand's: node blobs handed to the store

  WindowBackEnd back_;  // the strand's
  // The strand's: on a tiled map, the tile the last pose came from and that map's id; a frame
  // without prior tries that tile and its neighbours first.
  int last_tile_ = -1;
  std::string last_tile_map_;

  mutable std::mutex mutex_;  // guards everything below
  FusionFrontEnd front_;
  std::shared_ptr<ResponseSink> sink_;
  StreamId owner_ = 0;
  bool closed_ = false;
  bool leaving_region_ = false;  // LeaveIfOutsideRegion posted the end
  std::atomic<bool> ended_{false};  // closed_, readable without the lock (cancels a localization)
  std::optional<RigFrame> mailbox_;
  bool localize_posted_ = false;  // a LocalizeNext is on the strand and has not taken the mailbox
  bool release_posted_ = false;   // likewise ReleaseDeferred
  std::chrono::steady_clock::time_point last_activity_ = std::chrono::steady_clock::now();
  std::chrono::steady_clock::time_point detached_at_ = last_activity_;
  v1::SessionStats stats_;
  std::vector<double> solve_ms_;  // the last window optimizations
  std::vector<double> vio_ms_;    // the last VIO updates (server side)
};

}  // namespace rigloc
