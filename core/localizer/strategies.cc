#include "core/localizer/strategies.h"

#include "core/localizer/batch_pipeline.h"
#include "core/util/timer.h"

namespace rigloc {

std::vector<RigCorrespondence> ToCorrespondences(const Map& map, const PreparedFrame& prepared,
                                                 const std::vector<Match2D3D>& matches,
                                                 const std::vector<int>& camera_slot) {
  std::vector<RigCorrespondence> correspondences(matches.size());
  for (size_t i = 0; i < matches.size(); ++i) {
    correspondences[i].camera = static_cast<uint32_t>(camera_slot[matches[i].camera]);
    correspondences[i].ray_in_cam = prepared.cameras[matches[i].camera].rays_in_cam[matches[i].feature];
    correspondences[i].point_in_world = map.points_in_world[matches[i].point];
  }
  return correspondences;
}

namespace {

// RANSAC's options for one call: the rig's inlier threshold, and the prior's bounds on the pose.
RansacOptions RansacFor(const LocalizerOptions& options, const StrategyInput& input) {
  RansacOptions ransac = options.ransac;
  ransac.max_angular_error = input.max_angular_error;
  if (const PosePrior* prior = input.prior)
    ransac.pose_allowed = [prior](const Rigid3d& rig_from_world) {
      return PoseWithinPrior(*prior, rig_from_world.Inverse());
    };
  return ransac;
}

// The batch modes: match, then one RANSAC over all matches.
class BatchStrategy : public LocalizationStrategy {
 public:
  BatchStrategy(const Map& map, const LocalizerOptions& options) : map_(map), options_(options) {}

  StrategyOutput MatchAndEstimate(const StrategyInput& input, LocalizationStats* stats) const override {
    StrategyOutput out;
    Timer timer;
    out.matches = Match(input, stats);
    stats->time_matching_ms = timer.ElapsedMs();
    if (out.matches.size() < options_.acceptance.min_inliers) return out;
    const RansacOptions ransac = RansacFor(options_, input);
    timer.Restart();
    const RansacResult result = EstimateRigPoseRansac(
        input.cams_from_rig, ToCorrespondences(map_, *input.prepared, out.matches, input.camera_slot), ransac);
    stats->time_ransac_ms = timer.ElapsedMs();
    stats->ransac_iterations = result.iterations;
    out.have_pose = result.success;
    out.rig_from_world = result.rig_from_world;
    return out;
  }

 protected:
  virtual std::vector<Match2D3D> Match(const StrategyInput& input, LocalizationStats* stats) const = 0;
  const Map& map_;
  const LocalizerOptions& options_;
};

class ExhaustiveStrategy final : public BatchStrategy {
 public:
  using BatchStrategy::BatchStrategy;

 private:
  std::vector<Match2D3D> Match(const StrategyInput& input, LocalizationStats* stats) const override {
    MatchingStats matching;
    std::vector<Match2D3D> matches = MatchExhaustive(map_, *input.prepared, options_.matching, &matching, input.filter);
    stats->descriptor_comparisons = matching.descriptor_comparisons;
    stats->features_matched = matching.features;
    return matches;
  }
};

// Active Search in each camera independently, each up to its own stop ("Active Search + GC",
// or the monocular mode's one camera).
class ActiveSearchPerCameraStrategy final : public BatchStrategy {
 public:
  ActiveSearchPerCameraStrategy(const Map& map, const MapIndex& index, const LocalizerOptions& options)
      : BatchStrategy(map, options), index_(index) {}

 private:
  std::vector<Match2D3D> Match(const StrategyInput& input, LocalizationStats* stats) const override {
    std::vector<Match2D3D> matches;
    const size_t stop = options_.active_search_max_matches;
    for (uint32_t c : input.cameras) {
      ActiveSearchMatcher matcher(map_, index_, *input.prepared, {c}, options_.matching,
                                  options_.active_search, input.filter);
      while (matcher.MatchesInCamera(c) < stop && matcher.NextBatch(stop - matcher.MatchesInCamera(c), &matches)) {
      }
      stats->descriptor_comparisons += matcher.stats().descriptor_comparisons;
      stats->features_matched += matcher.stats().features;
      stats->back_matches += matcher.stats().back_matches;
    }
    return matches;
  }
  const MapIndex& index_;
};

// The paper's: prioritized matching across cameras (c_I), bi-directional, back-matching, in
// batches to the iterative RANSAC, which keeps the best hypotheses, samples guided by
// co-visibility and stops at the first pose the acceptance rule accepts.
class RigStrategy final : public LocalizationStrategy {
 public:
  RigStrategy(const Map& map, const MapIndex& index, const LocalizerOptions& options)
      : map_(map), index_(index), options_(options) {}

  StrategyOutput MatchAndEstimate(const StrategyInput& input, LocalizationStats* stats) const override {
    StrategyOutput out;
    const PreparedFrame& prepared = *input.prepared;
    ActiveSearchMatcher matcher(map_, index_, prepared, input.cameras, options_.matching,
                                options_.active_search, input.filter);
    const RansacOptions ransac_options = RansacFor(options_, input);
    // Co-visibility of matches through their mapping images (owned by the consumer).
    std::vector<uint32_t> match_points;
    auto covisible = [&](size_t a, size_t b) { return Covisible(map_, match_points[a], match_points[b]); };
    IterativeRansac ransac(input.cams_from_rig, options_.acceptance, ransac_options,
                           options_.iterative_ransac, covisible);
    double ransac_ms = 0;
    const ConsumeBatch consume = [&](const std::vector<Match2D3D>& batch) {
      Timer step;
      for (const auto& match : batch) match_points.push_back(match.point);
      ransac.Add(ToCorrespondences(map_, prepared, batch, input.camera_slot));
      const bool accepted = ransac.Step();
      ransac_ms += step.ElapsedMs();
      return accepted;
    };
    const ProduceBatch produce = [&](std::vector<Match2D3D>* batch) {
      return matcher.NextBatch(options_.batch_size, batch);
    };
    Timer timer;
    if (options_.parallel) {
      RunPipelined(produce, consume, &out.matches);
    } else if (!RunInterleaved(produce, consume, input.cancelled, &out.matches)) {
      out.cancelled = true;
      return out;
    }
    stats->time_matching_ms = timer.ElapsedMs() - (options_.parallel ? 0 : ransac_ms);
    stats->descriptor_comparisons = matcher.stats().descriptor_comparisons;
    stats->features_matched = matcher.stats().features;
    stats->back_matches = matcher.stats().back_matches;
    Timer finish;
    if (ransac.accepted()) {
      // Matching stops at the accepted pose: matches made after the estimator's last batch are
      // dropped, so refinement and the acceptance check see what the estimator accepted.
      out.matches.resize(ransac.correspondences().size());
    } else {
      // Features used up (or the estimator never caught up): a final RANSAC decides.
      if (ransac.correspondences().size() < out.matches.size()) {
        const std::vector<Match2D3D> unseen(out.matches.begin() + ransac.correspondences().size(),
                                            out.matches.end());
        ransac.Add(ToCorrespondences(map_, prepared, unseen, input.camera_slot));
      }
      ransac.Finish();
      if (!ransac.accepted() && !ransac.rejection().empty()) out.reason = ransac.rejection();
    }
    stats->time_ransac_ms = ransac_ms + finish.ElapsedMs();
    stats->ransac_iterations = ransac.iterations();
    stats->ambiguity_deferrals = ransac.ambiguity_deferrals();
    out.have_pose = ransac.has_hypothesis();
    if (out.have_pose) out.rig_from_world = ransac.best().rig_from_world;
    if (ransac.accepted()) out.reason = "accepted after " + std::to_string(out.matches.size()) + " matches";
    if (ransac.ambiguity_deferrals() > 0)
      out.reason += " (early acceptance put off " + std::to_string(ransac.ambiguity_deferrals()) +
                    " times, last: " + ransac.last_ambiguity() + ")";
    out.ambiguity_probed = ransac.accepted_after_probe();
    return out;
  }

 private:
  const Map& map_;
  const MapIndex& index_;
  const LocalizerOptions& options_;
};

}  // namespace

std::unique_ptr<LocalizationStrategy> MakeStrategy(LocalizationMode mode, const Map& map,
                                                   const MapIndex& index, const LocalizerOptions& options) {
  switch (mode) {
    case LocalizationMode::kExhaustive:
      return std::make_unique<ExhaustiveStrategy>(map, options);
    case LocalizationMode::kActiveSearchGC:
    case LocalizationMode::kActiveSearchMono:
      return std::make_unique<ActiveSearchPerCameraStrategy>(map, index, options);
    case LocalizationMode::kRig:
      return std::make_unique<RigStrategy>(map, index, options);
  }
  return nullptr;
}

}  // namespace rigloc
