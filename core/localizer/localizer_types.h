// The localizer's vocabulary, shared by the localizer and its per-mode strategies
// (core/localizer/strategies.h): the modes, the options, the status and the statistics of a
// localization.
#pragma once

#include <cstdint>
#include <string>

#include "core/localizer/camera_check.h"
#include "core/matching/active_search.h"
#include "core/matching/exhaustive_matcher.h"
#include "core/pose/calibrated_refinement.h"
#include "core/pose/generalized_absolute_pose.h"
#include "core/pose/iterative_ransac.h"

namespace rigloc {

enum class LocalizationMode { kRig, kExhaustive, kActiveSearchGC, kActiveSearchMono };
std::string ModeName(LocalizationMode mode);
// Throws InputError for an unknown name (rig, exhaustive, active-search-gc, active-search-mono).
LocalizationMode ModeFromName(const std::string& name);

using AcceptanceOptions = AcceptanceRule;

struct LocalizerOptions {
  LocalizationMode mode = LocalizationMode::kRig;
  // The 2D->3D matching of every mode (its ratio test); the exhaustive mode matches with it
  // alone, the prioritized modes add Active Search's own options.
  MatchingOptions matching;
  ActiveSearchOptions active_search;  // prioritized modes
  // Both estimators' (the batch RANSAC of the exhaustive and Active Search modes, the iterative
  // one of rig mode): the solver choice, the iteration cap, the seed. max_angular_error is not
  // read: the threshold comes from max_reprojection_error_px and the rig's focal lengths.
  RansacOptions ransac;
  IterativeRansacOptions iterative_ransac;  // rig mode's own (hypotheses, batches, LO)
  AcceptanceOptions acceptance;
  // Threads assigning the frame's features to words (every mode; the words do not depend on it).
  int word_threads = 2;
  // Matches per batch handed from matching to pose estimation (rig mode).
  size_t batch_size = 8;
  // Run pose estimation on its own thread, concurrently with matching (rig mode, the paper's
  // design). false interleaves them on the calling thread: deterministic (tests), and on the
  // 2-core machine of docs/BENCHMARKS.md also as fast or faster (per frame the second thread's
  // start and the batch hand-offs cost more than the overlap saves), so it is the default.
  bool parallel = false;
  // Active Search's per-image stop (active-search-gc and -mono).
  size_t active_search_max_matches = 100;
  // The camera used by active-search-mono.
  uint32_t mono_camera = 0;
  // Co-visible neighbours per point for back-matching (MapIndex).
  int num_neighbors = 200;
  // With a pose prior: map points farther than this (plus the position uncertainty) from the
  // prior position are not candidates.
  double prior_max_range = 100;
  // Inlier threshold in pixels, turned into an angle with the rig's mean focal length.
  double max_reprojection_error_px = 4.0;
  int refinement_rounds = 2;
  // Beyond the paper (issue 22): the final refinement and the covariance take the inliers within
  // three measured sigmas of the residuals when that is wider than the threshold (at most twice
  // it), so that noisier features than the threshold allows for are not fitted truncated.
  bool adapt_refinement_threshold = true;
  // Beyond the paper: after a pose is accepted, match every feature again against the map points
  // within guided_window (times the inlier angle) of its ray through that pose (ratio test at
  // guided_ratio; a lone candidate is kept), and refine on all of them. The prioritized modes
  // stop at ~100 matches, enough to be right but not to be precise; this buys precision (on
  // real images 0.2 cm instead of 3 cm, docs/BENCHMARKS.md) for the cost of an exhaustive pass
  // with a tight filter, and verifies the accepted pose (guided_min_kept, guided_min_ratio).
  bool guided_refinement = false;
  double guided_window = 2.0;
  double guided_ratio = 0.8;
  // The refined pose is kept only if this fraction of the accepted pose's inliers stay inliers.
  double guided_min_kept = 0.9;
  // Verification: below this fraction of inliers among the guided matches, a pose accepted by
  // a prioritized mode (early, possibly on a consistent wrong cluster of repeated structure) is
  // set aside and the frame decided again in exhaustive mode. A pose decided on every feature
  // (exhaustive mode, or that retry) that fails it is returned as its plain RANSAC pose, without
  // the guided refinement, and the result says so (stats.pose_refinement): a correct pose is never lost
  // to the verification (a Strecha image with 210 of 268 guided matches as inliers was rejected,
  // its plain pose 4 mm off).
  double guided_min_ratio = 0.8;
  // Calibration consistency (core/localizer/camera_check.h): after a rig pose is accepted, each
  // camera alone against it. One camera (or a minority of the judged cameras) disagreeing: the
  // pose is estimated again without it and the result names it in calibration_suspects; no
  // consistent majority: rejected.
  CameraCheckOptions camera_check;
  // The rig calibration's uncertainty (core/pose/calibrated_refinement.h): when set, the final
  // refinement of a rig pose also estimates a small correction of every camera's extrinsic
  // under this prior, so that a camera slightly off does not pull the rig pose (0: trusted).
  CalibrationUncertainty calibration_uncertainty;
  // Beyond the paper: the final pose of every mode is rejected when a distinct pose fits its
  // inliers as well (core/pose/pose_ambiguity.h): the matches then do not say which of the two
  // the rig is at, and a covariance around one of them would be a confident wrong answer. Rig
  // mode's iterative RANSAC also puts off early acceptance of such a pose
  // (IterativeRansacOptions::ambiguity). samples = 0: off.
  AmbiguityOptions ambiguity;

  bool IsValid(std::string* error) const;
};

enum class LocalizationStatus { kLocalized, kTooFewMatches, kNoPose, kRejected };
std::string StatusName(LocalizationStatus status);

struct InlierMatch {
  uint32_t camera = 0;
  uint32_t keypoint = 0;
  uint64_t point_id = 0;  // COLMAP point3D id
  Eigen::Vector3d point_in_world = Eigen::Vector3d::Zero();
  double angular_error = 0;  // radians
};

struct LocalizationStats {
  size_t num_features = 0;
  size_t num_matches = 0;
  size_t num_inliers = 0;
  double inlier_ratio = 0;
  size_t cameras_with_inliers = 0;
  size_t descriptor_comparisons = 0;
  size_t features_matched = 0;  // features for which a 2D->3D search was run
  size_t prior_candidates = 0;  // map points in range of the pose prior (0 without prior)
  double time_prior_ms = 0;     // pre-selection of the candidates around the prior
  size_t back_matches = 0;
  size_t guided_matches = 0;  // matches of the guided refinement (0 when off)
  // Which pose a LOCALIZED result returns: RANSAC's, refined on its inliers ("plain"); the
  // guided refinement's ("guided"); or the plain one because the guided verification failed on
  // a pose decided on every feature ("plain, guided verification failed").
  enum class PoseRefinement { kPlain, kGuided, kPlainVerificationFailed };
  PoseRefinement pose_refinement = PoseRefinement::kPlain;
  int ransac_iterations = 0;
  // Early acceptances put off because the passing pose was ambiguous (rig mode).
  int ambiguity_deferrals = 0;
  double time_rays_ms = 0;
  double time_words_ms = 0;
  double time_matching_ms = 0;
  double time_ransac_ms = 0;
  double time_refine_ms = 0;  // including the guided refinement
  double time_check_ms = 0;   // the calibration consistency check (camera_check.h) and the ambiguity probe
  // The rig mode's early pose failed the guided verification and the frame was decided again
  // in exhaustive mode (its matching and RANSAC times are then the retry's).
  bool exhaustive_retry = false;
  // From the start of matching (rays, words, matching) to a pose or a failure: the paper's
  // runtime (feature extraction excluded).
  double time_total_ms = 0;
};

}  // namespace rigloc
