#include "server/session.h"

#include <spdlog/spdlog.h>

#include <cmath>
#include <sstream>

#include "core/pose/exposure_timing.h"
#include "core/util/logging.h"
#include "core/util/statistics.h"
#include "core/util/strings.h"
#include "core/util/timer.h"
#include "proto/convert.h"
#include "proto/service_convert.h"

namespace rigloc {
namespace {

using Clock = std::chrono::steady_clock;

// Appends to a window of the last 10000 values (halved when full).
void KeepRecent(std::vector<double>* values, double value) {
  if (values->size() >= 10000) values->erase(values->begin(), values->begin() + 5000);
  values->push_back(value);
}

}  // namespace

bool SessionOptions::IsValid(std::string* error) const {
  std::ostringstream message;
  if (!(idle_timeout_s > 0)) message << "idle_timeout_s = " << idle_timeout_s << ". Violated constraint: idle_timeout_s > 0";
  else if (!(detached_timeout_s > 0)) message << "detached_timeout_s = " << detached_timeout_s << ". Violated constraint: detached_timeout_s > 0";
  else if (max_sessions < 1) message << "max_sessions = " << max_sessions << ". Violated constraint: max_sessions >= 1";
  else if (max_sessions_per_peer < 1) message << "max_sessions_per_peer = 0. Violated constraint: max_sessions_per_peer >= 1";
  else if (threads < 1) message << "threads = " << threads << ". Violated constraint: threads >= 1";
  else if (worker_nice < 0 || worker_nice > 19) message << "worker_nice = " << worker_nice << ". Violated constraint: 0 <= worker_nice <= 19";
  else if (max_features_per_camera < 1) message << "max_features_per_camera = 0. Violated constraint: max_features_per_camera >= 1";
  else if (!(localization_budget_s > 0)) message << "localization_budget_s = " << localization_budget_s << ". Violated constraint: localization_budget_s > 0";
  else if (!fusion.IsValid(error)) return false;
  else return true;
  if (error) *error = message.str();
  return false;
}

Session::Session(std::string vehicle_id, std::string peer, RigCalibration rig,
                 std::string rig_bytes, LocalizationMode mode, bool return_inliers,
                 std::optional<double> ratio, const SessionContext& context)
    : vehicle_id_(std::move(vehicle_id)),
      peer_(std::move(peer)),
      rig_(std::move(rig)),
      rig_bytes_(std::move(rig_bytes)),
      mode_(mode),
      return_inliers_(return_inliers),
      ratio_(ratio),
      context_(context),
      map_frame_(context.maps->Current()->frame()),
      strand_(std::make_shared<Strand>(context.pool)),
      back_(rig_, context.options->fusion.window),
      front_(rig_, context.options->fusion, back_.snapshot()) {}

bool Session::closed() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return closed_;
}

bool Session::attached() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return owner_ != 0;
}

double Session::idle_seconds(Clock::time_point now) const {
  std::lock_guard<std::mutex> lock(mutex_);
  return std::chrono::duration<double>(now - last_activity_).count();
}

double Session::detached_seconds(Clock::time_point now) const {
  std::lock_guard<std::mutex> lock(mutex_);
  if (owner_ != 0) return -1;
  return std::chrono::duration<double>(now - detached_at_).count();
}

v1::SessionStats Session::Stats() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return StatsLocked();
}

v1::SessionStats Session::StatsLocked() const {
  v1::SessionStats stats = stats_;
  if (sink_) stats.set_responses_dropped(stats.responses_dropped() + sink_->dropped());
  if (!solve_ms_.empty()) stats.set_window_solve_ms_median(Percentile(solve_ms_, 0.5));
  if (!vio_ms_.empty()) {
    stats.set_vio_update_ms_median(Percentile(vio_ms_, 0.5));
    stats.set_vio_update_ms_p99(Percentile(vio_ms_, 0.99));
  }
  return stats;
}

void Session::Send(v1::SessionResponse response) {
  if (sink_) sink_->Send(std::move(response));
}

void Session::SendError(const std::string& message) {
  stats_.set_errors(stats_.errors() + 1);
  v1::SessionResponse response;
  response.mutable_error()->set_message(message);
  Send(std::move(response));
}

bool Session::Attach(StreamId stream, std::shared_ptr<ResponseSink> sink, const AttachInfo& info) {
  std::shared_ptr<ResponseSink> previous;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (closed_) return false;
    // A detached session's sink is gone; the previous owner's responses stop here.
    if (sink_) {
      // The dropped count of the old connection stays with the session.
      stats_.set_responses_dropped(stats_.responses_dropped() + sink_->dropped());
      previous = std::move(sink_);
    }
    owner_ = stream;
    sink_ = std::move(sink);
    last_activity_ = Clock::now();
    v1::SessionResponse opened;
    opened.mutable_opened()->set_vehicle_id(vehicle_id_);
    opened.mutable_opened()->set_resumed(info.resumed);
    opened.mutable_opened()->set_resumed_from(info.resumed_from);
    opened.mutable_opened()->set_note(info.note);
    opened.mutable_opened()->set_vio_until(front_.latest_vio_time());
    opened.mutable_opened()->set_idle_timeout_s(context_.options->idle_timeout_s);
    *opened.mutable_opened()->mutable_stats() = StatsLocked();
    Send(std::move(opened));
  }
  if (previous) {
    v1::SessionResponse closed;
    closed.mutable_closed()->set_reason("taken over by a new connection of vehicle '" +
                                        vehicle_id_ + "'");
    closed.mutable_closed()->set_code(v1::CLOSE_CODE_TAKEN_OVER);
    previous->Send(std::move(closed));
    previous->End();
  }
  return true;
}

void Session::Restore(const SessionSnapshot& snapshot) {
  RIGLOC_CHECK_INPUT(snapshot.rig_bytes == rig_bytes_, "session snapshot: of another rig than the session's");
  // The served map may have changed frame (a forced reload) since the snapshot was checked.
  RIGLOC_CHECK_INPUT(snapshot.map_frame == map_frame_, "session snapshot: written on a map in another frame (",
                     snapshot.map_frame, ")");
  WindowBackEnd back(rig_, context_.options->fusion.window);
  back.Restore(snapshot.back);
  FusionFrontEnd front(rig_, context_.options->fusion, back.snapshot());
  front.Restore(snapshot.front, back.snapshot());
  // Both checked: take them.
  back_ = std::move(back);
  std::lock_guard<std::mutex> lock(mutex_);
  front_ = std::move(front);
  stats_ = snapshot.stats;
  last_tile_ = snapshot.last_tile;
  last_tile_map_ = snapshot.last_tile_map;
  snapshot_sequence_ = snapshot.sequence;
  stored_nodes_ = std::set<std::string>(snapshot.node_ids.begin(), snapshot.node_ids.end());
}

SessionSnapshot Session::Snapshot() {
  SessionSnapshot snapshot;
  snapshot.vehicle_id = vehicle_id_;
  snapshot.rig_bytes = rig_bytes_;
  snapshot.mode = mode_;
  snapshot.return_inliers = return_inliers_;
  snapshot.ratio = ratio_;
  snapshot.map_frame = map_frame_;
  snapshot.last_tile = last_tile_;
  snapshot.last_tile_map = last_tile_map_;
  snapshot.back = back_.State();  // the strand's: no lock
  {
    std::lock_guard<std::mutex> lock(mutex_);
    snapshot.front = front_.State();
    snapshot.stats = stats_;
  }
  snapshot.sequence = ++snapshot_sequence_;
  snapshot.written_unix_s =
      std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
  return snapshot;
}

void Session::SaveSnapshot() {
  const uint64_t generation = lease_generation_.load();
  if (!context_.store || generation == 0 || ended_) return;
  const Timer timer;
  EncodedSnapshot encoded = EncodeSessionSnapshot(Snapshot());
  // Each node's observations are written once (the store refreshes their TTL with every
  // snapshot that names them), unless the store lost some.
  if (context_.store->TakeResendAll(vehicle_id_)) stored_nodes_.clear();
  std::vector<std::pair<std::string, std::string>> new_nodes;
  std::vector<std::string> ids;
  for (auto& [id, blob] : encoded.nodes) {
    ids.push_back(id);
    if (!stored_nodes_.count(id)) new_nodes.emplace_back(id, std::move(blob));
  }
  stored_nodes_ = std::set<std::string>(ids.begin(), ids.end());
  context_.store->CountEncode(timer.ElapsedMs());
  context_.store->Save(vehicle_id_, generation, std::move(encoded.bytes), std::move(new_nodes), std::move(ids));
}

bool Session::OwnedBy(StreamId stream) {
  if (owner_ == stream && !closed_) return true;
  stats_.set_refused(stats_.refused() + 1);
  return false;
}

void Session::PostToStrand(bool* posted, std::function<void()> task) {
  *posted = true;
  if (!strand_->Post(std::move(task))) *posted = false;  // the pool has stopped
}

bool Session::Handle(StreamId stream, const v1::SessionRequest& request) {
  const Clock::time_point arrival = Clock::now();
  bool owned = false;
  const char* kind = "other";
  switch (request.message_case()) {
    case v1::SessionRequest::kFrame:
      kind = "frame";
      owned = HandleFrame(stream, request.frame());
      break;
    case v1::SessionRequest::kVio:
      kind = "vio";
      owned = HandleVio(stream, request.vio(), arrival);
      break;
    case v1::SessionRequest::kGps:
      kind = "gps";
      owned = HandleGps(stream, request.gps());
      break;
    case v1::SessionRequest::kOpen:
      owned = HandleOther(stream, "open: the session is already open");
      break;
    default:
      owned = HandleOther(stream, "request: no message set (expected frame, vio, gps or close)");
  }
  if (context_.metrics)
    context_.metrics->ObserveSessionMessage(
        kind, std::chrono::duration<double>(Clock::now() - arrival).count());
  return owned;
}

bool Session::HandleOther(StreamId stream, const std::string& error) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (!OwnedBy(stream)) return false;
  last_activity_ = Clock::now();
  SendError(error);
  return true;
}

bool Session::HandleFrame(StreamId stream, const v1::RigFrame& frame) {
  // Parsed (a copy of up to max_features_per_camera descriptors per camera) outside the lock.
  std::optional<RigFrame> parsed;
  std::string error;
  try {
    parsed = FromProto(frame, rig_, "frame", context_.options->max_features_per_camera);
  } catch (const InputError& input_error) {
    std::ostringstream message;
    message << input_error.what() << " (frame t=" << frame.timestamp() << ")";
    error = message.str();
  }
  std::lock_guard<std::mutex> lock(mutex_);
  if (!OwnedBy(stream)) return false;
  last_activity_ = Clock::now();
  stats_.set_frames_received(stats_.frames_received() + 1);
  if (!parsed) {
    SendError(error);
    return true;
  }
  if (mailbox_) stats_.set_frames_dropped(stats_.frames_dropped() + 1);
  mailbox_ = std::move(parsed);
  if (!localize_posted_)
    PostToStrand(&localize_posted_, [self = shared_from_this()] { self->LocalizeNext(); });
  return true;
}

bool Session::HandleVio(StreamId stream, const v1::VioMotion& motion, Clock::time_point arrival) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (!OwnedBy(stream)) return false;
  last_activity_ = arrival;
  try {
    const FusedPose pose = front_.AddVio(FromProto(motion, "vio"), "vio");
    stats_.set_vio_motions(stats_.vio_motions() + 1);
    v1::SessionResponse response;
    ToProto(pose, response.mutable_fused());
    Send(std::move(response));
    // A localization that waited for this VIO is decided on the strand, never here.
    if (!release_posted_ && front_.HasReleasable())
      PostToStrand(&release_posted_, [self = shared_from_this()] { self->ReleaseDeferred(); });
  } catch (const InputError& error) {
    SendError(error.what());
  }
  KeepRecent(&vio_ms_, std::chrono::duration<double, std::milli>(Clock::now() - arrival).count());
  return true;
}

bool Session::LeaveIfOutsideRegion(const ServedMap& served, const Eigen::Vector3d& position) {
  const Region region = served.region();
  if (!region.enabled() || !position.allFinite()) return false;
  const Region next = served.RegionFor(position.head<2>());
  if (next == region) return false;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (closed_ || leaving_region_) return true;
    leaving_region_ = true;
  }
  char where[64];
  std::snprintf(where, sizeof(where), "(%.1f, %.1f)", position.x(), position.y());
  const std::string reason = "the vehicle is at " + std::string(where) + ", nearer the tiles of region " +
                             next.Name() + " than those of region " + region.Name() +
                             ", which this server serves: reconnect to region " + next.Name();
  {
    const LogFields fields(vehicle_id_);
    spdlog::info("session '{}': {}", EscapeForLog(vehicle_id_), reason);
  }
  EndAfterPendingWork(v1::CLOSE_CODE_REGION, reason, context_.on_region_left, next.Name());
  return true;
}

bool Session::EndIfMapChanged(const ServedMap& served) {
  if (served.frame() == map_frame_) return false;
  std::lock_guard<std::mutex> lock(mutex_);
  EndLocked(v1::CLOSE_CODE_MAP_CHANGED,
            "the server's map changed frame (a forced reload): reopen the session with the rig");
  return true;
}

bool Session::HandleGps(StreamId stream, const v1::GpsFix& fix) {
  const std::shared_ptr<const ServedMap> served = context_.maps->Current();
  if (EndIfMapChanged(*served)) return true;  // never converted through the new map's origin
  std::optional<PosePrior> prior;
  GpsSigmas sigmas;
  std::string error;
  try {
    RIGLOC_CHECK_INPUT(fix.has_prior(), "gps.prior is missing");
    RIGLOC_CHECK_INPUT(std::isfinite(fix.timestamp()), "gps.timestamp must be finite");
    prior = PriorFromProto(fix.prior(), served->geodetic_origin(), "gps.prior");
    if (fix.has_sigma_position_m()) sigmas.position_m = fix.sigma_position_m();
    if (fix.has_sigma_heading_deg()) sigmas.heading_rad = fix.sigma_heading_deg() * M_PI / 180;
  } catch (const InputError& input_error) {
    error = input_error.what();
  }
  std::unique_lock<std::mutex> lock(mutex_);
  if (!OwnedBy(stream)) return false;
  last_activity_ = Clock::now();
  if (!prior) {
    SendError(error);
    return true;
  }
  try {
    front_.AddGps(fix.timestamp(), *prior, "gps", sigmas);
    stats_.set_gps_fixes(stats_.gps_fixes() + 1);
  } catch (const InputError& input_error) {
    SendError(input_error.what());
    return true;
  }
  // Before tracking, the fix is where the vehicle is: one in another region is sent there.
  const bool tracking = front_.Current().source == PoseSource::kFused;
  lock.unlock();
  if (!tracking) LeaveIfOutsideRegion(*served, prior->position_in_world);
  return true;
}

void Session::Apply(FusionFrontEnd::Decision* decision) {
  ApplyDecision(&back_, decision, [this](std::shared_ptr<const WindowSnapshot> snapshot) {
    std::lock_guard<std::mutex> lock(mutex_);
    front_.Publish(std::move(snapshot));
  });
}

void Session::CountDecision(const FusionUpdate& update) {
  if (update.decision == FusionDecision::kAccepted || update.decision == FusionDecision::kRestarted)
    stats_.set_fusion_accepted(stats_.fusion_accepted() + 1);
  if (update.decision == FusionDecision::kGated) stats_.set_fusion_gated(stats_.fusion_gated() + 1);
  if (update.solve.time_ms > 0) {
    KeepRecent(&solve_ms_, update.solve.time_ms);
    if (context_.metrics) context_.metrics->ObserveWindowSolve(update.solve.time_ms / 1000);
  }
}

void Session::LocalizeNext() {
  RigFrame frame;
  std::optional<PosePrior> prior;
  bool predicted = false;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    localize_posted_ = false;
    if (closed_ || !mailbox_) return;
    frame = std::move(*mailbox_);
    mailbox_.reset();
    prior = front_.PriorFor(frame.timestamp, &predicted);
  }
  // A held localization the VIO has reached is decided before this newer one (as PoseFusion
  // does when the VIO arrives), so that it is neither replaced nor made stale by it.
  DecideReleased();
  // The map current now serves this localization to its end; one in another frame ends the
  // session instead (its priors and window are in the old frame).
  const std::shared_ptr<const ServedMap> served = context_.maps->Current();
  if (EndIfMapChanged(*served)) return;
  ServedResult served_result;
  LocalizationResult& result = served_result.result;
  try {
    std::ostringstream what;
    what << "session '" << vehicle_id_ << "' frame t=" << frame.timestamp;
    const Watchdog::Scope scope(context_.watchdog, what.str());
    const std::function<bool()> cancelled = [this] { return ended_.load(); };
    served_result = served->Localize(rig_, frame, mode_, prior ? &*prior : nullptr, &cancelled, ratio_,
                                     last_tile_map_ == served->id() ? last_tile_ : -1);
    if (served_result.tile_index >= 0) {
      last_tile_ = served_result.tile_index;
      last_tile_map_ = served->id();
    }
    if (context_.metrics && !ended_) context_.metrics->ObserveLocalization("session", result);
  } catch (const std::exception& error) {  // not expected: the frame was validated
    std::lock_guard<std::mutex> lock(mutex_);
    SendError(std::string("frame (t=") + std::to_string(frame.timestamp) +
              "): localization failed: " + error.what());
    return;
  }
  std::optional<FusionFrontEnd::Decision> decision;
  // A stated exposure delay (frame.exposure): the rays are where the rig was at the exposure, so
  // the window's node is at the timestamp plus the mean delay, the window estimates the offset
  // from it within the stated sigma (NodeExposure), and the gate's covariance has the delay's
  // spread along the rig's twist (the frame's own, else the VIO's); the reported localization is
  // moved to the frame's timestamp.
  std::optional<RigTwist> twist = frame.twist;
  if (result.success() && frame.exposure.stated() && !twist) {
    std::lock_guard<std::mutex> lock(mutex_);
    twist = front_.TwistAt(frame.timestamp + frame.exposure.delay_mean_s);
  }
  if (result.success()) {
    Localization localization{frame.timestamp + frame.exposure.delay_mean_s, result.rig_from_world, {},
                              std::nullopt, {}};
    if (result.uncertainty.valid) {
      localization.covariance = result.uncertainty.covariance;
      if (twist) *localization.covariance += ExposureDelayCovariance(frame.exposure, *twist);
    }
    localization.exposure.delay_mean_s = frame.exposure.delay_mean_s;
    if (twist && frame.exposure.delay_sigma_s > 0) {
      localization.exposure.delay_sigma_s = frame.exposure.delay_sigma_s;
      localization.exposure.twist = *twist;
    }
    // The rays the pose and its covariance came from (wider than the inliers when the
    // features are noisier than the threshold allows for: a window fitted to the truncated
    // inliers understates its uncertainty).
    const std::vector<InlierMatch>& rays =
        result.refinement_inliers.empty() ? result.inliers : result.refinement_inliers;
    localization.observations.reserve(rays.size());
    for (const InlierMatch& inlier : rays) {
      const FeatureSet& features = frame.cameras[inlier.camera];
      RayObservation observation;
      observation.camera = inlier.camera;
      observation.ray_in_cam = rig_.cameras[inlier.camera].camera.CamFromImg(Eigen::Vector2d(
          features.keypoints[2 * inlier.keypoint], features.keypoints[2 * inlier.keypoint + 1]));
      observation.point_in_world = inlier.point_in_world;
      localization.observations.push_back(observation);
    }
    std::lock_guard<std::mutex> lock(mutex_);
    if (closed_) return;
    decision = front_.Decide(std::move(localization));
  } else if (predicted) {
    std::lock_guard<std::mutex> lock(mutex_);
    front_.ReportPredictedPriorFailure();
  }
  if (decision) Apply(&*decision);

  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (closed_) return;
    stats_.set_frames_localized(stats_.frames_localized() + 1);
    if (decision) {
      stats_.set_localizations_succeeded(stats_.localizations_succeeded() + 1);
      CountDecision(decision->update);
    }
  }
  // Every decision changed the fusion's state: queued for the store (written by its thread).
  if (decision) SaveSnapshot();
  if (decision && served->region().enabled()) {
    std::optional<Eigen::Vector3d> fused;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (front_.Current().source == PoseSource::kFused) fused = front_.Current().world_from_rig.translation;
    }
    if (fused) LeaveIfOutsideRegion(*served, *fused);
  }

  std::lock_guard<std::mutex> lock(mutex_);
  if (closed_) return;
  v1::SessionResponse response;
  v1::FrameResult* out = response.mutable_frame();
  if (twist) MoveResultToFrameTimestamp(frame.exposure, *twist, &result);
  ToProto(served_result, frame.timestamp, return_inliers_, out->mutable_localization());
  out->set_prior(!prior ? v1::PRIOR_SOURCE_NONE
                        : predicted ? v1::PRIOR_SOURCE_PREDICTED : v1::PRIOR_SOURCE_GPS);
  if (decision) {
    const FusionUpdate& update = decision->update;
    out->set_fusion(ToProto(update.decision));
    out->set_position_deviation_m(update.position_deviation_m);
    out->set_rotation_deviation_deg(update.rotation_deviation_deg);
    out->set_gate_distance(update.gate_distance);
    out->set_gate_threshold(update.gate_threshold);
    out->set_window_solve_ms(update.solve.time_ms);
  } else {
    out->set_fusion(v1::FUSION_DECISION_NOT_LOCALIZED);
  }
  out->set_frames_dropped(stats_.frames_dropped());
  ToProto(front_.Current(), out->mutable_fused());
  out->set_vio_scale(front_.snapshot().vio_scale);
  out->set_vio_yaw_rate_bias_deg_per_s(front_.snapshot().yaw_rate_bias * 180 / M_PI);
  Send(std::move(response));
}

void Session::ReleaseDeferred() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    release_posted_ = false;
  }
  DecideReleased();
}

void Session::DecideReleased() {
  std::optional<FusionFrontEnd::Decision> decision;
  double frame_timestamp = 0;  // the localization's less its stated mean exposure delay
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (closed_) return;
    std::optional<Localization> localization = front_.TakeReleasable();
    if (!localization) return;
    frame_timestamp = localization->timestamp - localization->exposure.delay_mean_s;
    decision = front_.Decide(std::move(*localization));
  }
  Apply(&*decision);
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (closed_) return;
    CountDecision(decision->update);
    stats_.set_deferred_released(stats_.deferred_released() + 1);
  }
  SaveSnapshot();
  std::lock_guard<std::mutex> lock(mutex_);
  if (closed_) return;
  const FusionUpdate& update = decision->update;
  v1::SessionResponse response;
  v1::DeferredDecision* out = response.mutable_deferred();
  out->set_timestamp(frame_timestamp);
  out->set_fusion(ToProto(update.decision));
  out->set_position_deviation_m(update.position_deviation_m);
  out->set_rotation_deviation_deg(update.rotation_deviation_deg);
  out->set_gate_distance(update.gate_distance);
  out->set_gate_threshold(update.gate_threshold);
  out->set_window_solve_ms(update.solve.time_ms);
  ToProto(front_.Current(), out->mutable_fused());
  Send(std::move(response));
}

bool Session::Close(StreamId stream) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (owner_ != stream || closed_) {
    stats_.set_refused(stats_.refused() + 1);
    return false;
  }
  closed_ = true;
  ended_ = true;
  mailbox_.reset();
  v1::SessionResponse closed;
  closed.mutable_closed()->set_reason("closed by the client");
  closed.mutable_closed()->set_code(v1::CLOSE_CODE_CLIENT);
  *closed.mutable_closed()->mutable_stats() = StatsLocked();
  Send(std::move(closed));
  if (sink_) stats_.set_responses_dropped(stats_.responses_dropped() + sink_->dropped());
  sink_.reset();  // the stream ends itself after CloseSession
  owner_ = 0;
  if (context_.store && lease_generation_ != 0) context_.store->Release(vehicle_id_, lease_generation_);
  return true;
}

void Session::Detach(StreamId stream) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (owner_ != stream) return;  // already taken over or closed
  if (sink_) stats_.set_responses_dropped(stats_.responses_dropped() + sink_->dropped());
  sink_.reset();
  owner_ = 0;
  detached_at_ = last_activity_ = Clock::now();
}

void Session::EndLocked(v1::CloseCode code, const std::string& reason, const std::string& region) {
  if (closed_) return;
  closed_ = true;
  ended_ = true;
  mailbox_.reset();
  // The stored state goes with the session, except when it is to be resumed elsewhere
  // (draining, another region) or belongs to another replica now (moved).
  if (context_.store && lease_generation_ != 0 && code != v1::CLOSE_CODE_DRAINING &&
      code != v1::CLOSE_CODE_MOVED && code != v1::CLOSE_CODE_REGION)
    context_.store->Release(vehicle_id_, lease_generation_);
  if (!sink_) return;
  v1::SessionResponse closed;
  closed.mutable_closed()->set_reason(reason);
  closed.mutable_closed()->set_code(code);
  closed.mutable_closed()->set_reconnect(code == v1::CLOSE_CODE_DRAINING || code == v1::CLOSE_CODE_MAP_CHANGED ||
                                         code == v1::CLOSE_CODE_REGION);
  if (!region.empty()) closed.mutable_closed()->set_region(region);
  *closed.mutable_closed()->mutable_stats() = StatsLocked();
  sink_->Send(std::move(closed));
  sink_->End();
  stats_.set_responses_dropped(stats_.responses_dropped() + sink_->dropped());
  sink_.reset();
  owner_ = 0;
}

void Session::End(v1::CloseCode code, const std::string& reason) {
  std::lock_guard<std::mutex> lock(mutex_);
  EndLocked(code, reason);
}

void Session::EndAfterPendingWork(v1::CloseCode code, const std::string& reason,
                                  std::function<void(const v1::SessionStats&)> on_ended,
                                  const std::string& region) {
  auto end = [self = shared_from_this(), code, reason, on_ended = std::move(on_ended), region] {
    // A drained session (or one leaving the region) is resumed elsewhere from its latest
    // state, VIO included: written before the client is told to reconnect (at most 0.5 s on
    // this strand), or the next replica would load the one before.
    if (code == v1::CLOSE_CODE_DRAINING || code == v1::CLOSE_CODE_REGION) {
      self->SaveSnapshot();
      if (self->context_.store)
        self->context_.store->FlushVehicle(self->vehicle_id_, Clock::now() + std::chrono::milliseconds(500));
    }
    v1::SessionStats stats;
    bool ended = false;
    {
      std::lock_guard<std::mutex> lock(self->mutex_);
      ended = !self->closed_;
      if (ended) stats = self->StatsLocked();
      self->EndLocked(code, reason, region);
    }
    if (ended && on_ended) on_ended(stats);
  };
  if (!strand_->Post(end)) end();
}

}  // namespace rigloc
