// Localization of one rig frame against the map (Geppert et al. 2019, "Visual localization"):
// features -> rays and words -> 2D-3D matches -> generalized P3P RANSAC -> refinement ->
// acceptance by the paper's rule. Four modes, built from the same parts so that comparisons are
// fair:
//   rig                 prioritized matching across cameras (c_I), bi-directional, back-matching,
//                       in parallel with iterative RANSAC that stops at the first accepted pose
//                       (the paper);
//   exhaustive          match every feature, then RANSAC (the skeleton baseline);
//   active-search-gc    Active Search in each camera independently up to 100 matches, then
//                       generalized RANSAC on all matches ("Active Search + GC");
//   active-search-mono  Active Search in one camera, central P3P ("Active Search").
//
// Acceptance (paper): a pose is accepted if it has >= min_inlier_ratio (20 %) inliers among the
// matches, >= min_inliers (15) inliers, and inliers in more than half of the rig's cameras; a
// match is an inlier when its angular error is below the RANSAC threshold, which must itself stay
// below 10 degrees (the paper's angular bound; rigloc's default is derived from 4 px).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "core/geometry/rig.h"
#include "core/io/query_format.h"
#include "core/map/map.h"
#include <functional>
#include <memory>

#include "core/localizer/camera_check.h"
#include "core/localizer/localizer_types.h"
#include "core/localizer/strategies.h"
#include "core/util/timer.h"
#include "core/pose/calibrated_refinement.h"
#include "core/pose/pose_uncertainty.h"
#include "core/map/map_index.h"
#include "core/matching/active_search.h"
#include "core/matching/exhaustive_matcher.h"
#include "core/pose/generalized_absolute_pose.h"
#include "core/pose/iterative_ransac.h"
#include "core/prior/pose_prior.h"

namespace rigloc {

struct LocalizationResult {
  LocalizationStatus status = LocalizationStatus::kNoPose;
  std::string reason;
  Rigid3d rig_from_world;
  std::vector<InlierMatch> inliers;
  // The matches within the final refinement's threshold when it was wider than the inlier
  // threshold (adapt_refinement_threshold: the residuals said the features are noisier than
  // the threshold allows for), else empty (the same as `inliers`): what the pose and its
  // covariance were estimated from, and so what a session's window takes.
  std::vector<InlierMatch> refinement_inliers;
  std::vector<size_t> inliers_per_camera;
  // Per camera of the rig (empty when the check did not run: no accepted pose, one camera).
  std::vector<CameraCheck> camera_checks;
  // Cameras whose matches disagree with the rig pose (their cam_from_rig is suspect); a
  // localized result was estimated without them.
  std::vector<uint32_t> calibration_suspects;
  // How far to trust the pose (core/pose/pose_uncertainty.h), from the final refinement.
  PoseUncertainty uncertainty;
  LocalizationStats stats;
  // Set by MoveResultToFrameTimestamp: the pose the features show (rig_from_world is then at
  // the frame's timestamp; the inliers' angular errors stay at this pose).
  std::optional<Rigid3d> world_from_rig_at_exposure;
  bool success() const { return status == LocalizationStatus::kLocalized; }
  Rigid3d world_from_rig() const { return rig_from_world.Inverse(); }
};

// With a stated exposure delay, a LOCALIZED result's pose and covariance moved from where the
// features were taken to the frame's timestamp along `twist` (core/pose/exposure_timing.h).
// Nothing changes without a stated delay or a pose, or when it was moved already.
void MoveResultToFrameTimestamp(const ExposureTiming& timing, const RigTwist& twist,
                                LocalizationResult* result);

// A LOCALIZED result whose pose lies outside the prior's bounds (PoseWithinPrior: position, and
// rotation within twice the heading uncertainty) becomes kRejected (the pose contradicts the
// prior).
void RejectOutsidePrior(const PosePrior& prior, LocalizationResult* result);

class Localizer {
 public:
  // Throws InputError if the options are invalid. Builds the map index unless one is given
  // (it can be shared by localizers of the same map).
  Localizer(const Map& map, LocalizerOptions options,
            std::shared_ptr<const MapIndex> index = nullptr);

  // `frame` must have passed CheckRigFrame against `rig`. Thread-safe (the map is read-only).
  LocalizationResult Localize(const RigCalibration& rig, const RigFrame& frame) const;

  // Same, with another mode (the options are otherwise this localizer's) and an optional pose
  // prior for candidate filtering (must have passed PosePrior::Check).
  // `cancelled`, when given, is polled between stages (after the word assignment, between the
  // rig mode's matching batches, before refinement and before an exhaustive retry): once it
  // returns true the localization stops with status kNoPose and the reason "cancelled: ...".
  // `ratio_2d3d`, when given, replaces the options' 2D->3D ratio test for this call (a
  // request's own; in (0, 1]).
  LocalizationResult Localize(const RigCalibration& rig, const RigFrame& frame,
                              LocalizationMode mode, const PosePrior* prior = nullptr,
                              const std::function<bool()>* cancelled = nullptr,
                              std::optional<double> ratio_2d3d = std::nullopt) const;

  // Localizes a synthetic two-camera frame of the map's own visual words, so that what the first
  // real frame needs (pages of the map and index, allocator arenas, lazily built tables) is
  // touched before it arrives: the first frame of a process cost 3-4x without it. On the
  // calling thread; the result does not matter.
  void WarmUp() const;

  const LocalizerOptions& options() const { return options_; }
  const std::shared_ptr<const MapIndex>& index() const { return index_; }

 private:
  LocalizationResult Finish(const RigCalibration& rig, const PreparedFrame& prepared,
                            const std::vector<Match2D3D>& matches,
                            const std::vector<uint32_t>& cameras, bool have_pose,
                            const Rigid3d& rig_from_world, double max_angular_error,
                            LocalizationResult result) const;
  // The final pose's inliers probed for a distinct pose that fits them as well
  // (core/pose/pose_ambiguity.h): if there is one, the result is rejected and says why.
  void RejectAmbiguous(const RigCalibration& rig, const PreparedFrame& prepared,
                       double max_angular_error, LocalizationResult* result) const;
  // Localize after the frame's preparation (the exhaustive retry reuses it); `total` runs from
  // the start of the localization.
  // `call`: the options of this call (the localizer's, with the request's own ratio).
  LocalizationResult LocalizePrepared(const RigCalibration& rig, const PreparedFrame& prepared,
                                      LocalizationMode mode, const PosePrior* prior,
                                      const std::function<bool()>* cancelled, const Timer& total,
                                      const LocalizerOptions& call) const;
  // The cameras a mode uses, their slots and the inlier threshold.
  StrategyInput StrategyInputFor(const RigCalibration& rig, const PreparedFrame& prepared,
                                 LocalizationMode mode) const;
  // False when the accepted pose fails the guided verification (result rejected).
  bool RefineGuided(const RigCalibration& rig, const PreparedFrame& prepared,
                    const std::vector<uint32_t>& cameras, double max_angular_error,
                    LocalizationResult* result) const;
  const Map& map_;
  LocalizerOptions options_;
  std::shared_ptr<const MapIndex> index_;
  PointGrid2D grid_;
};

}  // namespace rigloc
