#include "core/pose/iterative_ransac.h"

#include <algorithm>

namespace rigloc {

bool AcceptanceRule::IsValid(std::string* error) const {
  if (min_inliers < 3) {
    *error = "min_inliers = " + std::to_string(min_inliers) + ". Violated constraint: >= 3";
    return false;
  }
  if (!(min_inlier_ratio >= 0 && min_inlier_ratio <= 1)) {
    *error = "min_inlier_ratio = " + std::to_string(min_inlier_ratio) +
             ". Violated constraint: 0 <= min_inlier_ratio <= 1";
    return false;
  }
  if (min_inliers_per_camera < 1) {
    *error = "min_inliers_per_camera = 0. Violated constraint: >= 1";
    return false;
  }
  if (!(min_camera_fraction >= 0 && min_camera_fraction < 1)) {
    *error = "min_camera_fraction = " + std::to_string(min_camera_fraction) +
             ". Violated constraint: 0 <= min_camera_fraction < 1";
    return false;
  }
  return true;
}

std::string AcceptanceRule::Check(size_t num_inliers, size_t num_correspondences,
                                  size_t cameras_with_inliers, size_t num_cameras) const {
  if (num_inliers < min_inliers)
    return std::to_string(num_inliers) + " inliers < " + std::to_string(min_inliers);
  const double ratio = num_correspondences ? static_cast<double>(num_inliers) / num_correspondences : 0;
  if (ratio < min_inlier_ratio)
    return "inlier ratio " + std::to_string(ratio) + " < " + std::to_string(min_inlier_ratio);
  if (!(cameras_with_inliers > min_camera_fraction * num_cameras))
    return "inliers in " + std::to_string(cameras_with_inliers) + " of " +
           std::to_string(num_cameras) + " cameras, need more than " +
           std::to_string(static_cast<int>(min_camera_fraction * 100)) + " %";
  return "";
}

IterativeRansac::IterativeRansac(std::vector<Rigid3d> cams_from_rig, AcceptanceRule rule,
                                 RansacOptions ransac, IterativeRansacOptions options,
                                 Covisibility covisible)
    : cams_from_rig_(std::move(cams_from_rig)),
      rule_(rule),
      ransac_(ransac),
      options_(options),
      covisible_(std::move(covisible)),
      rng_(ransac.seed) {}

void IterativeRansac::Add(const std::vector<RigCorrespondence>& batch) {
  recent_begin_ = correspondences_.size();
  correspondences_.insert(correspondences_.end(), batch.begin(), batch.end());
  times_sampled_first_.resize(correspondences_.size(), 0);
  per_camera_.resize(cams_from_rig_.size(), 0);
  for (const auto& correspondence : batch)
    if (correspondence.camera < per_camera_.size()) ++per_camera_[correspondence.camera];
}

bool IterativeRansac::AcceptancePossible() const {
  // Even if every correspondence were an inlier: enough of them, in enough cameras.
  if (correspondences_.size() < std::max<size_t>(3, rule_.min_inliers)) return false;
  size_t cameras = 0;
  for (size_t count : per_camera_) cameras += count >= rule_.min_inliers_per_camera;
  return cameras > rule_.min_camera_fraction * cams_from_rig_.size();
}

Hypothesis IterativeRansac::Score(const Rigid3d& rig_from_world, size_t needed) const {
  Hypothesis hypothesis;
  hypothesis.rig_from_world = rig_from_world;
  std::vector<size_t> camera_inliers;
  hypothesis.num_inliers = CountInliersPerCamera(cams_from_rig_, correspondences_, rig_from_world,
                                                 ransac_.max_angular_error, &camera_inliers,
                                                 nullptr, needed);
  for (size_t count : camera_inliers)
    hypothesis.cameras_with_inliers += count >= rule_.min_inliers_per_camera;
  return hypothesis;
}

void IterativeRansac::Consider(const Rigid3d& rig_from_world) {
  if (ransac_.pose_allowed && !ransac_.pose_allowed(rig_from_world)) return;
  // Kept only with at least 3 inliers and, with the set full, more than its worst.
  const bool full = !hypotheses_.empty() && hypotheses_.size() >= options_.num_hypotheses;
  const size_t needed = std::max<size_t>(3, full ? hypotheses_.back().num_inliers + 1 : 3);
  const Hypothesis hypothesis = Score(rig_from_world, needed);
  if (hypothesis.num_inliers < needed) return;
  hypotheses_.push_back(hypothesis);
  SortHypotheses();
  if (hypotheses_.size() > options_.num_hypotheses) hypotheses_.resize(options_.num_hypotheses);
}

void IterativeRansac::SortHypotheses() {
  std::stable_sort(hypotheses_.begin(), hypotheses_.end(),
                   [](const Hypothesis& a, const Hypothesis& b) {
                     return a.num_inliers > b.num_inliers;
                   });
}

void IterativeRansac::RescoreAll() {
  for (auto& hypothesis : hypotheses_) {
    const size_t optimized_at = hypothesis.optimized_at;
    hypothesis = Score(hypothesis.rig_from_world);
    hypothesis.optimized_at = optimized_at;
  }
  SortHypotheses();
}

bool IterativeRansac::CheckBestOptimizing(bool probe) {
  // Only a pose that does not pass as it is gets locally optimized (it costs a refinement).
  if (CheckBest(probe)) return true;
  // A deferral stands until the next batch.
  if (deferred_at_ == correspondences_.size() && probe) return false;
  return OptimizeBest() && CheckBest(probe);
}

bool IterativeRansac::OptimizeBest() {
  if (!options_.local_optimization || hypotheses_.empty()) return false;
  Hypothesis& best = hypotheses_.front();
  if (best.num_inliers < std::max<size_t>(options_.lo_min_inliers, 3) ||
      static_cast<double>(best.num_inliers) < options_.lo_growth * best.optimized_at)
    return false;
  ++local_optimizations_;
  CountInliersPerCamera(cams_from_rig_, correspondences_, best.rig_from_world,
                        ransac_.max_angular_error, nullptr, &mask_scratch_);
  Hypothesis refined =
      Score(RefineRigPose(cams_from_rig_, correspondences_, mask_scratch_, best.rig_from_world,
                          ransac_.max_angular_error));
  if (refined.num_inliers >= best.num_inliers &&
      (!ransac_.pose_allowed || ransac_.pose_allowed(refined.rig_from_world))) {
    ++local_improvements_;
    refined.optimized_at = refined.num_inliers;
    best = refined;
  } else {
    best.optimized_at = best.num_inliers;
  }
  SortHypotheses();
  return true;
}

bool IterativeRansac::CheckBest(bool probe) {
  for (const auto& hypothesis : hypotheses_) {
    const std::string failed =
        rule_.Check(hypothesis.num_inliers, correspondences_.size(),
                    hypothesis.cameras_with_inliers, cams_from_rig_.size());
    if (failed.empty() && probe && options_.ambiguity.enabled()) {
      CountInliers(cams_from_rig_, correspondences_, hypothesis.rig_from_world,
                   ransac_.max_angular_error, &mask_scratch_);
      const PoseAmbiguity ambiguity =
          ProbePoseAmbiguity(cams_from_rig_, correspondences_, mask_scratch_,
                             hypothesis.rig_from_world, ransac_.max_angular_error, true, options_.ambiguity);
      if (ambiguity.ambiguous) {
        // Not yet: the distinct pose competes on the next batches' matches.
        ++ambiguity_deferrals_;
        deferred_at_ = correspondences_.size();
        last_ambiguity_ = ambiguity.Describe();
        rejection_ = "ambiguous: " + last_ambiguity_;
        Consider(ambiguity.rig_from_world);  // may reorder hypotheses_: return at once
        return false;
      }
      accepted_after_probe_ = true;
    }
    if (failed.empty()) {
      // Move the accepted hypothesis to the front.
      const Hypothesis accepted = hypothesis;
      hypotheses_.erase(std::find_if(hypotheses_.begin(), hypotheses_.end(),
                                     [&](const Hypothesis& h) { return &h == &hypothesis; }));
      hypotheses_.insert(hypotheses_.begin(), accepted);
      accepted_ = true;
      rejection_.clear();
      return true;
    }
    if (&hypothesis == &hypotheses_.front()) rejection_ = failed;
  }
  return false;
}

bool IterativeRansac::Step() {
  if (accepted_) return true;
  // Re-score the kept hypotheses on all correspondences (new ones included) first.
  RescoreAll();
  if (EarlyAcceptanceAllowed() && CheckBestOptimizing(true)) return true;
  const size_t n = correspondences_.size();
  if (!AcceptancePossible()) return false;
  for (int k = 0; k < options_.iterations_per_batch && iterations_ < ransac_.max_iterations; ++k) {
    ++iterations_;
    // First: a recent correspondence not yet sampled often enough, else any.
    size_t first = n;
    for (size_t i = recent_begin_; i < n; ++i) {
      if (times_sampled_first_[i] < options_.samples_per_recent) {
        std::uniform_int_distribution<size_t> pick(recent_begin_, n - 1);
        first = pick(rng_);
        if (times_sampled_first_[first] >= options_.samples_per_recent) first = i;
        break;
      }
    }
    if (first == n) first = std::uniform_int_distribution<size_t>(0, n - 1)(rng_);
    ++times_sampled_first_[first];
    // The other two: co-visible with the first if possible.
    size_t second, third;
    if (!PickCovisible(first, &second, &third)) {
      std::uniform_int_distribution<size_t> pick(0, n - 1);
      do second = pick(rng_);
      while (second == first);
      do third = pick(rng_);
      while (third == first || third == second);
    }
    const RigCorrespondence* sample[3] = {&correspondences_[first], &correspondences_[second],
                                          &correspondences_[third]};
    for (const Rigid3d& candidate :
         SolveMinimal(cams_from_rig_, sample, ransac_.central_for_one_camera_samples))
      Consider(candidate);
    // Stop at the first hypothesis that passes, not at the end of the batch's iterations.
    if (EarlyAcceptanceAllowed() && !hypotheses_.empty() &&
        rule_.Check(hypotheses_.front().num_inliers, n, hypotheses_.front().cameras_with_inliers,
                    cams_from_rig_.size())
            .empty())
      break;
  }
  return EarlyAcceptanceAllowed() && CheckBestOptimizing(true);
}

bool IterativeRansac::PickCovisible(size_t first, size_t* second, size_t* third) {
  if (!covisible_) return false;
  const size_t n = correspondences_.size();
  // Rejection sampling: most matches come from back-matching co-visible neighbours, so a few
  // draws usually find two; each draw is uniform over the co-visible ones.
  constexpr int kDraws = 64;
  std::uniform_int_distribution<size_t> pick(0, n - 1);
  size_t found[2];
  int num_found = 0;
  for (int draw = 0; draw < kDraws && num_found < 2; ++draw) {
    const size_t candidate = pick(rng_);
    if (candidate == first || (num_found == 1 && candidate == found[0])) continue;
    if (covisible_(first, candidate)) found[num_found++] = candidate;
  }
  if (num_found < 2) {
    // Few co-visible ones (or none): list them all.
    covisible_scratch_.clear();
    for (size_t candidate = 0; candidate < n; ++candidate)
      if (candidate != first && covisible_(first, candidate)) covisible_scratch_.push_back(candidate);
    if (covisible_scratch_.size() < 2) return false;
    std::uniform_int_distribution<size_t> pick_listed(0, covisible_scratch_.size() - 1);
    found[0] = covisible_scratch_[pick_listed(rng_)];
    do found[1] = covisible_scratch_[pick_listed(rng_)];
    while (found[1] == found[0]);
  }
  *second = found[0];
  *third = found[1];
  return true;
}

bool IterativeRansac::Finish() {
  if (accepted_) return true;
  if (correspondences_.size() >= 3) {
    RansacOptions ransac = ransac_;
    ransac.seed = ransac_.seed + 7;
    const RansacResult result = EstimateRigPoseRansac(cams_from_rig_, correspondences_, ransac);
    iterations_ += result.iterations;
    if (result.success) Consider(result.rig_from_world);
  }
  RescoreAll();
  return CheckBestOptimizing(false);
}

}  // namespace rigloc
