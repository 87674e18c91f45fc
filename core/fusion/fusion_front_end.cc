#include "core/fusion/fusion_front_end.h"

#include <algorithm>
#include <cmath>
#include <sstream>

#include <Eigen/Eigenvalues>

#include "core/io/vio_twist.h"
#include "core/pose/exposure_timing.h"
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
  require(gate_chi_square > 0 && std::isfinite(gate_chi_square), "gate_chi_square", gate_chi_square,
          "0 < gate_chi_square < inf");
  require(prior_sigmas > 0 && std::isfinite(prior_sigmas), "prior_sigmas", prior_sigmas,
          "0 < prior_sigmas < inf");
  require(gps_tilt_sigma_deg > 0 && gps_tilt_sigma_deg <= 180, "gps_tilt_sigma_deg",
          gps_tilt_sigma_deg, "0 < gps_tilt_sigma_deg <= 180");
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
    if (current_covariance_)
      current_covariance_ = PropagateStateCovariance(*current_covariance_, step, snapshot_->vio_scale,
                                                     motion.timestamp_curr - motion.timestamp_prev,
                                                     motion.sigma_translation, motion.sigma_rotation, Walks());
  } else {
    current_ = FusedPose();
    current_.timestamp = t;
    current_covariance_.reset();
    if (gps_ && std::abs(t - gps_->first) <= options_.max_gps_age) {
      const Rigid3d world_from_fix = LevelPose(gps_->second.position_in_world, gps_->second.heading);
      const auto since_fix = vio_.Integrate(gps_->first, t);
      current_.source = PoseSource::kGps;
      current_.world_from_rig = since_fix ? world_from_fix * since_fix->start_from_end : world_from_fix;
      current_covariance_ = GpsCovariance();
      if (since_fix)
        current_covariance_ = PropagateStateCovariance(*current_covariance_, since_fix->start_from_end, 1,
                                                       std::abs(t - gps_->first), since_fix->sigma_translation,
                                                       since_fix->sigma_rotation, Walks());
    }
  }
  UpdateCurrentUncertainty();
  TrimVio();
  return current_;
}

StateCovariance PropagateStateCovariance(const StateCovariance& start, const Rigid3d& corrected,
                                         double scale, double dt, double sigma_translation,
                                         double sigma_rotation, const VioWalks& walks) {
  // [dtheta; dp]_end = A [dtheta; dp]_start + (the scale's and bias' effect on the motion) +
  // the motion's own noise (per axis, isotropic, so in any frame).
  Eigen::Matrix<double, 8, 8> F = Eigen::Matrix<double, 8, 8>::Identity();
  F.topLeftCorner<6, 6>() = RightPerturbationTransport(corrected);
  const Eigen::Matrix3d Rt = corrected.RotationMatrix().transpose();
  const Eigen::Vector3d z = Eigen::Vector3d::UnitZ();
  // Scale: t = s t_vio; a change ds moves the end by t / s in the start frame.
  if (scale > 0) F.block<3, 1>(3, 6) = Rt * corrected.translation / scale;
  // Yaw-rate bias (CorrectVioMotion): R Rz(-b dt) turns the end by -dt about its z, and
  // Rz(-b dt / 2) t moves it by -dt / 2 z x t in the start frame.
  F.block<3, 1>(0, 7) = -dt * z;
  F.block<3, 1>(3, 7) = Rt * (-0.5 * dt * z.cross(corrected.translation));
  StateCovariance propagated = F * start * F.transpose();
  // The scale and bias walk on while no node comes (the window widens them the same way).
  propagated(6, 6) += walks.scale * walks.scale * std::abs(dt);
  propagated(7, 7) += walks.yaw_rate_bias * walks.yaw_rate_bias * std::abs(dt);
  for (int i = 0; i < 3; ++i) {
    propagated(i, i) += sigma_rotation * sigma_rotation;
    propagated(3 + i, 3 + i) += sigma_translation * sigma_translation;
  }
  const StateCovariance symmetric = 0.5 * (propagated + propagated.transpose());
  return symmetric;
}

void FusionFrontEnd::UpdateCurrentUncertainty() {
  // The VIO's own sigmas and the window's scale and bias uncertainty, without the window's
  // VIO floors: those weight the solve against VIO error that is not white, which the state's
  // scale and yaw-rate bias (and their covariance) stand for here. The gate keeps them.
  current_.uncertainty = PoseUncertainty();
  if (!current_covariance_ || current_.source == PoseSource::kNone) return;
  current_.uncertainty =
      UncertaintyFromCovariance(current_covariance_->topLeftCorner<6, 6>(), current_.world_from_rig);
}

VioWalks FusionFrontEnd::Walks() const {
  VioWalks walks;
  if (options_.window.estimate_vio_scale) walks.scale = options_.window.vio_scale_walk;
  if (options_.window.estimate_yaw_rate_bias) walks.yaw_rate_bias = options_.window.yaw_rate_bias_walk;
  return walks;
}

StateCovariance FusionFrontEnd::GpsCovariance() const {
  // The levelled fix in its own rig frame: roll and pitch from gps_tilt_sigma_deg, heading about
  // z, the position isotropic; the VIO's scale and bias at their priors.
  const PosePrior& fix = gps_->second;
  const double sigma_p = gps_sigmas_.position_m > 0 ? gps_sigmas_.position_m : fix.position_uncertainty / 3;
  const double sigma_h = gps_sigmas_.heading_rad > 0 ? gps_sigmas_.heading_rad : fix.heading_uncertainty / 3;
  const double sigma_tilt = options_.gps_tilt_sigma_deg * kDeg;
  StateCovariance covariance = StateCovariance::Zero();
  Eigen::Matrix<double, 8, 1> sigmas;
  sigmas << sigma_tilt, sigma_tilt, sigma_h, sigma_p, sigma_p, sigma_p,
      options_.window.estimate_vio_scale ? options_.window.vio_scale_sigma : 0.0,
      options_.window.estimate_yaw_rate_bias ? options_.window.yaw_rate_bias_sigma : 0.0;
  // Floors keep a fix stated as exact (bounds 0) positive definite.
  for (int i = 0; i < 6; ++i) covariance(i, i) = std::max(sigmas[i] * sigmas[i], 1e-12);
  covariance(6, 6) = sigmas[6] * sigmas[6];
  covariance(7, 7) = sigmas[7] * sigmas[7];
  return covariance;
}

FrontEndState FusionFrontEnd::State() const {
  FrontEndState state;
  // Only the VIO that anything to come can integrate: from the newest node, the held
  // localizations and the GPS fix on (every Integrate starts at one of those; a localization
  // before the newest node is stale), and always the latest motion. Older motions only wait to
  // be trimmed, so the restored front end's answers are the same bit for bit.
  double from = vio_.latest_time();
  if (tracking()) from = std::min(from, snapshot_->newest_timestamp);
  if (candidate_) from = std::min(from, candidate_->timestamp);
  if (!gated_.empty()) from = std::min(from, gated_.front().timestamp);
  if (deferred_) from = std::min(from, deferred_->timestamp);
  // The fix is integrated from while not tracking (also after the window clears), up to its age.
  if (gps_ && vio_.latest_time() - gps_->first <= options_.max_gps_age) from = std::min(from, gps_->first);
  for (const VioMotion& motion : vio_.motions())
    if (motion.timestamp_curr > from - 1e-6 || &motion == &vio_.motions().back()) state.vio.push_back(motion);
  state.candidate = candidate_;
  state.gated = gated_;
  state.deferred = deferred_;
  state.gps = gps_;
  state.gps_sigmas = gps_sigmas_;
  state.current = current_;
  state.current_covariance = current_covariance_;
  state.predicted_prior_failures = predicted_prior_failures_;
  return state;
}

void FusionFrontEnd::Restore(FrontEndState state, std::shared_ptr<const WindowSnapshot> snapshot) {
  RIGLOC_ASSERT(snapshot != nullptr);
  auto check = [&](const Localization& localization, const std::string& what) {
    RIGLOC_CHECK_INPUT(std::isfinite(localization.timestamp) && IsFiniteTransform(localization.rig_from_world),
                       what, ": non-finite timestamp or pose");
    RIGLOC_CHECK_INPUT(!localization.covariance || localization.covariance->allFinite(), what,
                       ": non-finite covariance");
    for (const RayObservation& observation : localization.observations)
      RIGLOC_CHECK_INPUT(observation.camera < num_cameras_ && observation.ray_in_cam.allFinite() &&
                             observation.point_in_world.allFinite(),
                         what, ": an observation through camera ", observation.camera, " of a rig of ",
                         num_cameras_, " or a non-finite ray or point");
  };
  if (state.candidate) check(*state.candidate, "front end: the candidate");
  for (const Localization& gated : state.gated) check(gated, "front end: a gated localization");
  if (state.deferred) check(*state.deferred, "front end: the deferred localization");
  if (state.gps) {
    RIGLOC_CHECK_INPUT(std::isfinite(state.gps->first), "front end: the GPS fix's timestamp is not finite");
    state.gps->second.Check("front end: the GPS fix");
  }
  RIGLOC_CHECK_INPUT(std::isfinite(state.gps_sigmas.position_m) && state.gps_sigmas.position_m >= 0 &&
                         std::isfinite(state.gps_sigmas.heading_rad) && state.gps_sigmas.heading_rad >= 0,
                     "front end: the GPS sigmas are not finite and >= 0");
  RIGLOC_CHECK_INPUT(std::isfinite(state.current.timestamp) && IsFiniteTransform(state.current.world_from_rig) &&
                         std::isfinite(state.current.seconds_since_node) &&
                         std::isfinite(state.current.metres_since_node),
                     "front end: the current pose is not finite");
  RIGLOC_CHECK_INPUT(!state.current_covariance || state.current_covariance->allFinite(),
                     "front end: the current covariance is not finite");
  RIGLOC_CHECK_INPUT(state.predicted_prior_failures >= 0, "front end: predicted_prior_failures = ",
                     state.predicted_prior_failures, " < 0");
  VioBuffer vio;
  vio.Restore(state.vio, "front end: VIO");
  vio_ = std::move(vio);
  snapshot_ = std::move(snapshot);
  candidate_ = std::move(state.candidate);
  gated_ = std::move(state.gated);
  deferred_ = std::move(state.deferred);
  gps_ = std::move(state.gps);
  gps_sigmas_ = state.gps_sigmas;
  current_ = state.current;
  current_covariance_ = state.current_covariance;
  predicted_prior_failures_ = state.predicted_prior_failures;
  UpdateCurrentUncertainty();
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

void FusionFrontEnd::AddGps(double timestamp, const PosePrior& gps, const std::string& field,
                            GpsSigmas sigmas) {
  RIGLOC_CHECK_INPUT(std::isfinite(timestamp), field, ".timestamp must be finite");
  // A fix far ahead of the VIO is refused: accepted, it refused every real fix after it (they
  // are "before the previous fix") for the rest of the session. One that came before any VIO
  // and turns out far ahead of it is replaced by the next fix instead.
  const double lead = options_.max_vio_interval_s;
  if (!vio_.empty())
    RIGLOC_CHECK_INPUT(timestamp <= vio_.latest_time() + lead, field, ".timestamp = ", timestamp, " is ",
                       timestamp - vio_.latest_time(), " s after the latest VIO (t = ", vio_.latest_time(),
                       "); a fix may lead the VIO by at most ", lead, " s (max_vio_interval_s)");
  const bool previous_implausible = gps_ && !vio_.empty() && gps_->first > vio_.latest_time() + lead;
  RIGLOC_CHECK_INPUT(!gps_ || previous_implausible || timestamp >= gps_->first, field, ".timestamp = ", timestamp,
                     " is before the previous fix's ", gps_ ? gps_->first : 0.0,
                     " (fixes must come in time order)");
  gps.Check(field);
  RIGLOC_CHECK_INPUT(std::isfinite(sigmas.position_m) && sigmas.position_m >= 0 &&
                         sigmas.position_m <= kMaxPriorPositionUncertainty,
                     field, ".sigma_position_m = ", sigmas.position_m, " must be in [0, ",
                     kMaxPriorPositionUncertainty, "]");
  RIGLOC_CHECK_INPUT(std::isfinite(sigmas.heading_rad) && sigmas.heading_rad >= 0 &&
                         sigmas.heading_rad <= M_PI,
                     field, ".sigma_heading_deg = ", sigmas.heading_rad / kDeg, " must be in [0, 180]");
  gps_ = std::make_pair(timestamp, gps);
  gps_sigmas_ = sigmas;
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

std::optional<RigTwist> FusionFrontEnd::TwistAt(double timestamp) const {
  std::optional<RigTwist> twist = VioTwistAt(vio_.motions(), timestamp);
  if (!twist) return twist;
  // The VIO's translations carry its scale error, which the window estimates.
  twist->velocity *= snapshot_->vio_scale;
  twist->sigma_velocity *= snapshot_->vio_scale;
  return twist;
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
                                const std::optional<StateCovariance>& predicted_covariance,
                                const IntegratedMotion& motion, const Localization& localization,
                                FusionUpdate* update) const {
  const Rigid3d world_from_rig = localization.rig_from_world.Inverse();
  update->position_deviation_m =
      (world_from_rig.translation - predicted_world_from_rig.translation).norm();
  update->rotation_deviation_deg =
      RotationAngle(world_from_rig.rotation, predicted_world_from_rig.rotation) / kDeg;
  // S = prediction + localization + floor (see PoseFusionOptions).
  Matrix6d S = Matrix6d::Zero();
  if (predicted_covariance) {
    S = predicted_covariance->topLeftCorner<6, 6>();
  } else {
    S.diagonal() << Eigen::Vector3d::Constant(motion.sigma_rotation * motion.sigma_rotation),
        Eigen::Vector3d::Constant(motion.sigma_translation * motion.sigma_translation);
  }
  if (localization.covariance) S += *localization.covariance;
  const double root = std::sqrt(options_.gate_chi_square);
  const double floor_r = options_.gate_rotation_deg * kDeg / root;
  const double floor_t = (options_.gate_position_m + options_.gate_position_per_metre * motion.distance) / root;
  S.diagonal() += (Eigen::Matrix<double, 6, 1>() << Eigen::Vector3d::Constant(floor_r * floor_r),
                   Eigen::Vector3d::Constant(floor_t * floor_t)).finished();
  const Eigen::Matrix<double, 6, 1> e = PoseErrorInRig(predicted_world_from_rig, world_from_rig);
  const double squared = e.dot(S.ldlt().solve(e));
  update->gate_distance = std::sqrt(std::max(squared, 0.0));
  update->gate_threshold = root;
  return std::isfinite(squared) && squared <= options_.gate_chi_square;
}

bool FusionFrontEnd::Consistent(const Localization& earlier, const Localization& later,
                                FusionUpdate* update) const {
  const auto motion = vio_.Integrate(earlier.timestamp, later.timestamp);
  if (!motion) return false;
  // The earlier localization's own covariance carried over the raw VIO (scale and bias at their
  // priors).
  std::optional<StateCovariance> predicted;
  if (earlier.covariance) {
    StateCovariance start = StateCovariance::Zero();
    start.topLeftCorner<6, 6>() = *earlier.covariance;
    if (options_.window.estimate_vio_scale) start(6, 6) = std::pow(options_.window.vio_scale_sigma, 2);
    if (options_.window.estimate_yaw_rate_bias)
      start(7, 7) = std::pow(options_.window.yaw_rate_bias_sigma, 2);
    predicted = PropagateStateCovariance(start, motion->start_from_end, 1, later.timestamp - earlier.timestamp,
                                         motion->sigma_translation, motion->sigma_rotation, Walks());
  }
  return Consistent(earlier.rig_from_world.Inverse() * motion->start_from_end, predicted, *motion,
                    later, update);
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
    node.covariance = localizations[k].covariance;
    node.exposure = localizations[k].exposure;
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
  const double dt = localization.timestamp - newest.newest_timestamp;
  const Rigid3d corrected = newest.CorrectVio(motion->start_from_end, dt);
  const Rigid3d predicted = newest.newest_rig_from_world.Inverse() * corrected;
  std::optional<StateCovariance> predicted_covariance;
  if (newest.newest_covariance) {
    predicted_covariance = PropagateStateCovariance(*newest.newest_covariance, corrected, newest.vio_scale, dt,
                                                    motion->sigma_translation, motion->sigma_rotation, Walks());
    const double floor_t = options_.window.vio_sigma_translation_per_metre * newest.vio_scale * motion->distance;
    const double floor_r = options_.window.vio_sigma_rotation_per_second * dt;
    for (int i = 0; i < 3; ++i) {
      (*predicted_covariance)(i, i) += floor_r * floor_r;
      (*predicted_covariance)(3 + i, 3 + i) += floor_t * floor_t;
    }
  }
  if (Consistent(predicted, predicted_covariance, *motion, localization, &update)) {
    command->kind = WindowCommand::Kind::kAppend;
    NodeToAdd node;
    node.timestamp = localization.timestamp;
    node.rig_from_world = localization.rig_from_world;
    node.covariance = localization.covariance;
    node.exposure = localization.exposure;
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
  current_covariance_ = newest.newest_covariance;
  const double dt = current_.timestamp - newest.newest_timestamp;
  const auto since = vio_.Integrate(newest.newest_timestamp, current_.timestamp);
  if (since) {
    const Rigid3d corrected = newest.CorrectVio(since->start_from_end, dt);
    current_.world_from_rig = current_.world_from_rig * corrected;
    current_.metres_since_node = newest.vio_scale * since->distance;
    if (current_covariance_)
      current_covariance_ = PropagateStateCovariance(*current_covariance_, corrected, newest.vio_scale, dt,
                                                     since->sigma_translation, since->sigma_rotation, Walks());
  }
  current_.seconds_since_node = dt;
  UpdateCurrentUncertainty();
}

std::optional<PosePrior> FusionFrontEnd::PriorFor(double timestamp, bool* predicted) const {
  if (predicted) *predicted = false;
  if (tracking() && options_.predict_prior &&
      predicted_prior_failures_ < options_.prior_fallback_after) {
    const WindowSnapshot& newest = *snapshot_;
    Rigid3d world_from_rig = current_.world_from_rig;
    double metres = current_.metres_since_node, seconds = current_.seconds_since_node;
    std::optional<Matrix6d> covariance;
    if (current_.uncertainty.valid) covariance = current_.uncertainty.covariance;
    if (std::abs(timestamp - current_.timestamp) > 1e-6) {
      covariance.reset();
      const auto since = timestamp >= newest.newest_timestamp
                             ? vio_.Integrate(newest.newest_timestamp, timestamp)
                             : std::nullopt;
      if (since) {
        const double dt = timestamp - newest.newest_timestamp;
        const Rigid3d corrected = newest.CorrectVio(since->start_from_end, dt);
        world_from_rig = newest.newest_rig_from_world.Inverse() * corrected;
        metres = newest.vio_scale * since->distance;
        seconds = dt;
        if (newest.newest_covariance) {
          covariance = PropagateStateCovariance(*newest.newest_covariance, corrected, newest.vio_scale, dt,
                                                since->sigma_translation, since->sigma_rotation, Walks())
                           .topLeftCorner<6, 6>();
        }
      }
      // Otherwise (the frame is ahead of the VIO) the latest pose stands, with wider bounds
      // (by the distance and time rule: the covariance does not know the motion since).
      else seconds += std::abs(timestamp - current_.timestamp);
    }
    PosePrior prior;
    prior.position_in_world = world_from_rig.translation;
    prior.heading = YawOf(world_from_rig.rotation);
    // The whole predicted orientation: a rig that is not level (or a map that is not z-up)
    // gets the prior's cone around its true rays.
    prior.rotation = world_from_rig.rotation.normalized();
    prior.position_uncertainty = options_.prior_position_m + options_.prior_position_per_metre * metres;
    prior.heading_uncertainty = (options_.prior_heading_deg + options_.prior_heading_per_second_deg * seconds) * kDeg;
    if (covariance && covariance->allFinite()) {
      // From the propagated covariance (in the world frame), floored.
      const Eigen::Matrix3d Q = world_from_rig.RotationMatrix();
      const Eigen::Matrix3d position = Q * covariance->bottomRightCorner<3, 3>() * Q.transpose();
      const Eigen::Matrix3d rotation = Q * covariance->topLeftCorner<3, 3>() * Q.transpose();
      const double sigma_p = std::sqrt(std::max(
          Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(position).eigenvalues().maxCoeff(), 0.0));
      // The rotation's largest standard deviation, about any axis (the orientation is whole).
      const double sigma_h = std::sqrt(std::max(
          Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(rotation).eigenvalues().maxCoeff(), 0.0));
      prior.position_uncertainty = std::max(options_.prior_position_m, options_.prior_sigmas * sigma_p);
      prior.heading_uncertainty =
          std::max(options_.prior_heading_deg * kDeg, options_.prior_sigmas * sigma_h);
    }
    prior.position_uncertainty = std::min(prior.position_uncertainty, kMaxPriorPositionUncertainty);
    prior.heading_uncertainty = std::min(prior.heading_uncertainty, M_PI);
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
