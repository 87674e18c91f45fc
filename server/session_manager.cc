#include "server/session_manager.h"

#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include <grpcpp/grpcpp.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <sstream>

#include "core/eval/evaluation.h"
#include "core/util/timer.h"
#include "proto/convert.h"
#include "server/api_conversion.h"

namespace rigloc {

class Session {
 public:
  Session(std::string vehicle_id, RigCalibration rig, std::string rig_bytes,
          LocalizationMode mode, bool return_inliers, const PoseFusionOptions& fusion_options)
      : vehicle_id(std::move(vehicle_id)),
        rig(std::move(rig)),
        rig_bytes(std::move(rig_bytes)),
        mode(mode),
        return_inliers(return_inliers),
        fusion(this->rig, fusion_options) {}

  const std::string vehicle_id;
  const RigCalibration rig;
  const std::string rig_bytes;  // serialized v1::RigCalibration, to compare on resume
  const LocalizationMode mode;
  const bool return_inliers;

  std::mutex mutex;  // guards everything below
  PoseFusion fusion;
  std::shared_ptr<ResponseSink> sink;
  std::optional<RigFrame> waiting;
  bool scheduled = false;  // queued for or being localized by a worker
  bool closed = false;
  std::chrono::steady_clock::time_point last_activity = std::chrono::steady_clock::now();
  v1::SessionStats stats;
  std::vector<double> solve_ms;  // the last window optimizations
  std::vector<double> vio_ms;    // the last VIO updates (server side)

  void Send(v1::SessionResponse response) {
    if (sink) sink->Send(std::move(response));
  }
  void SendError(const std::string& message) {
    stats.set_errors(stats.errors() + 1);
    v1::SessionResponse response;
    response.mutable_error()->set_message(message);
    Send(std::move(response));
  }
};

namespace {

// Appends to a window of the last 10000 values (halved when full).
void KeepRecent(std::vector<double>* values, double value) {
  if (values->size() >= 10000) values->erase(values->begin(), values->begin() + 5000);
  values->push_back(value);
}

}  // namespace

bool SessionOptions::IsValid(std::string* error) const {
  std::ostringstream message;
  if (!(idle_timeout_s > 0)) message << "idle_timeout_s = " << idle_timeout_s << ". Violated constraint: idle_timeout_s > 0";
  else if (max_sessions < 1) message << "max_sessions = " << max_sessions << ". Violated constraint: max_sessions >= 1";
  else if (threads < 1) message << "threads = " << threads << ". Violated constraint: threads >= 1";
  else if (worker_nice < 0 || worker_nice > 19) message << "worker_nice = " << worker_nice << ". Violated constraint: 0 <= worker_nice <= 19";
  else if (max_features_per_camera < 1) message << "max_features_per_camera = 0. Violated constraint: max_features_per_camera >= 1";
  else if (!fusion.IsValid(error)) return false;
  else return true;
  if (error) *error = message.str();
  return false;
}

SessionManager::SessionManager(const Localizer& localizer, std::optional<Geodetic> geodetic_origin,
                               SessionOptions options)
    : localizer_(localizer), geodetic_origin_(geodetic_origin), options_(std::move(options)) {
  std::string error;
  RIGLOC_CHECK_INPUT(options_.IsValid(&error), "session options: ", error);
  for (int k = 0; k < options_.threads; ++k) workers_.emplace_back([this] { Work(); });
  reaper_ = std::thread([this] { Reap(); });
}

SessionManager::~SessionManager() {
  {
    std::lock_guard<std::mutex> lock(work_mutex_);
    stop_ = true;
  }
  work_ready_.notify_all();
  reaper_wake_.notify_all();
  for (std::thread& worker : workers_) worker.join();
  reaper_.join();
}

v1::SessionStats SessionManager::Stats(const Session& session) {
  v1::SessionStats stats = session.stats;
  if (session.sink) stats.set_responses_dropped(session.sink->dropped());
  if (!session.solve_ms.empty()) stats.set_window_solve_ms_median(Percentile(session.solve_ms, 0.5));
  if (!session.vio_ms.empty()) {
    stats.set_vio_update_ms_median(Percentile(session.vio_ms, 0.5));
    stats.set_vio_update_ms_p99(Percentile(session.vio_ms, 0.99));
  }
  return stats;
}

SessionManager::OpenResult SessionManager::Open(const v1::OpenSession& request,
                                                std::shared_ptr<ResponseSink> sink) {
  OpenResult result;
  const std::string& id = request.vehicle_id();
  auto fail = [&](grpc::StatusCode code, std::string message) {
    result.error_code = code;
    result.error = std::move(message);
    std::lock_guard<std::mutex> lock(totals_mutex_);
    ++refused_;
    return result;
  };
  if (id.empty() || id.size() > 128)
    return fail(grpc::StatusCode::INVALID_ARGUMENT, "open.vehicle_id must have 1..128 characters");
  std::string rig_bytes;
  if (request.has_rig()) request.rig().SerializeToString(&rig_bytes);
  std::shared_ptr<Session> session;
  std::shared_ptr<ResponseSink> previous_sink;
  {
    std::lock_guard<std::mutex> lock(sessions_mutex_);
    auto it = sessions_.find(id);
    if (it != sessions_.end()) {
      session = it->second;
      std::lock_guard<std::mutex> session_lock(session->mutex);
      if (request.has_rig() && rig_bytes != session->rig_bytes)
        return fail(grpc::StatusCode::INVALID_ARGUMENT,
                    "open.rig differs from the rig of vehicle '" + id +
                        "''s open session; close that session first or leave open.rig empty to "
                        "resume it");
      previous_sink = std::move(session->sink);
      session->sink = sink;
      session->last_activity = std::chrono::steady_clock::now();
      result.resumed = true;
    } else {
      if (sessions_.size() >= options_.max_sessions)
        return fail(grpc::StatusCode::RESOURCE_EXHAUSTED,
                    "the server holds its maximum of " + std::to_string(options_.max_sessions) +
                        " sessions");
      if (!request.has_rig())
        return fail(grpc::StatusCode::INVALID_ARGUMENT, "open.rig is missing (required for a new session)");
      try {
        RigCalibration rig = FromProto(request.rig(), "open.rig");
        const LocalizationMode mode =
            ModeFromProto(request.options().mode(), localizer_.options().mode, "open.options.mode");
        const bool return_inliers =
            !request.options().has_return_inliers() || request.options().return_inliers();
        session = std::make_shared<Session>(id, std::move(rig), rig_bytes, mode, return_inliers,
                                            options_.fusion);
      } catch (const InputError& error) {
        return fail(grpc::StatusCode::INVALID_ARGUMENT, error.what());
      }
      session->sink = sink;
      sessions_[id] = session;
    }
  }
  {
    std::lock_guard<std::mutex> lock(totals_mutex_);
    ++(result.resumed ? resumed_ : opened_);
  }
  if (previous_sink) {
    v1::SessionResponse closed;
    closed.mutable_closed()->set_reason("taken over by a new connection of vehicle '" + id + "'");
    previous_sink->Send(std::move(closed));
    previous_sink->End();
  }
  v1::SessionResponse opened;
  {
    std::lock_guard<std::mutex> lock(session->mutex);
    opened.mutable_opened()->set_vehicle_id(id);
    opened.mutable_opened()->set_resumed(result.resumed);
    opened.mutable_opened()->set_idle_timeout_s(options_.idle_timeout_s);
    *opened.mutable_opened()->mutable_stats() = Stats(*session);
    session->Send(std::move(opened));
  }
  spdlog::info("session '{}' {}", id, result.resumed ? "resumed" : "opened");
  result.session = std::move(session);
  return result;
}

void SessionManager::Handle(const std::shared_ptr<Session>& session,
                            const v1::SessionRequest& request) {
  const Timer timer;  // includes the wait for the session's lock
  std::unique_lock<std::mutex> lock(session->mutex);
  if (session->closed) return;
  session->last_activity = std::chrono::steady_clock::now();
  try {
    switch (request.message_case()) {
      case v1::SessionRequest::kFrame:
        HandleFrame(*session, request.frame(), session);
        break;
      case v1::SessionRequest::kVio:
        HandleVio(*session, request.vio());
        KeepRecent(&session->vio_ms, timer.ElapsedMs());
        break;
      case v1::SessionRequest::kGps:
        HandleGps(*session, request.gps());
        break;
      case v1::SessionRequest::kOpen:
        session->SendError("open: the session is already open");
        break;
      default:
        session->SendError("request: no message set (expected frame, vio, gps or close)");
        break;
    }
  } catch (const InputError& error) {
    session->SendError(error.what());
  }
}

void SessionManager::HandleFrame(Session& session, const v1::RigFrame& frame,
                                 std::shared_ptr<Session> shared) {
  session.stats.set_frames_received(session.stats.frames_received() + 1);
  RigFrame parsed;
  try {
    parsed = FromProto(frame, session.rig, "frame", options_.max_features_per_camera);
  } catch (const InputError& error) {
    std::ostringstream message;
    message << error.what() << " (frame t=" << frame.timestamp() << ")";
    throw InputError(message.str());
  }
  if (session.waiting) session.stats.set_frames_dropped(session.stats.frames_dropped() + 1);
  session.waiting = std::move(parsed);
  if (session.scheduled) return;
  session.scheduled = true;
  {
    std::lock_guard<std::mutex> lock(work_mutex_);
    work_.push_back(std::move(shared));
  }
  work_ready_.notify_one();
}

void SessionManager::HandleVio(Session& session, const v1::VioMotion& motion) {
  const VioMotion parsed = FromProto(motion, "vio");
  const FusedPose pose = session.fusion.AddVio(parsed);
  session.stats.set_vio_motions(session.stats.vio_motions() + 1);
  v1::SessionResponse response;
  ToProto(pose, response.mutable_fused());
  session.Send(std::move(response));
}

void SessionManager::HandleGps(Session& session, const v1::GpsFix& fix) {
  RIGLOC_CHECK_INPUT(fix.has_prior(), "gps.prior is missing");
  RIGLOC_CHECK_INPUT(std::isfinite(fix.timestamp()), "gps.timestamp must be finite");
  session.fusion.AddGps(fix.timestamp(), PriorFromProto(fix.prior(), geodetic_origin_, "gps.prior"));
  session.stats.set_gps_fixes(session.stats.gps_fixes() + 1);
}

void SessionManager::Close(const std::shared_ptr<Session>& session) {
  {
    std::lock_guard<std::mutex> lock(sessions_mutex_);
    auto it = sessions_.find(session->vehicle_id);
    if (it != sessions_.end() && it->second == session) sessions_.erase(it);
  }
  std::lock_guard<std::mutex> lock(session->mutex);
  session->closed = true;
  session->waiting.reset();
  v1::SessionResponse closed;
  closed.mutable_closed()->set_reason("closed by the client");
  *closed.mutable_closed()->mutable_stats() = Stats(*session);
  CountEnded(closed.closed().stats(), /*expired=*/false);
  session->Send(std::move(closed));
  session->sink.reset();
  spdlog::info("session '{}' closed", session->vehicle_id);
}

void SessionManager::Detach(const std::shared_ptr<Session>& session, const ResponseSink* sink) {
  std::lock_guard<std::mutex> lock(session->mutex);
  if (session->sink.get() != sink) return;  // already taken over by a new connection
  session->sink.reset();
  session->last_activity = std::chrono::steady_clock::now();
  if (!session->closed) spdlog::info("session '{}' detached", session->vehicle_id);
}

size_t SessionManager::ExpireIdle(std::chrono::steady_clock::time_point now) {
  std::vector<std::shared_ptr<Session>> expired;
  {
    std::lock_guard<std::mutex> lock(sessions_mutex_);
    for (auto it = sessions_.begin(); it != sessions_.end();) {
      std::lock_guard<std::mutex> session_lock(it->second->mutex);
      const double idle =
          std::chrono::duration<double>(now - it->second->last_activity).count();
      if (idle > options_.idle_timeout_s && !it->second->scheduled) {
        expired.push_back(it->second);
        it = sessions_.erase(it);
      } else {
        ++it;
      }
    }
  }
  for (const auto& session : expired) {
    std::lock_guard<std::mutex> lock(session->mutex);
    session->closed = true;
    CountEnded(Stats(*session), /*expired=*/true);
    if (session->sink) {
      v1::SessionResponse closed;
      std::ostringstream reason;
      reason << "expired: idle for more than " << options_.idle_timeout_s << " s";
      closed.mutable_closed()->set_reason(reason.str());
      *closed.mutable_closed()->mutable_stats() = Stats(*session);
      session->sink->Send(std::move(closed));
      session->sink->End();
      session->sink.reset();
    }
    spdlog::info("session '{}' expired", session->vehicle_id);
  }
  return expired.size();
}

namespace {

// Adds the counters of `from` to `to` (the latency fields are not counters).
void AddCounters(const v1::SessionStats& from, v1::SessionStats* to) {
  to->set_frames_received(to->frames_received() + from.frames_received());
  to->set_frames_localized(to->frames_localized() + from.frames_localized());
  to->set_frames_dropped(to->frames_dropped() + from.frames_dropped());
  to->set_localizations_succeeded(to->localizations_succeeded() + from.localizations_succeeded());
  to->set_fusion_accepted(to->fusion_accepted() + from.fusion_accepted());
  to->set_fusion_gated(to->fusion_gated() + from.fusion_gated());
  to->set_vio_motions(to->vio_motions() + from.vio_motions());
  to->set_gps_fixes(to->gps_fixes() + from.gps_fixes());
  to->set_errors(to->errors() + from.errors());
  to->set_responses_dropped(to->responses_dropped() + from.responses_dropped());
}

}  // namespace

void SessionManager::CountEnded(const v1::SessionStats& stats, bool expired) {
  std::lock_guard<std::mutex> lock(totals_mutex_);
  ++(expired ? expired_ : closed_);
  AddCounters(stats, &ended_);
}

void SessionManager::AddServerStats(v1::ServerStats* out) const {
  v1::SessionStats totals;
  std::vector<std::shared_ptr<Session>> live;
  {
    std::lock_guard<std::mutex> lock(sessions_mutex_);
    for (const auto& [id, session] : sessions_) live.push_back(session);
  }
  // Session locks one at a time, never under sessions_mutex_ or totals_mutex_ (the lock order
  // elsewhere is sessions -> session -> totals). A snapshot: a session that ends during the
  // call may be counted both live and ended.
  for (const auto& session : live) {
    std::lock_guard<std::mutex> lock(session->mutex);
    if (!session->closed) AddCounters(Stats(*session), &totals);
  }
  std::lock_guard<std::mutex> lock(totals_mutex_);
  AddCounters(ended_, &totals);
  out->set_sessions_live(live.size());
  out->set_sessions_opened(opened_);
  out->set_sessions_resumed(resumed_);
  out->set_sessions_closed(closed_);
  out->set_sessions_expired(expired_);
  out->set_sessions_refused(refused_);
  *out->mutable_session_totals() = totals;
}

size_t SessionManager::num_sessions() const {
  std::lock_guard<std::mutex> lock(sessions_mutex_);
  return sessions_.size();
}

void SessionManager::WaitIdle() const {
  std::unique_lock<std::mutex> lock(work_mutex_);
  work_done_.wait(lock, [this] { return work_.empty() && busy_ == 0; });
}

void SessionManager::Reap() {
  std::unique_lock<std::mutex> lock(work_mutex_);
  while (!stop_) {
    reaper_wake_.wait_for(lock, std::chrono::milliseconds(500));
    if (stop_) break;
    lock.unlock();
    ExpireIdle(std::chrono::steady_clock::now());
    lock.lock();
  }
}

void SessionManager::Work() {
  // Per thread on Linux: setpriority on the thread id; threads started from here inherit it.
  if (options_.worker_nice > 0 &&
      setpriority(PRIO_PROCESS, static_cast<id_t>(::syscall(SYS_gettid)), options_.worker_nice) != 0)
    spdlog::warn("session worker: could not lower its priority (nice {}): {}", options_.worker_nice,
                 std::strerror(errno));
  std::unique_lock<std::mutex> lock(work_mutex_);
  while (true) {
    work_ready_.wait(lock, [this] { return stop_ || !work_.empty(); });
    if (stop_) return;
    std::shared_ptr<Session> session = std::move(work_.front());
    work_.pop_front();
    ++busy_;
    lock.unlock();
    try {
      Localize(session);
    } catch (const std::exception& error) {
      // Not expected (inputs were validated); the session reports it and the server goes on.
      spdlog::error("session '{}': localization failed: {}", session->vehicle_id, error.what());
      std::lock_guard<std::mutex> session_lock(session->mutex);
      session->scheduled = false;
      session->SendError(std::string("frame: localization failed: ") + error.what());
    }
    lock.lock();
    --busy_;
    work_done_.notify_all();
  }
}

void SessionManager::Localize(const std::shared_ptr<Session>& session) {
  while (true) {
    RigFrame frame;
    std::optional<PosePrior> prior;
    bool predicted = false;
    {
      std::lock_guard<std::mutex> lock(session->mutex);
      if (!session->waiting || session->closed) {
        session->scheduled = false;
        return;
      }
      frame = std::move(*session->waiting);
      session->waiting.reset();
      prior = session->fusion.PriorFor(frame.timestamp, &predicted);
    }
    const LocalizationResult result =
        localizer_.Localize(session->rig, frame, session->mode, prior ? &*prior : nullptr);

    std::unique_lock<std::mutex> lock(session->mutex);
    v1::SessionStats& stats = session->stats;
    stats.set_frames_localized(stats.frames_localized() + 1);
    v1::SessionResponse response;
    v1::FrameResult* out = response.mutable_frame();
    ToProto(result, frame.timestamp, session->return_inliers, out->mutable_localization());
    out->set_prior(!prior ? v1::PRIOR_SOURCE_NONE
                          : predicted ? v1::PRIOR_SOURCE_PREDICTED : v1::PRIOR_SOURCE_GPS);
    if (result.success()) {
      stats.set_localizations_succeeded(stats.localizations_succeeded() + 1);
      std::vector<RayObservation> observations;
      observations.reserve(result.inliers.size());
      for (const InlierMatch& inlier : result.inliers) {
        const FeatureSet& features = frame.cameras[inlier.camera];
        RayObservation observation;
        observation.camera = inlier.camera;
        observation.ray_in_cam = session->rig.cameras[inlier.camera].camera.CamFromImg(
            Eigen::Vector2d(features.keypoints[2 * inlier.keypoint],
                                features.keypoints[2 * inlier.keypoint + 1]));
        observation.point_in_world = inlier.point_in_world;
        observations.push_back(observation);
      }
      FusionUpdate update = session->fusion.AddLocalization(
          frame.timestamp, result.rig_from_world, std::move(observations), /*optimize=*/false);
      if (session->fusion.needs_optimization()) {
        // Optimize a copy without the lock: VIO updates go on meanwhile.
        SlidingWindow window = session->fusion.window();
        const uint64_t generation = session->fusion.window_generation();
        lock.unlock();
        update.solve = window.Optimize();
        lock.lock();
        if (update.solve.usable) session->fusion.AdoptWindow(std::move(window), generation);
        KeepRecent(&session->solve_ms, update.solve.time_ms);
      }
      out->set_fusion(ToProto(update.decision));
      out->set_position_deviation_m(update.position_deviation_m);
      out->set_rotation_deviation_deg(update.rotation_deviation_deg);
      out->set_window_solve_ms(update.solve.time_ms);
      if (update.decision == FusionDecision::kAccepted ||
          update.decision == FusionDecision::kRestarted)
        stats.set_fusion_accepted(stats.fusion_accepted() + 1);
      if (update.decision == FusionDecision::kGated)
        stats.set_fusion_gated(stats.fusion_gated() + 1);
    } else {
      if (predicted) session->fusion.ReportPredictedPriorFailure();
      out->set_fusion(v1::FUSION_DECISION_NOT_LOCALIZED);
    }
    out->set_frames_dropped(stats.frames_dropped());
    ToProto(session->fusion.Current(), out->mutable_fused());
    out->set_vio_scale(session->fusion.window().vio_scale());
    out->set_vio_yaw_rate_bias_deg_per_s(session->fusion.window().yaw_rate_bias() * 180 / M_PI);
    session->Send(std::move(response));
  }
}

}  // namespace rigloc
