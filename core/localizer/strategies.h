// One strategy per localization mode (core/localizer/localizer.h lists the modes): from a
// prepared frame to 2D-3D matches and a candidate rig pose. The localizer does what is shared
// around it: prepare the frame (rays, words), set up the prior's candidate filter, then, after
// the strategy, decide (refine, the paper's acceptance rule, the camera check), the guided
// refinement and the exhaustive retry.
//   exhaustive          every feature matched (MatchExhaustive), then one RANSAC;
//   active-search-gc    Active Search in each camera up to its own stop, then one generalized
//   active-search-mono  RANSAC over all matches (one camera, central P3P);
//   rig                 prioritized matching across the cameras feeding the iterative RANSAC
//                       in batches (batch_pipeline.h), stopping at the first accepted pose.
// A new mode is a new strategy; Localize does not change.
#pragma once

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "core/localizer/localizer_types.h"
#include "core/map/map_index.h"
#include "core/matching/prepared_frame.h"
#include "core/prior/pose_prior.h"

namespace rigloc {

// What every strategy gets: the prepared frame and the cameras it uses (all of the rig, or the
// monocular mode's one), their cam_from_rig and slots (rig camera -> index in cams_from_rig,
// -1 if unused), the inlier threshold, the prior's candidate filter (or none) and the
// cancellation poll.
struct StrategyInput {
  const PreparedFrame* prepared = nullptr;
  std::vector<uint32_t> cameras;
  std::vector<Rigid3d> cams_from_rig;
  std::vector<int> camera_slot;
  double max_angular_error = 0;
  const CandidateFilter* filter = nullptr;
  // The pose prior, if any: RANSAC keeps no pose outside its bounds (PoseWithinPrior).
  const PosePrior* prior = nullptr;
  std::function<bool()> cancelled;
};

struct StrategyOutput {
  std::vector<Match2D3D> matches;  // those the pose was estimated from
  bool have_pose = false;
  Rigid3d rig_from_world;
  std::string reason;  // why it was accepted or rejected, when the estimator says
  bool cancelled = false;
  // The estimator accepted the pose after probing its inliers for ambiguity (rig mode's early
  // acceptance): the localizer need not probe the refined pose again.
  bool ambiguity_probed = false;
};

class LocalizationStrategy {
 public:
  virtual ~LocalizationStrategy() = default;
  // Matches and estimates; fills the matching and RANSAC fields of `stats`.
  virtual StrategyOutput MatchAndEstimate(const StrategyInput& input, LocalizationStats* stats) const = 0;
};

// The strategy of `mode`, reading `map`, `index` and `options` (which must outlive it).
std::unique_ptr<LocalizationStrategy> MakeStrategy(LocalizationMode mode, const Map& map,
                                                   const MapIndex& index, const LocalizerOptions& options);

// Correspondences for `matches` in the rig restricted to the used cameras (camera indices
// remapped through `camera_slot`).
std::vector<RigCorrespondence> ToCorrespondences(const Map& map, const PreparedFrame& prepared,
                                                 const std::vector<Match2D3D>& matches,
                                                 const std::vector<int>& camera_slot);

}  // namespace rigloc
