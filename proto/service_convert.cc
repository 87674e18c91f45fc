#include "proto/service_convert.h"

#include <cmath>

#include "proto/convert.h"

namespace rigloc {
namespace {

v1::LocalizationStatus ToProto(LocalizationStatus status) {
  switch (status) {
    case LocalizationStatus::kLocalized:
      return v1::LOCALIZATION_STATUS_LOCALIZED;
    case LocalizationStatus::kTooFewMatches:
      return v1::LOCALIZATION_STATUS_TOO_FEW_MATCHES;
    case LocalizationStatus::kNoPose:
      return v1::LOCALIZATION_STATUS_NO_POSE;
    case LocalizationStatus::kRejected:
      return v1::LOCALIZATION_STATUS_REJECTED;
  }
  return v1::LOCALIZATION_STATUS_UNSPECIFIED;
}

}  // namespace

void ToProto(const LocalizationResult& result, double timestamp, bool return_inliers,
             v1::LocalizeResponse* out) {
  out->set_timestamp(timestamp);
  out->set_status(ToProto(result.status));
  out->set_reason(result.reason);
  if (result.success()) {
    ToProto(result.world_from_rig(), out->mutable_world_from_rig());
    ToProto(result.rig_from_world, out->mutable_rig_from_world());
    if (result.uncertainty.valid)
      ToProto(result.uncertainty, out->mutable_covariance(), out->mutable_accuracy());
    if (result.world_from_rig_at_exposure)
      ToProto(*result.world_from_rig_at_exposure, out->mutable_world_from_rig_at_exposure());
  }
  if (return_inliers) {
    for (const auto& inlier : result.inliers) {
      auto* match = out->add_inliers();
      match->set_camera_index(inlier.camera);
      match->set_keypoint_index(inlier.keypoint);
      match->set_point_id(inlier.point_id);
      match->mutable_point_in_world()->set_x(inlier.point_in_world.x());
      match->mutable_point_in_world()->set_y(inlier.point_in_world.y());
      match->mutable_point_in_world()->set_z(inlier.point_in_world.z());
      match->set_angular_error_deg(inlier.angular_error * 180 / M_PI);
    }
  }
  for (const CameraCheck& check : result.camera_checks) {
    auto* camera = out->add_cameras();
    camera->set_camera_index(check.camera);
    camera->set_matches(static_cast<uint32_t>(check.matches));
    camera->set_rig_pose_inliers(static_cast<uint32_t>(check.rig_inliers));
    camera->set_own_pose_inliers(static_cast<uint32_t>(check.own_inliers));
    camera->set_judged(check.judged);
    camera->set_suspect(check.judged && !check.consistent);
    camera->set_position_offset_m(check.position_offset_m);
    camera->set_rotation_offset_deg(check.rotation_offset_rad * 180 / M_PI);
  }
  for (uint32_t camera : result.calibration_suspects) out->add_calibration_suspects(camera);
  const auto& s = result.stats;
  auto* stats = out->mutable_stats();
  stats->set_num_features(static_cast<uint32_t>(s.num_features));
  stats->set_num_matches(static_cast<uint32_t>(s.num_matches));
  stats->set_num_inliers(static_cast<uint32_t>(s.num_inliers));
  stats->set_inlier_ratio(s.inlier_ratio);
  stats->set_cameras_with_inliers(static_cast<uint32_t>(s.cameras_with_inliers));
  for (size_t count : result.inliers_per_camera)
    stats->add_inliers_per_camera(static_cast<uint32_t>(count));
  stats->set_descriptor_comparisons(s.descriptor_comparisons);
  stats->set_ransac_iterations(static_cast<uint32_t>(s.ransac_iterations));
  stats->set_time_rays_ms(s.time_rays_ms);
  stats->set_time_words_ms(s.time_words_ms);
  stats->set_time_matching_ms(s.time_matching_ms);
  stats->set_time_ransac_ms(s.time_ransac_ms);
  stats->set_time_refine_ms(s.time_refine_ms);
  stats->set_time_total_ms(s.time_total_ms);
  stats->set_features_matched(static_cast<uint32_t>(s.features_matched));
  stats->set_back_matches(static_cast<uint32_t>(s.back_matches));
  stats->set_prior_candidates(static_cast<uint32_t>(s.prior_candidates));
  stats->set_guided_matches(static_cast<uint32_t>(s.guided_matches));
  stats->set_time_check_ms(s.time_check_ms);
  stats->set_ambiguity_deferrals(static_cast<uint32_t>(s.ambiguity_deferrals));
  switch (s.pose_refinement) {
    case LocalizationStats::PoseRefinement::kPlain:
      stats->set_pose_refinement(v1::POSE_REFINEMENT_PLAIN);
      break;
    case LocalizationStats::PoseRefinement::kGuided:
      stats->set_pose_refinement(v1::POSE_REFINEMENT_GUIDED);
      break;
    case LocalizationStats::PoseRefinement::kPlainVerificationFailed:
      stats->set_pose_refinement(v1::POSE_REFINEMENT_PLAIN_VERIFICATION_FAILED);
      break;
  }
}

PosePrior PriorFromProto(const v1::PosePrior& p, const std::optional<Geodetic>& origin,
                         const std::string& field) {
  PosePrior parsed;
  parsed.position_in_world = {p.position_in_world().x(), p.position_in_world().y(),
                              p.position_in_world().z()};
  if (p.has_geodetic()) {
    RIGLOC_CHECK_INPUT(!p.has_position_in_world(), field,
                       ": set either position_in_world or geodetic, not both");
    RIGLOC_CHECK_INPUT(origin.has_value(), field,
                       ".geodetic: the map has no geodetic origin (build it with "
                       "'rigloc map build --geo-origin'); send position_in_world instead");
    const auto& g = p.geodetic();
    // (Altitude as the map points' coordinates are: within 10,000 km; a larger one was reported
    // as position_in_world, a field the client had not sent.)
    RIGLOC_CHECK_INPUT(std::abs(g.latitude_deg()) <= 90 && std::abs(g.longitude_deg()) <= 180 &&
                           std::abs(g.altitude_m()) <= 1e7,
                       field, ".geodetic (", g.latitude_deg(), ", ", g.longitude_deg(), ", ", g.altitude_m(),
                       "): latitude must be within +-90, longitude within +-180 degrees, altitude within "
                       "+-10,000 km");
    parsed.position_in_world = GeodeticToEnu(
        Geodetic{g.latitude_deg() * M_PI / 180, g.longitude_deg() * M_PI / 180, g.altitude_m()},
        *origin);
  }
  RIGLOC_CHECK_INPUT(!(std::abs(p.heading_deg()) > 360), field, ".heading_deg = ", p.heading_deg(),
                     " must be within +-360");  // (NaN: "not finite", below)
  parsed.heading = p.heading_deg() * M_PI / 180;
  if (p.has_world_from_rig_rotation()) {
    RIGLOC_CHECK_INPUT(p.heading_deg() == 0, field,
                       ": set either heading_deg or world_from_rig_rotation, not both");
    const auto& q = p.world_from_rig_rotation();
    const Eigen::Quaterniond rotation(q.w(), q.x(), q.y(), q.z());
    RIGLOC_CHECK_INPUT(rotation.coeffs().allFinite() && std::abs(rotation.norm() - 1) < 1e-3, field,
                       ".world_from_rig_rotation must be a finite unit quaternion (norm ",
                       rotation.norm(), ")");
    parsed.rotation = rotation.normalized();
    parsed.heading = YawOf(*parsed.rotation);
  }
  if (p.has_position_uncertainty_m()) parsed.position_uncertainty = p.position_uncertainty_m();
  if (p.has_heading_uncertainty_deg())
    parsed.heading_uncertainty = p.heading_uncertainty_deg() * M_PI / 180;
  parsed.Check(field);
  return parsed;
}

LocalizeInput LocalizeInputFromProto(const v1::LocalizeRequest& request,
                                     const std::optional<Geodetic>& origin,
                                     LocalizationMode fallback_mode, size_t max_features_per_camera) {
  RIGLOC_CHECK_INPUT(request.has_rig(), "rig is missing");
  RIGLOC_CHECK_INPUT(request.has_frame(), "frame is missing");
  LocalizeInput input;
  input.rig = FromProto(request.rig(), "rig");
  input.frame = FromProto(request.frame(), input.rig, "frame", max_features_per_camera);
  RIGLOC_CHECK_INPUT(!input.frame.exposure.stated() || input.frame.twist,
                     "frame.exposure: a stated delay needs the rig's twist during it (velocity_mps and "
                     "angular_velocity_deg_s) to move the pose to the frame's timestamp");
  if (request.has_prior()) input.prior = PriorFromProto(request.prior(), origin, "prior");
  input.mode = ModeFromProto(request.options().mode(), fallback_mode, "options.mode");
  input.return_inliers =
      !request.options().has_return_inliers() || request.options().return_inliers();
  input.ratio = RatioFromProto(request.options(), "options.ratio");
  return input;
}

std::optional<double> RatioFromProto(const v1::LocalizeOptions& options, const std::string& field) {
  if (!options.has_ratio()) return std::nullopt;
  const double ratio = options.ratio();
  RIGLOC_CHECK_INPUT(std::isfinite(ratio) && ratio > 0 && ratio <= 1, field, " = ", ratio,
                     " must be in (0, 1]");
  return ratio;
}

LocalizationMode ModeFromProto(v1::LocalizationMode mode, LocalizationMode fallback,
                               const std::string& field) {
  switch (mode) {
    case v1::LOCALIZATION_MODE_UNSPECIFIED: return fallback;
    case v1::LOCALIZATION_MODE_EXHAUSTIVE: return LocalizationMode::kExhaustive;
    case v1::LOCALIZATION_MODE_RIG: return LocalizationMode::kRig;
    case v1::LOCALIZATION_MODE_ACTIVE_SEARCH_GC: return LocalizationMode::kActiveSearchGC;
    case v1::LOCALIZATION_MODE_ACTIVE_SEARCH_MONO: return LocalizationMode::kActiveSearchMono;
    default: break;
  }
  throw InputError(field + " " + std::to_string(static_cast<int>(mode)) + " is not a known mode");
}

void ToProto(const FusedPose& pose, v1::FusedPose* out) {
  out->set_timestamp(pose.timestamp);
  switch (pose.source) {
    case PoseSource::kNone: out->set_source(v1::POSE_SOURCE_NONE); break;
    case PoseSource::kGps: out->set_source(v1::POSE_SOURCE_GPS); break;
    case PoseSource::kFused: out->set_source(v1::POSE_SOURCE_FUSED); break;
  }
  if (pose.source != PoseSource::kNone) ToProto(pose.world_from_rig, out->mutable_world_from_rig());
  out->set_seconds_since_localization(pose.seconds_since_node);
  out->set_metres_since_localization(pose.metres_since_node);
  if (pose.source != PoseSource::kNone && pose.uncertainty.valid)
    ToProto(pose.uncertainty, out->mutable_covariance(), out->mutable_accuracy());
}

v1::FusionDecision ToProto(FusionDecision decision) {
  switch (decision) {
    case FusionDecision::kAccepted: return v1::FUSION_DECISION_ACCEPTED;
    case FusionDecision::kCandidate: return v1::FUSION_DECISION_CANDIDATE;
    case FusionDecision::kGated: return v1::FUSION_DECISION_GATED;
    case FusionDecision::kRestarted: return v1::FUSION_DECISION_RESTARTED;
    case FusionDecision::kDeferred: return v1::FUSION_DECISION_DEFERRED;
    case FusionDecision::kStale: return v1::FUSION_DECISION_STALE;
  }
  return v1::FUSION_DECISION_UNSPECIFIED;
}

}  // namespace rigloc
