#include "core/fusion/pose_fusion.h"

#include <algorithm>
#include <cmath>
#include <sstream>

#include "core/util/error.h"

namespace rigloc {
namespace {

constexpr double kDeg = M_PI / 180;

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

PoseFusion::PoseFusion(const RigCalibration& rig, PoseFusionOptions options)
    : rig_(rig), options_(options), window_(rig, options.window) {
  std::string error;
  RIGLOC_CHECK_INPUT(options_.IsValid(&error), "fusion options: ", error);
}

FusedPose PoseFusion::AddVio(const VioMotion& motion, std::vector<FusionUpdate>* released) {
  vio_.Add(motion, "vio motion");
  const double t = motion.timestamp_curr;
  if (tracking()) {
    const Rigid3d step =
        window_.CorrectVio(motion.prev_rig_from_curr_rig, motion.timestamp_curr - motion.timestamp_prev);
    current_.world_from_rig = current_.world_from_rig * step;
    current_.timestamp = t;
    current_.seconds_since_node = t - window_.newest().timestamp;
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
  if (deferred_ && vio_.latest_time() >= deferred_->timestamp - 1e-6) {
    Pending pending = std::move(*deferred_);
    deferred_.reset();
    FusionUpdate update = Process(std::move(pending));
    if (released) released->push_back(update);
  }
  // Keep the VIO needed to link the next localization to the newest node (or candidates).
  double keep_from = vio_.latest_time() - options_.vio_history;
  if (tracking()) keep_from = std::min(keep_from, window_.newest().timestamp);
  if (candidate_) keep_from = std::min(keep_from, candidate_->timestamp);
  if (!gated_.empty()) keep_from = std::min(keep_from, gated_.front().timestamp);
  vio_.DropBefore(keep_from);
  while (vio_.size() > options_.max_vio_motions) vio_.PopOldest();
  return current_;
}

void PoseFusion::AddGps(double timestamp, const PosePrior& gps) {
  RIGLOC_CHECK_INPUT(std::isfinite(timestamp), "gps fix: timestamp must be finite");
  gps.Check("gps fix");
  gps_ = std::make_pair(timestamp, gps);
}

WindowSolveSummary PoseFusion::OptimizeWindow() {
  ++window_generation_;
  if (!optimize_) {
    needs_optimization_ = true;
    return WindowSolveSummary();
  }
  return window_.Optimize();
}

bool PoseFusion::AdoptWindow(SlidingWindow optimized, uint64_t generation) {
  if (generation != window_generation_) return false;
  window_ = std::move(optimized);
  needs_optimization_ = false;
  UpdateCurrent();
  return true;
}

FusionUpdate PoseFusion::AddLocalization(double timestamp, const Rigid3d& rig_from_world,
                                         std::vector<RayObservation> observations,
                                         bool optimize) {
  needs_optimization_ = false;
  RIGLOC_CHECK_INPUT(std::isfinite(timestamp), "localization: timestamp must be finite");
  RIGLOC_CHECK_INPUT(IsFiniteTransform(rig_from_world), "localization: rig_from_world is not finite");
  for (const RayObservation& observation : observations)
    RIGLOC_CHECK_INPUT(observation.camera < rig_.cameras.size() &&
                           observation.ray_in_cam.allFinite() &&
                           observation.point_in_world.allFinite(),
                       "localization: an inlier has a bad camera index or non-finite values");
  Pending pending{timestamp, rig_from_world, std::move(observations)};
  if (vio_.empty() || vio_.latest_time() < timestamp - 1e-6) {
    deferred_ = std::move(pending);  // a newer one replaces an older deferred localization
    FusionUpdate update;
    update.decision = FusionDecision::kDeferred;
    return update;
  }
  optimize_ = optimize;
  FusionUpdate update = Process(std::move(pending));
  optimize_ = true;
  return update;
}

bool PoseFusion::Consistent(const Rigid3d& predicted_world_from_rig,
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

bool PoseFusion::Consistent(const Pending& earlier, const Pending& later,
                            FusionUpdate* update) const {
  const auto motion = vio_.Integrate(earlier.timestamp, later.timestamp);
  if (!motion) return false;
  return Consistent(earlier.rig_from_world.Inverse() * motion->start_from_end, *motion,
                    later.rig_from_world, update);
}

void PoseFusion::Restart(std::vector<Pending> localizations, FusionUpdate* update) {
  window_.Clear();
  for (size_t k = 0; k < localizations.size(); ++k) {
    IntegratedMotion motion;
    if (k > 0) {
      const auto integrated =
          vio_.Integrate(localizations[k - 1].timestamp, localizations[k].timestamp);
      RIGLOC_ASSERT(integrated.has_value());  // checked by Consistent()
      motion = *integrated;
    }
    window_.AddNode(localizations[k].timestamp, localizations[k].rig_from_world,
                    std::move(localizations[k].observations), motion);
    ++nodes_added_;
  }
  update->solve = OptimizeWindow();
  gated_.clear();
  candidate_.reset();
  predicted_prior_failures_ = 0;
  UpdateCurrent();
}

FusionUpdate PoseFusion::Process(Pending localization) {
  FusionUpdate update;
  if (!tracking()) {
    if (candidate_ && localization.timestamp > candidate_->timestamp &&
        Consistent(*candidate_, localization, &update)) {
      std::vector<Pending> start;
      start.push_back(std::move(*candidate_));
      start.push_back(std::move(localization));
      Restart(std::move(start), &update);
      update.decision = FusionDecision::kAccepted;
    } else {
      candidate_ = std::move(localization);
      update.decision = FusionDecision::kCandidate;
    }
    return update;
  }
  const WindowNode& newest = window_.newest();
  if (localization.timestamp <= newest.timestamp + 1e-9) {
    update.decision = FusionDecision::kStale;
    return update;
  }
  const auto motion = vio_.Integrate(newest.timestamp, localization.timestamp);
  if (!motion) {
    // A gap in the VIO: nothing links the localization to the window; start over from it.
    window_.Clear();
    ++window_generation_;
    gated_.clear();
    candidate_ = std::move(localization);
    update.decision = FusionDecision::kCandidate;
    return update;
  }
  const Rigid3d predicted =
      newest.rig_from_world.Inverse() *
      window_.CorrectVio(motion->start_from_end, localization.timestamp - newest.timestamp);
  if (Consistent(predicted, *motion, localization.rig_from_world, &update)) {
    window_.AddNode(localization.timestamp, localization.rig_from_world,
                    std::move(localization.observations), *motion);
    ++nodes_added_;
    update.solve = OptimizeWindow();
    gated_.clear();
    predicted_prior_failures_ = 0;
    UpdateCurrent();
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
      const double position_deviation = update.position_deviation_m;
      const double rotation_deviation = update.rotation_deviation_deg;
      Restart(std::move(gated_), &update);
      gated_.clear();
      update.position_deviation_m = position_deviation;
      update.rotation_deviation_deg = rotation_deviation;
      update.decision = FusionDecision::kRestarted;
    }
  }
  return update;
}

void PoseFusion::UpdateCurrent() {
  const WindowNode& newest = window_.newest();
  current_ = FusedPose();
  current_.source = PoseSource::kFused;
  current_.timestamp = std::max(newest.timestamp, vio_.latest_time());
  current_.world_from_rig = newest.rig_from_world.Inverse();
  const auto since = vio_.Integrate(newest.timestamp, current_.timestamp);
  if (since) {
    current_.world_from_rig =
        current_.world_from_rig * window_.CorrectVio(since->start_from_end, current_.timestamp - newest.timestamp);
    current_.metres_since_node = window_.vio_scale() * since->distance;
  }
  current_.seconds_since_node = current_.timestamp - newest.timestamp;
}

FusedPose PoseFusion::Current() const { return current_; }

std::optional<PosePrior> PoseFusion::PriorFor(double timestamp, bool* predicted) const {
  if (predicted) *predicted = false;
  if (tracking() && options_.predict_prior &&
      predicted_prior_failures_ < options_.prior_fallback_after) {
    const WindowNode& newest = window_.newest();
    Rigid3d world_from_rig = current_.world_from_rig;
    double metres = current_.metres_since_node, seconds = current_.seconds_since_node;
    if (std::abs(timestamp - current_.timestamp) > 1e-6) {
      const auto since = timestamp >= newest.timestamp
                             ? vio_.Integrate(newest.timestamp, timestamp)
                             : std::nullopt;
      if (since) {
        world_from_rig = newest.rig_from_world.Inverse() *
                         window_.CorrectVio(since->start_from_end, timestamp - newest.timestamp);
        metres = window_.vio_scale() * since->distance;
        seconds = timestamp - newest.timestamp;
      }
      // Otherwise (the frame is ahead of the VIO) the latest pose stands, with wider bounds.
      else seconds += std::abs(timestamp - current_.timestamp);
    }
    PosePrior prior;
    prior.position_in_world = world_from_rig.translation;
    prior.heading = YawOf(world_from_rig.rotation);
    prior.position_uncertainty = options_.prior_position_m + options_.prior_position_per_metre * metres;
    prior.heading_uncertainty =
        (options_.prior_heading_deg + options_.prior_heading_per_second_deg * seconds) * kDeg;
    if (predicted) *predicted = true;
    return prior;
  }
  if (gps_ && std::abs(timestamp - gps_->first) <= options_.max_gps_age) return gps_->second;
  return std::nullopt;
}

}  // namespace rigloc
