#include "core/fusion/fusion_front_end.h"

#include <algorithm>
#include <cmath>
#include <sstream>

#include "core/util/error.h"

namespace rigloc {
namespace {

constexpr double kDeg = M_PI / 180;
// The API's bounds of a prior (PosePrior::Check): predicted priors are capped to them.
constexpr double kMaxPriorPositionUncertainty = 10000;
constexpr double kMaxPriorCoordinate = 1e7;

Rigid3d LevelPose(const Eigen::Vector3d& position, double heading) {
  return Rigid3d(YawRotation(heading), position);
}

}  // namespace

bool PoseFusionOptions::IsValid(std::string* error) const {
  if (!window.IsValid(error)) return false;
  std::ostringstream message;
  auto require = [&](bool ok, const char* name, double value, const char* rule) {
    if (!ok && message.tellp() == 0)
      message << name << " = " << value << ". Violated constraint: " << rule;
  };
  require(gate_position_m > 0, "gate_position_m", gate_position_m, "gate_position_m > 0");
  require(gate_position_per_metre >= 0, "gate_position_per_metre", gate_position_per_metre, ">= 0");
  require(gate_rotation_deg > 0, "gate_rotation_deg", gate_rotation_deg, "gate_rotation_deg > 0");
  require(restart_after >= 2, "restart_after", restart_after, "restart_after >= 2");
  require(prior_position_m > 0, "prior_position_m", prior_position_m, "prior_position_m > 0");
  require(prior_position_per_metre >= 0, "prior_position_per_metre", prior_position_per_metre, ">= 0");
  require(prior_heading_deg > 0, "prior_heading_deg", prior_heading_deg, "prior_heading_deg > 0");
  require(prior_heading_per_second_deg >= 0, "prior_heading_per_second_deg",
          prior_heading_per_second_deg, ">= 0");
  require(prior_fallback_after >= 1, "prior_fallback_after", prior_fallback_after, ">= 1");
  require(max_gps_age > 0, "max_gps_age", max_gps_age, "max_gps_age > 0");
  require(vio_history > 0, "vio_history", vio_history, "vio_history > 0");
  require(max_vio_motions >= 2, "max_vio_motions", static_cast<double>(max_vio_motions), ">= 2");
  require(max_vio_speed_mps > 0 && std::isfinite(max_vio_speed_mps), "max_vio_speed_mps",
          max_vio_speed_mps, "0 < max_vio_speed_mps < inf");
  require(max_vio_turn_rate_deg_s > 0 && std::isfinite(max_vio_turn_rate_deg_s),
          "max_vio_turn_rate_deg_s", max_vio_turn_rate_deg_s, "0 < max_vio_turn_rate_deg_s < inf");
  require(max_vio_interval_s > 0 && std::isfinite(max_vio_interval_s), "max_vio_interval_s",
          max_vio_interval_s, "0 < max_vio_interval_s < inf");
  if (message.tellp() == 0) return true;
  if (error) *error = message.str();
  return false;
}

std::string PoseSourceName(PoseSource source) {
  switch (source) {
    case PoseSource::kNone: return "none";
    case PoseSource::kGps: return "gps";
    case PoseSource::kFused: return "fused";
  }
  return "?";
}

std::string FusionDecisionName(FusionDecision decision) {
  switch (decision) {
    case FusionDecision::kAccepted: return "accepted";
    case FusionDecision::kCandidate: return "candidate";
    case FusionDecision::kGated: return "gated";
    case FusionDecision::kRestarted: return "restarted";
    case FusionDecision::kDeferred: return "deferred";
    case FusionDecision::kStale: return "stale";
  }
  return "?";
}

FusionFrontEnd::FusionFrontEnd(const RigCalibration& rig, PoseFusionOptions options,
                               std::shared_ptr<const WindowSnapshot> snapshot)
    : num_cameras_(rig.cameras.size()), options_(options), snapshot_(std::move(snapshot)) {
  std::string error;
  RIGLOC_CHECK_INPUT(options_.IsValid(&error), "fusion options: ", error);
  RIGLOC_ASSERT(snapshot_ != nullptr);
}

void FusionFrontEnd::CheckPlausible(const VioMotion& motion, const std::string& field) const {
  const double dt = motion.timestamp_curr - motion.timestamp_prev;
  if (!(dt > 0) || !std::isfinite(dt)) return;  // VioBuffer::Add names this one
  RIGLOC_CHECK_INPUT(dt <= options_.max_vio_interval_s, field, ": the motion spans ", dt,
                     " s (timestamp_prev ", motion.timestamp_prev, " to timestamp_curr ",
                     motion.timestamp_curr, "), more than the plausible ",
                     options_.max_vio_interval_s, " s (max_vio_interval_s)");
  const Rigid3d& motion_pose = motion.prev_rig_from_curr_rig;
  if (!IsFiniteTransform(motion_pose)) return;  // VioBuffer::Add names this one
  const double metres = motion_pose.translation.norm();
  RIGLOC_CHECK_INPUT(metres <= options_.max_vio_speed_mps * dt + 1.0, field,
                     ".prev_rig_from_curr_rig.translation: ", metres, " m in ", dt, " s (",
                     metres / dt, " m/s) is beyond the plausible speed of ",
                     options_.max_vio_speed_mps, " m/s (max_vio_speed_mps)");
  const double degrees = RotationAngle(motion_pose.rotation, Eigen::Quaterniond::Identity()) / kDeg;
  RIGLOC_CHECK_INPUT(degrees <= options_.max_vio_turn_rate_deg_s * dt + 5.0, field,
                     ".prev_rig_from_curr_rig.rotation: ", degrees, " deg in ", dt, " s (",
                     degrees / dt, " deg/s) is beyond the plausible turn rate of ",
                     options_.max_vio_turn_rate_deg_s, " deg/s (max_vio_turn_rate_deg_s)");
}

FusedPose FusionFrontEnd::AddVio(const VioMotion& motion, const std::string& field) {
  CheckPlausible(motion, field);
  vio_.Add(motion, field);
  const double t = motion.timestamp_curr;
  if (tracking()) {
    const Rigid3d step = snapshot_->CorrectVio(motion.prev_rig_from_curr_rig,
                                               motion.timestamp_curr - motion.timestamp_prev);
    current_.world_from_rig = current_.world_from_rig * step;
    current_.timestamp = t;
    current_.seconds_since_node = t - snapshot_->newest_timestamp;
    current_.metres_since_node += step.translation.norm();
  } else {
    current_ = FusedPose();
    current_.timestamp = t;
    if (gps_ && std::abs(t - gps_->first) <= options_.max_gps_age) {
      const Rigid3d world_from_fix = LevelPose(gps_->second.position_in_world, gps_->second.heading);
      const auto since_fix = vio_.Integrate(gps_->first, t);
      current_.source = PoseSource::kGps;
      current_.world_from_rig = since_fix ? world_from_fix * since_fix->start_from_end : world_from_fix;
    }
  }
  TrimVio();
  return current_;
}

void FusionFrontEnd::TrimVio() {
  // Keep the VIO needed to link the next localization to the newest node (or candidates).
  double keep_from = vio_.latest_time() - options_.vio_history;
  if (tracking()) keep_from = std::min(keep_from, snapshot_->newest_timestamp);
  if (candidate_) keep_from = std::min(keep_from, candidate_->timestamp);
  if (!gated_.empty()) keep_from = std::min(keep_from, gated_.front().timestamp);
  if (deferred_) keep_from = std::min(keep_from, deferred_->timestamp);
  vio_.DropBefore(keep_from);
  while (vio_.size() > options_.max_vio_motions) vio_.PopOldest();
}

void FusionFrontEnd::AddGps(double timestamp, const PosePrior& gps, const std::string& field) {
  RIGLOC_CHECK_INPUT(std::isfinite(timestamp), field, ".timestamp must be finite");
  RIGLOC_CHECK_INPUT(!gps_ || timestamp >= gps_->first, field, ".timestamp = ", timestamp,
                     " is before the previous fix's ", gps_ ? gps_->first : 0.0,
                     " (fixes must come in time order)");
  gps.Check(field);
  gps_ = std::make_pair(timestamp, gps);
}

bool FusionFrontEnd::HasReleasable() const {
  return deferred_ && !vio_.empty() && vio_.latest_time() >= deferred_->timestamp - 1e-6;
}

std::optional<Localization> FusionFrontEnd::TakeReleasable() {
  if (!HasReleasable()) return std::nullopt;
  std::optional<Localization> released = std::move(deferred_);
  deferred_.reset();
  return released;
}

FusionFrontEnd::Decision FusionFrontEnd::Decide(Localization localization) {
  RIGLOC_CHECK_INPUT(std::isfinite(localization.timestamp), "localization: timestamp must be finite");
  RIGLOC_CHECK_INPUT(IsFiniteTransform(localization.rig_from_world),
                     "localization: rig_from_world is not finite");
  for (const RayObservation& observation : localization.observations)
    RIGLOC_CHECK_INPUT(observation.camera < num_cameras_ && observation.ray_in_cam.allFinite() &&
                           observation.point_in_world.allFinite(),
                       "localization: an inlier has a bad camera index or non-finite values");
  Decision decision;
  decision.update.timestamp = localization.timestamp;
  if (vio_.empty() || vio_.latest_time() < localization.timestamp - 1e-6) {
    deferred_ = std::move(localization);  // a newer one replaces an older deferred localization
    decision.update.decision = FusionDecision::kDeferred;
    return decision;
  }
  decision.update = Process(std::move(localization), &decision.command);
  return decision;
}

bool FusionFrontEnd::Consistent(const Rigid3d& predicted_world_from_rig,
                                const IntegratedMotion& motion, const Rigid3d& rig_from_world,
                                FusionUpdate* update) const {
  const Rigid3d world_from_rig = rig_from_world.Inverse();
  const double position_deviation =
      (world_from_rig.translation - predicted_world_from_rig.translation).norm();
  const double rotation_deviation =
      RotationAngle(world_from_rig.rotation, predicted_world_from_rig.rotation);
  update->position_deviation_m = position_deviation;
  update->rotation_deviation_deg = rotation_deviation / kDeg;
  const double max_position = options_.gate_position_m +
                              options_.gate_position_per_metre * motion.distance +
                              3 * std::sqrt(3.0) * motion.sigma_translation;
  const double max_rotation = options_.gate_rotation_deg * kDeg + 3 * motion.sigma_rotation;
  return position_deviation <= max_position && rotation_deviation <= max_rotation;
}

bool FusionFrontEnd::Consistent(const Localization& earlier, const Localization& later,
                                FusionUpdate* update) const {
  const auto motion = vio_.Integrate(earlier.timestamp, later.timestamp);
  if (!motion) return false;
  return Consistent(earlier.rig_from_world.Inverse() * motion->start_from_end, *motion,
                    later.rig_from_world, update);
}

void FusionFrontEnd::Restart(std::vector<Localization> localizations, WindowCommand* command) {
  command->kind = WindowCommand::Kind::kRestart;
  command->nodes.clear();
  for (size_t k = 0; k < localizations.size(); ++k) {
    NodeToAdd node;
    if (k > 0) {
      const auto integrated =
          vio_.Integrate(localizations[k - 1].timestamp, localizations[k].timestamp);
      RIGLOC_ASSERT(integrated.has_value());  // checked by Consistent()
      node.motion_from_previous = *integrated;
    }
    node.timestamp = localizations[k].timestamp;
    node.rig_from_world = localizations[k].rig_from_world;
    node.observations = std::move(localizations[k].observations);
    command->nodes.push_back(std::move(node));
  }
  gated_.clear();
  candidate_.reset();
  predicted_prior_failures_ = 0;
}

FusionUpdate FusionFrontEnd::Process(Localization localization, WindowCommand* command) {
  FusionUpdate update;
  update.timestamp = localization.timestamp;
  if (!tracking()) {
    if (candidate_ && localization.timestamp > candidate_->timestamp &&
        Consistent(*candidate_, localization, &update)) {
      std::vector<Localization> start;
      start.push_back(std::move(*candidate_));
      start.push_back(std::move(localization));
      Restart(std::move(start), command);
      update.decision = FusionDecision::kAccepted;
    } else {
      candidate_ = std::move(localization);
      update.decision = FusionDecision::kCandidate;
    }
    return update;
  }
  const WindowSnapshot& newest = *snapshot_;
  if (localization.timestamp <= newest.newest_timestamp + 1e-9) {
    update.decision = FusionDecision::kStale;
    return update;
  }
  const auto motion = vio_.Integrate(newest.newest_timestamp, localization.timestamp);
  if (!motion) {
    // A gap in the VIO: nothing links the localization to the window; start over from it.
    command->kind = WindowCommand::Kind::kClear;
    gated_.clear();
    candidate_ = std::move(localization);
    update.decision = FusionDecision::kCandidate;
    return update;
  }
  const Rigid3d predicted =
      newest.newest_rig_from_world.Inverse() *
      newest.CorrectVio(motion->start_from_end, localization.timestamp - newest.newest_timestamp);
  if (Consistent(predicted, *motion, localization.rig_from_world, &update)) {
    command->kind = WindowCommand::Kind::kAppend;
    NodeToAdd node;
    node.timestamp = localization.timestamp;
    node.rig_from_world = localization.rig_from_world;
    node.observations = std::move(localization.observations);
    node.motion_from_previous = *motion;
    command->nodes.push_back(std::move(node));
    gated_.clear();
    predicted_prior_failures_ = 0;
    update.decision = FusionDecision::kAccepted;
    return update;
  }
  ++predicted_prior_failures_;
  gated_.push_back(std::move(localization));
  if (gated_.size() > static_cast<size_t>(options_.restart_after)) gated_.erase(gated_.begin());
  update.decision = FusionDecision::kGated;
  if (gated_.size() == static_cast<size_t>(options_.restart_after)) {
    FusionUpdate check;
    bool agree = true;
    for (size_t k = 1; k < gated_.size() && agree; ++k)
      agree = Consistent(gated_[k - 1], gated_[k], &check);
    if (agree) {
      Restart(std::move(gated_), command);
      update.decision = FusionDecision::kRestarted;
    }
  }
  return update;
}

void FusionFrontEnd::Publish(std::shared_ptr<const WindowSnapshot> snapshot) {
  RIGLOC_ASSERT(snapshot != nullptr);
  snapshot_ = std::move(snapshot);
  if (!snapshot_->tracking) return;  // the pose stays GPS- or VIO-based until the next one
  const WindowSnapshot& newest = *snapshot_;
  current_ = FusedPose();
  current_.source = PoseSource::kFused;
  current_.timestamp = std::max(newest.newest_timestamp, vio_.latest_time());
  current_.world_from_rig = newest.newest_rig_from_world.Inverse();
  const auto since = vio_.Integrate(newest.newest_timestamp, current_.timestamp);
  if (since) {
    current_.world_from_rig =
        current_.world_from_rig *
        newest.CorrectVio(since->start_from_end, current_.timestamp - newest.newest_timestamp);
    current_.metres_since_node = newest.vio_scale * since->distance;
  }
  current_.seconds_since_node = current_.timestamp - newest.newest_timestamp;
}

std::optional<PosePrior> FusionFrontEnd::PriorFor(double timestamp, bool* predicted) const {
  if (predicted) *predicted = false;
  if (tracking() && options_.predict_prior &&
      predicted_prior_failures_ < options_.prior_fallback_after) {
    const WindowSnapshot& newest = *snapshot_;
    Rigid3d world_from_rig = current_.world_from_rig;
    double metres = current_.metres_since_node, seconds = current_.seconds_since_node;
    if (std::abs(timestamp - current_.timestamp) > 1e-6) {
      const auto since = timestamp >= newest.newest_timestamp
                             ? vio_.Integrate(newest.newest_timestamp, timestamp)
                             : std::nullopt;
      if (since) {
        world_from_rig = newest.newest_rig_from_world.Inverse() *
                         newest.CorrectVio(since->start_from_end, timestamp - newest.newest_timestamp);
        metres = newest.vio_scale * since->distance;
        seconds = timestamp - newest.newest_timestamp;
      }
      // Otherwise (the frame is ahead of the VIO) the latest pose stands, with wider bounds.
      else seconds += std::abs(timestamp - current_.timestamp);
    }
    PosePrior prior;
    prior.position_in_world = world_from_rig.translation;
    prior.heading = YawOf(world_from_rig.rotation);
    prior.position_uncertainty =
        std::min(options_.prior_position_m + options_.prior_position_per_metre * metres,
                 kMaxPriorPositionUncertainty);
    prior.heading_uncertainty = std::min(
        (options_.prior_heading_deg + options_.prior_heading_per_second_deg * seconds) * kDeg, M_PI);
    // A state that drifted out of the map's frame predicts nothing (the API refuses such priors).
    if (prior.position_in_world.allFinite() &&
        prior.position_in_world.cwiseAbs().maxCoeff() <= kMaxPriorCoordinate &&
        std::isfinite(prior.heading) && std::isfinite(prior.position_uncertainty) &&
        std::isfinite(prior.heading_uncertainty)) {
      if (predicted) *predicted = true;
      return prior;
    }
  }
  if (gps_ && std::abs(timestamp - gps_->first) <= options_.max_gps_age) return gps_->second;
  return std::nullopt;
}

}  // namespace rigloc
