#include "core/localizer/localizer.h"

#include <algorithm>
#include <limits>

#include <cmath>
#include <sstream>

#include "core/localizer/strategies.h"
#include "core/pose/exposure_timing.h"
#include "core/util/error.h"
#include "core/util/timer.h"

namespace rigloc {

std::string ModeName(LocalizationMode mode) {
  switch (mode) {
    case LocalizationMode::kRig:
      return "rig";
    case LocalizationMode::kExhaustive:
      return "exhaustive";
    case LocalizationMode::kActiveSearchGC:
      return "active-search-gc";
    case LocalizationMode::kActiveSearchMono:
      return "active-search-mono";
  }
  return "unknown";
}

LocalizationMode ModeFromName(const std::string& name) {
  for (auto mode : {LocalizationMode::kRig, LocalizationMode::kExhaustive,
                    LocalizationMode::kActiveSearchGC, LocalizationMode::kActiveSearchMono})
    if (ModeName(mode) == name) return mode;
  ThrowInputError("mode '", name, "' is unknown (rig, exhaustive, active-search-gc, active-search-mono)");
}

bool LocalizerOptions::IsValid(std::string* error) const {
  if (!matching.IsValid(error)) return false;
  if (!active_search.IsValid(error)) return false;
  if (!acceptance.IsValid(error)) return false;
  if (!camera_check.IsValid(error)) return false;
  if (!ambiguity.IsValid(error)) {
    *error = "ambiguity." + *error;
    return false;
  }
  if (!iterative_ransac.ambiguity.IsValid(error)) {
    *error = "iterative_ransac.ambiguity." + *error;
    return false;
  }
  if (!(calibration_uncertainty.translation_m >= 0 && calibration_uncertainty.translation_m <= 1 &&
        calibration_uncertainty.rotation_rad >= 0 && calibration_uncertainty.rotation_rad <= 0.2) ||
      (calibration_uncertainty.translation_m > 0) != (calibration_uncertainty.rotation_rad > 0)) {
    *error = "calibration_uncertainty = " + std::to_string(calibration_uncertainty.translation_m) +
             " m, " + std::to_string(calibration_uncertainty.rotation_rad) +
             " rad. Violated constraint: both 0, or within (0, 1] m and (0, 0.2] rad";
    return false;
  }
  if (!(max_reprojection_error_px > 0 && max_reprojection_error_px <= 100)) {
    *error = "max_reprojection_error_px = " + std::to_string(max_reprojection_error_px) +
             ". Violated constraint: 0 < max_reprojection_error_px <= 100";
    return false;
  }
  if (refinement_rounds < 0) {
    *error = "refinement_rounds = " + std::to_string(refinement_rounds) + ". Violated constraint: >= 0";
    return false;
  }
  if (word_threads < 1 || word_threads > 64) {
    *error = "word_threads = " + std::to_string(word_threads) + ". Violated constraint: 1 <= word_threads <= 64";
    return false;
  }
  if (batch_size < 1) {
    *error = "batch_size = 0. Violated constraint: >= 1";
    return false;
  }
  if (!(guided_window > 0 && guided_window <= 100)) {
    *error = "guided_window = " + std::to_string(guided_window) +
             ". Violated constraint: 0 < guided_window <= 100";
    return false;
  }
  if (!(guided_min_kept >= 0 && guided_min_kept <= 1 && guided_min_ratio >= 0 &&
        guided_min_ratio <= 1)) {
    *error = "guided_min_kept = " + std::to_string(guided_min_kept) + ", guided_min_ratio = " +
             std::to_string(guided_min_ratio) + ". Violated constraint: both within [0, 1]";
    return false;
  }
  if (!(guided_ratio > 0 && guided_ratio <= 1)) {
    *error = "guided_ratio = " + std::to_string(guided_ratio) +
             ". Violated constraint: 0 < guided_ratio <= 1";
    return false;
  }
  if (active_search_max_matches < 3) {
    *error = "active_search_max_matches = " + std::to_string(active_search_max_matches) +
             ". Violated constraint: >= 3";
    return false;
  }
  if (num_neighbors < 0) {
    *error = "num_neighbors = " + std::to_string(num_neighbors) + ". Violated constraint: >= 0";
    return false;
  }
  if (iterative_ransac.min_iterations_single_camera < 0) {
    *error = "iterative_ransac.min_iterations_single_camera = " +
             std::to_string(iterative_ransac.min_iterations_single_camera) + ". Violated constraint: >= 0";
    return false;
  }
  if (!(iterative_ransac.lo_growth >= 1 && iterative_ransac.lo_growth <= 100)) {
    *error = "iterative_ransac.lo_growth = " + std::to_string(iterative_ransac.lo_growth) +
             ". Violated constraint: 1 <= lo_growth <= 100";
    return false;
  }
  if (iterative_ransac.num_hypotheses < 1 || iterative_ransac.iterations_per_batch < 1) {
    *error = "iterative_ransac.num_hypotheses and iterations_per_batch must be >= 1";
    return false;
  }
  RansacOptions ransac_check = ransac;
  ransac_check.max_angular_error = 0.001;  // set per rig at run time
  return ransac_check.IsValid(error);
}

std::string StatusName(LocalizationStatus status) {
  switch (status) {
    case LocalizationStatus::kLocalized:
      return "localized";
    case LocalizationStatus::kTooFewMatches:
      return "too_few_matches";
    case LocalizationStatus::kNoPose:
      return "no_pose";
    case LocalizationStatus::kRejected:
      return "rejected";
  }
  return "unknown";
}

Localizer::Localizer(const Map& map, LocalizerOptions options, std::shared_ptr<const MapIndex> index)
    : map_(map), options_(options), index_(std::move(index)) {
  std::string error;
  RIGLOC_CHECK_INPUT(options_.IsValid(&error), "localizer options: ", error);
  if (!index_)
    index_ = std::make_shared<const MapIndex>(BuildMapIndex(map_, options_.num_neighbors, 2));
  grid_ = PointGrid2D(map_.points_in_world, 25.0);
}

LocalizationResult Localizer::Localize(const RigCalibration& rig, const RigFrame& frame) const {
  return Localize(rig, frame, options_.mode);
}

namespace {

// Every camera's cam_from_rig, by rig camera index.
std::vector<Rigid3d> CamsFromRig(const RigCalibration& rig) {
  std::vector<Rigid3d> cams_from_rig;
  for (const RigCamera& camera : rig.cameras) cams_from_rig.push_back(camera.cam_from_rig);
  return cams_from_rig;
}

// A result's inliers as correspondences (rig camera indices, the frame's rays).
std::vector<RigCorrespondence> InlierCorrespondences(const PreparedFrame& prepared,
                                                     const std::vector<InlierMatch>& inliers) {
  std::vector<RigCorrespondence> correspondences;
  for (const InlierMatch& inlier : inliers)
    correspondences.push_back({inlier.camera, prepared.cameras[inlier.camera].rays_in_cam[inlier.keypoint],
                               inlier.point_in_world});
  return correspondences;
}

double AngularThreshold(const RigCalibration& rig, const std::vector<uint32_t>& cameras,
                        double pixels) {
  double focal_sum = 0;
  for (uint32_t c : cameras) focal_sum += rig.cameras[c].camera.MeanFocalLength();
  return std::min(std::atan(pixels / (focal_sum / cameras.size())), M_PI / 18 * 0.999);
}


// The refined pose's inliers into the result: matches, their points and angular errors, the
// count per camera.
void RecordInliers(const Map& map, const std::vector<Match2D3D>& matches,
                   const std::vector<RigCorrespondence>& correspondences,
                   const std::vector<Rigid3d>& cams_from_rig, const Rigid3d& rig_from_world,
                   const std::vector<char>& mask, std::vector<InlierMatch>* inliers,
                   std::vector<size_t>* per_camera) {
  for (size_t i = 0; i < matches.size(); ++i) {
    if (!mask[i]) continue;
    InlierMatch inlier;
    inlier.camera = matches[i].camera;
    inlier.keypoint = matches[i].feature;
    inlier.point_id = map.point_ids[matches[i].point];
    inlier.point_in_world = correspondences[i].point_in_world;
    inlier.angular_error = AngularError(cams_from_rig[correspondences[i].camera], rig_from_world,
                                        correspondences[i]);
    inliers->push_back(inlier);
    if (per_camera) ++(*per_camera)[inlier.camera];
  }
}

// The acceptance rule on the result's inliers: LOCALIZED or REJECTED with the reason.
void Accept(const AcceptanceOptions& acceptance, size_t num_matches, size_t num_cameras,
            LocalizationResult* result) {
  auto& stats = result->stats;
  stats.num_inliers = result->inliers.size();
  stats.inlier_ratio = num_matches == 0 ? 0 : static_cast<double>(stats.num_inliers) / num_matches;
  for (size_t count : result->inliers_per_camera)
    stats.cameras_with_inliers += count >= acceptance.min_inliers_per_camera;
  const std::string failed =
      acceptance.Check(stats.num_inliers, num_matches, stats.cameras_with_inliers, num_cameras);
  result->status = failed.empty() ? LocalizationStatus::kLocalized : LocalizationStatus::kRejected;
  if (!failed.empty())
    result->reason = failed;
  else if (result->reason.empty())
    result->reason = "accepted";
}

// The calibration consistency check's verdict: each camera alone against the accepted pose.
struct CameraVerdict {
  std::vector<char> suspect;  // per rig camera
  size_t judged_consistent = 0;
  std::string why;  // the suspects, for the reason
};
CameraVerdict JudgeCameras(const std::vector<CameraCheck>& checks, const std::vector<uint32_t>& cameras,
                           size_t num_rig_cameras, LocalizationResult* result) {
  CameraVerdict verdict;
  verdict.suspect.assign(num_rig_cameras, 0);
  std::ostringstream why;
  for (CameraCheck check : checks) {
    check.camera = cameras[check.camera];
    if (check.judged && !check.consistent) {
      verdict.suspect[check.camera] = 1;
      result->calibration_suspects.push_back(check.camera);
      why << (result->calibration_suspects.size() > 1 ? "; " : "") << "camera " << check.camera
          << ": the other cameras' pose explains " << check.others_inliers << " of the "
          << check.own_inliers << " matches its own pose explains (" << check.position_offset_m
          << " m, " << check.rotation_offset_rad * 180 / M_PI
          << " deg from the rig pose; one pose for both: F = " << check.joint_f << ")";
    }
    verdict.judged_consistent += check.judged && check.consistent;
    result->camera_checks.push_back(check);
  }
  verdict.why = why.str();
  return verdict;
}

}  // namespace

LocalizationResult Localizer::Finish(const RigCalibration& rig, const PreparedFrame& prepared,
                                     const std::vector<Match2D3D>& matches,
                                     const std::vector<uint32_t>& cameras, bool have_pose,
                                     const Rigid3d& initial_rig_from_world,
                                     double max_angular_error, LocalizationResult result) const {
  const LocalizationResult input = result;  // for an estimate without suspect cameras
  auto& stats = result.stats;
  stats.num_matches = matches.size();
  result.inliers_per_camera.assign(rig.cameras.size(), 0);
  if (!have_pose) {
    if (matches.size() < options_.acceptance.min_inliers) {
      result.status = LocalizationStatus::kTooFewMatches;
      result.reason = std::to_string(matches.size()) + " matches, fewer than the " +
                      std::to_string(options_.acceptance.min_inliers) + " inliers required";
    } else if (result.reason.empty()) {
      result.status = LocalizationStatus::kNoPose;
      result.reason = "RANSAC found no pose";
    }
    return result;
  }
  std::vector<int> camera_slot(rig.cameras.size(), -1);
  std::vector<Rigid3d> cams_from_rig;
  for (size_t k = 0; k < cameras.size(); ++k) {
    camera_slot[cameras[k]] = static_cast<int>(k);
    cams_from_rig.push_back(rig.cameras[cameras[k]].cam_from_rig);
  }
  const std::vector<RigCorrespondence> correspondences =
      ToCorrespondences(map_, prepared, matches, camera_slot);
  // Refinement on the inliers, rounds of refine and recount; then the pose under the
  // calibration's uncertainty (the inliers stay those of the rigid calibration), its covariance.
  Timer timer;
  Rigid3d rig_from_world = initial_rig_from_world;
  std::vector<char> mask;
  CountInliers(cams_from_rig, correspondences, rig_from_world, max_angular_error, &mask);
  for (int round = 0; round < options_.refinement_rounds; ++round) {
    rig_from_world =
        RefineRigPose(cams_from_rig, correspondences, mask, rig_from_world, max_angular_error);
    CountInliers(cams_from_rig, correspondences, rig_from_world, max_angular_error, &mask);
  }
  // Beyond the paper (issue 22): the inlier threshold is a fixed number of pixels, so features
  // noisier than it allows for (night: 2 px against 4) are cut at two sigma, dropping one true
  // inlier in seven and leaving a pose and a covariance fitted to a truncated sample (night's
  // NEES 8.4 against 6). The final refinement and the covariance take the inliers within three
  // measured sigmas when that is wider, at most twice the threshold; the reported inliers and
  // the acceptance stay those of the threshold.
  const double sigma = ResidualSigma(cams_from_rig, correspondences, mask, rig_from_world, max_angular_error);
  const double refine_threshold = options_.adapt_refinement_threshold
                                      ? std::clamp(3 * sigma, max_angular_error, 2 * max_angular_error)
                                      : max_angular_error;
  std::vector<char> refine_mask = mask;
  if (refine_threshold > max_angular_error) {
    CountInliers(cams_from_rig, correspondences, rig_from_world, refine_threshold, &refine_mask);
    rig_from_world = RefineRigPose(cams_from_rig, correspondences, refine_mask, rig_from_world, refine_threshold);
    CountInliers(cams_from_rig, correspondences, rig_from_world, refine_threshold, &refine_mask);
    CountInliers(cams_from_rig, correspondences, rig_from_world, max_angular_error, &mask);
  }
  if (options_.calibration_uncertainty.enabled())
    rig_from_world = RefineRigPoseWithCalibrationUncertainty(
        cams_from_rig, correspondences, refine_mask, rig_from_world, refine_threshold,
        options_.calibration_uncertainty);
  result.uncertainty = EstimatePoseUncertainty(cams_from_rig, correspondences, refine_mask, rig_from_world,
                                               CovarianceModel::kClusterWidened, refine_threshold);
  stats.time_refine_ms = timer.ElapsedMs();
  result.rig_from_world = rig_from_world;
  RecordInliers(map_, matches, correspondences, cams_from_rig, rig_from_world, mask, &result.inliers,
                &result.inliers_per_camera);
  if (refine_threshold > max_angular_error)
    RecordInliers(map_, matches, correspondences, cams_from_rig, rig_from_world, refine_mask,
                  &result.refinement_inliers, nullptr);
  Accept(options_.acceptance, matches.size(), cameras.size(), &result);
  if (!result.success() || !options_.camera_check.enabled || cameras.size() < 2) return result;

  const Timer check_timer;
  const CameraVerdict verdict = JudgeCameras(
      CheckCameras(cams_from_rig, correspondences, rig_from_world, max_angular_error,
                   options_.camera_check, options_.ransac),
      cameras, rig.cameras.size(), &result);
  result.stats.time_check_ms = check_timer.ElapsedMs();
  if (result.calibration_suspects.empty()) return result;
  if (verdict.judged_consistent >= 2 && verdict.judged_consistent > result.calibration_suspects.size()) {
    // A consistent majority: the pose again, on the other cameras' matches only.
    std::vector<Match2D3D> kept;
    for (const Match2D3D& match : matches)
      if (!verdict.suspect[match.camera]) kept.push_back(match);
    std::vector<uint32_t> kept_cameras;
    for (uint32_t c : cameras)
      if (!verdict.suspect[c]) kept_cameras.push_back(c);
    LocalizationResult again = Finish(rig, prepared, kept, kept_cameras, true, rig_from_world,
                                      max_angular_error, input);
    again.camera_checks = result.camera_checks;
    again.calibration_suspects.insert(again.calibration_suspects.begin(),
                                      result.calibration_suspects.begin(),
                                      result.calibration_suspects.end());
    again.reason = (again.success() ? "accepted without the calibration suspects (" : "rejected: without the calibration suspects (") +
                   verdict.why + "): " + again.reason;
    if (!again.success()) again.status = LocalizationStatus::kRejected;
    again.stats.time_refine_ms += stats.time_refine_ms;
    again.stats.time_check_ms += result.stats.time_check_ms;
    return again;
  }
  result.status = LocalizationStatus::kRejected;
  result.reason = "the cameras disagree on the pose, no consistent majority (calibration suspect: " +
                  verdict.why + ")";
  return result;
}

bool Localizer::RefineGuided(const RigCalibration& rig, const PreparedFrame& prepared,
                             const std::vector<uint32_t>& cameras, double max_angular_error,
                             LocalizationResult* result) const {
  const Timer timer;
  // Each used camera's centre and feature rays in the world, through the accepted pose.
  const Rigid3d world_from_rig = result->world_from_rig();
  std::vector<char> used(rig.cameras.size(), 0);
  for (uint32_t c : cameras) used[c] = 1;
  std::vector<Eigen::Vector3d> centers(rig.cameras.size());
  std::vector<std::vector<Eigen::Vector3d>> rays(rig.cameras.size());
  for (uint32_t c : cameras) {
    const Rigid3d world_from_cam = world_from_rig * rig.cameras[c].cam_from_rig.Inverse();
    centers[c] = world_from_cam.translation;
    const Eigen::Matrix3d rotation = world_from_cam.RotationMatrix();
    for (const Eigen::Vector3d& ray : prepared.cameras[c].rays_in_cam) rays[c].push_back(rotation * ray);
  }
  const double cos_window = std::cos(std::min(M_PI / 2, options_.guided_window * max_angular_error));
  const CandidateFilter near_ray = [&](uint32_t camera, uint32_t feature, uint32_t point) {
    if (!used[camera]) return false;
    const Eigen::Vector3d to_point = map_.points_in_world[point] - centers[camera];
    return rays[camera][feature].dot(to_point) >= cos_window * to_point.norm();
  };
  MatchingOptions matching = options_.matching;
  matching.ratio_2d3d = options_.guided_ratio;
  matching.single_entry_max_distance = std::numeric_limits<double>::infinity();
  MatchingStats matching_stats;
  const std::vector<Match2D3D> guided =
      MatchExhaustive(map_, prepared, matching, &matching_stats, &near_ray);
  result->stats.guided_matches = guided.size();
  result->stats.descriptor_comparisons += matching_stats.descriptor_comparisons;
  if (guided.size() > result->inliers.size()) {
    LocalizationResult refined;
    refined.reason = result->reason;
    refined.stats = result->stats;
    refined = Finish(rig, prepared, guided, cameras, true, result->rig_from_world,
                     max_angular_error, std::move(refined));
    // The refined pose must keep the evidence that got the pose accepted: on a repetitive or
    // ambiguous view the guided matches can mix two clusters and pull the refinement away
    // (fountain-P11: 6 m). Otherwise the accepted pose stands.
    const std::vector<RigCorrespondence> accepted = InlierCorrespondences(prepared, result->inliers);
    const size_t kept = CountInliers(CamsFromRig(rig), accepted, refined.rig_from_world,
                                     max_angular_error, nullptr);
    if (refined.success() && refined.inliers.size() > result->inliers.size() &&
        kept >= options_.guided_min_kept * accepted.size()) {
      refined.stats.time_refine_ms = result->stats.time_refine_ms;
      refined.stats.pose_refinement = LocalizationStats::PoseRefinement::kGuided;
      *result = std::move(refined);
    }
  }
  result->stats.time_refine_ms += timer.ElapsedMs();
  // Verification: through the true pose nearly every guided match is an inlier (a feature next
  // to a map point's projection with a distinctive descriptor); through a wrong pose accepted
  // from a consistent cluster on repeated structure most are chance (fountain-P11: 64 % against
  // >= 96 % for the right poses).
  const double ratio = guided.empty() ? 0 : static_cast<double>(result->stats.num_inliers) / guided.size();
  if (guided.size() >= options_.acceptance.min_inliers && ratio < options_.guided_min_ratio) {
    result->status = LocalizationStatus::kRejected;
    result->reason = "guided verification: " + std::to_string(result->stats.num_inliers) + " of " +
                     std::to_string(guided.size()) + " guided matches are inliers, fewer than " +
                     std::to_string(static_cast<int>(100 * options_.guided_min_ratio)) + " %";
    return false;
  }
  return true;
}

LocalizationResult Localizer::Localize(const RigCalibration& rig, const RigFrame& frame,
                                       LocalizationMode mode, const PosePrior* prior,
                                       const std::function<bool()>* cancelled,
                                       std::optional<double> ratio_2d3d) const {
  const Timer total;
  LocalizerOptions call = options_;
  if (ratio_2d3d) {
    RIGLOC_CHECK_INPUT(*ratio_2d3d > 0 && *ratio_2d3d <= 1, "ratio_2d3d = ", *ratio_2d3d,
                       " must be in (0, 1]");
    call.matching.ratio_2d3d = *ratio_2d3d;
  }
  const PreparedFrame prepared = PrepareFrame(map_, rig, frame, options_.word_threads);
  return LocalizePrepared(rig, prepared, mode, prior, cancelled, total, call);
}

LocalizationResult Localizer::LocalizePrepared(const RigCalibration& rig, const PreparedFrame& prepared,
                                               LocalizationMode mode, const PosePrior* prior,
                                               const std::function<bool()>* cancelled,
                                               const Timer& total, const LocalizerOptions& call) const {
  LocalizationResult result;
  LocalizationStats& stats = result.stats;
  const auto is_cancelled = [&] { return cancelled && (*cancelled)(); };
  const auto stop = [&](const char* where) {
    result.status = LocalizationStatus::kNoPose;
    result.reason = std::string("cancelled ") + where + " (the call was cancelled or its deadline passed)";
    result.stats.time_total_ms = total.ElapsedMs();
    return result;
  };
  stats.time_rays_ms = prepared.time_rays_ms;
  stats.time_words_ms = prepared.time_words_ms;
  stats.num_features = prepared.num_features();
  if (is_cancelled()) return stop("after the word assignment");

  StrategyInput input = StrategyInputFor(rig, prepared, mode);
  input.cancelled = is_cancelled;
  // Candidate filtering with the pose prior, before any descriptor comparison.
  std::unique_ptr<PriorFilter> prior_filter;
  const CandidateFilter filter = [&](uint32_t camera, uint32_t feature, uint32_t point) {
    return prior_filter->AllowsFeature(camera, feature, point);
  };
  if (prior) {
    const Timer prior_timer;
    PriorFilterOptions prior_options;
    prior_options.max_range = options_.prior_max_range;
    prior_options.alpha = input.max_angular_error;
    prior_filter = std::make_unique<PriorFilter>(map_, grid_, rig, *prior, prior_options);
    for (uint32_t c = 0; c < prepared.cameras.size(); ++c)
      prior_filter->SetRays(c, prepared.cameras[c].rays_in_cam);
    stats.prior_candidates = prior_filter->num_candidates();
    stats.time_prior_ms = prior_timer.ElapsedMs();
    input.filter = &filter;
    input.prior = prior;
  }

  // Match and estimate (the mode's strategy), then decide (refinement, acceptance, cameras).
  const StrategyOutput estimate = MakeStrategy(mode, map_, *index_, call)->MatchAndEstimate(input, &stats);
  if (estimate.cancelled) return stop("while matching");
  result.reason = estimate.reason;
  if (is_cancelled()) return stop("before the refinement");
  result = Finish(rig, prepared, estimate.matches, input.cameras, estimate.have_pose,
                  estimate.rig_from_world, input.max_angular_error, std::move(result));

  if (options_.guided_refinement && result.success() && !is_cancelled()) {
    LocalizationResult plain = result;
    if (!RefineGuided(rig, prepared, input.cameras, input.max_angular_error, &result)) {
      if (mode != LocalizationMode::kExhaustive) {
        // An early pose failed verification: decide on every feature instead (the same
        // prepared frame; its time counts once, from the start of this localization).
        LocalizationResult retry =
            LocalizePrepared(rig, prepared, LocalizationMode::kExhaustive, prior, cancelled, total, call);
        retry.reason = "exhaustive retry (" + result.reason + "): " + retry.reason;
        retry.stats.exhaustive_retry = true;
        return retry;
      }
      // Decided on every feature: the plain pose stands, without the guided refinement.
      plain.reason += "; the plain pose, not refined (" + result.reason + ")";
      plain.stats.guided_matches = result.stats.guided_matches;
      plain.stats.descriptor_comparisons = result.stats.descriptor_comparisons;
      plain.stats.time_refine_ms = result.stats.time_refine_ms;
      plain.stats.pose_refinement = LocalizationStats::PoseRefinement::kPlainVerificationFailed;
      result = std::move(plain);
    }
  }
  // Probed already when rig mode's estimator accepted this pose early, unless the pose has
  // changed since beyond its refinement (without calibration suspects, or by guided matches).
  const bool probed = estimate.ambiguity_probed && result.calibration_suspects.empty() &&
                      result.stats.pose_refinement == LocalizationStats::PoseRefinement::kPlain;
  if (result.success() && options_.ambiguity.enabled() && !probed)
    RejectAmbiguous(rig, prepared, input.max_angular_error, &result);
  if (prior && result.success()) RejectOutsidePrior(*prior, &result);
  result.stats.time_total_ms = total.ElapsedMs();
  return result;
}

void Localizer::RejectAmbiguous(const RigCalibration& rig, const PreparedFrame& prepared,
                                double max_angular_error, LocalizationResult* result) const {
  const Timer timer;
  const std::vector<RigCorrespondence> inliers = InlierCorrespondences(prepared, result->inliers);
  const PoseAmbiguity ambiguity =
      ProbePoseAmbiguity(CamsFromRig(rig), inliers, std::vector<char>(inliers.size(), 1),
                         result->rig_from_world, max_angular_error, false, options_.ambiguity);
  result->stats.time_check_ms += timer.ElapsedMs();
  if (!ambiguity.ambiguous) return;
  result->status = LocalizationStatus::kRejected;
  result->reason = "ambiguous: " + ambiguity.Describe() +
                   (result->reason.empty() ? "" : " (the estimator: " + result->reason + ")");
}

StrategyInput Localizer::StrategyInputFor(const RigCalibration& rig, const PreparedFrame& prepared,
                                          LocalizationMode mode) const {
  StrategyInput input;
  input.prepared = &prepared;
  if (mode == LocalizationMode::kActiveSearchMono) {
    RIGLOC_CHECK_INPUT(options_.mono_camera < rig.cameras.size(), "mono_camera ",
                       options_.mono_camera, " is not a camera of the rig");
    input.cameras.push_back(options_.mono_camera);
  } else {
    for (uint32_t c = 0; c < rig.cameras.size(); ++c) input.cameras.push_back(c);
  }
  input.max_angular_error = AngularThreshold(rig, input.cameras, options_.max_reprojection_error_px);
  input.camera_slot.assign(rig.cameras.size(), -1);
  for (size_t k = 0; k < input.cameras.size(); ++k) {
    input.camera_slot[input.cameras[k]] = static_cast<int>(k);
    input.cams_from_rig.push_back(rig.cameras[input.cameras[k]].cam_from_rig);
  }
  return input;
}

void MoveResultToFrameTimestamp(const ExposureTiming& timing, const RigTwist& twist,
                                LocalizationResult* result) {
  if (!timing.stated() || !result->success() || result->world_from_rig_at_exposure) return;
  Rigid3d world_from_rig = result->world_from_rig();
  result->world_from_rig_at_exposure = world_from_rig;
  MoveToFrameTimestamp(timing, twist, &world_from_rig, &result->uncertainty);
  result->rig_from_world = world_from_rig.Inverse();
}

void RejectOutsidePrior(const PosePrior& prior, LocalizationResult* result) {
  // A pose outside the prior's bounds contradicts the prior: report it, do not accept it.
  std::string why;
  if (PoseWithinPrior(prior, result->world_from_rig(), &why)) return;
  result->status = LocalizationStatus::kRejected;
  result->reason = why;
}

// Two pinhole cameras back to back, each with up to 300 features: the vocabulary's centroids
// as descriptors, on a grid of keypoints.
void Localizer::WarmUp() const {
  RigCalibration rig;
  RigFrame frame;
  const auto& centroids = map_.vocabulary.centroids();
  const size_t features = std::min<size_t>(300, static_cast<size_t>(centroids.rows()));
  for (int c = 0; c < 2; ++c) {
    RigCamera camera;
    camera.name = "warm-up " + std::to_string(c);
    camera.camera.model = CameraModelId::kPinhole;
    camera.camera.width = 640;
    camera.camera.height = 480;
    camera.camera.params = {500, 500, 320, 240};
    camera.cam_from_rig.rotation = Eigen::Quaterniond(Eigen::AngleAxisd(c * M_PI, Eigen::Vector3d::UnitY()));
    rig.cameras.push_back(camera);
    FeatureSet set;
    for (size_t k = 0; k < features; ++k) {
      set.keypoints.push_back(static_cast<float>(10 + (k * 37) % 620));
      set.keypoints.push_back(static_cast<float>(10 + (k * 53) % 460));
      const size_t word = (k * 7919 + static_cast<size_t>(c) * 104729) % static_cast<size_t>(centroids.rows());
      for (int d = 0; d < centroids.cols(); ++d)
        set.descriptors.push_back(static_cast<uint8_t>(std::clamp(centroids(static_cast<Eigen::Index>(word), d), 0.0f, 255.0f)));
    }
    frame.cameras.push_back(std::move(set));
  }
  if (features == 0) return;
  Localize(rig, frame);  // the result does not matter
}


}  // namespace rigloc
