// Iterative RANSAC run alongside prioritized matching (Geppert et al. 2019, "Visual
// localization"): correspondences arrive in batches; the best `num_hypotheses` (5) poses are kept
// and re-scored on every batch first, and estimation stops as soon as one passes the acceptance
// rule. New hypotheses come from samples whose first correspondence is a recently added one and
// whose other two are co-visible with it in the map (they were seen together in a mapping image);
// once every recent correspondence has been the first of `samples_per_recent` samples, the first
// is drawn from all correspondences.
#pragma once

#include <cstdint>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include "core/pose/generalized_absolute_pose.h"
#include "core/pose/pose_ambiguity.h"

namespace rigloc {

// The paper's acceptance rule: >= min_inliers, >= min_inlier_ratio of the correspondences, and
// inliers in strictly more than min_camera_fraction of the cameras.
struct AcceptanceRule {
  size_t min_inliers = 15;
  double min_inlier_ratio = 0.2;
  double min_camera_fraction = 0.5;
  // A camera counts as "having inliers" with at least this many (beyond the paper, which counts
  // any; one or two stray inliers are weak evidence, and early acceptance makes that matter).
  size_t min_inliers_per_camera = 3;

  bool IsValid(std::string* error) const;
  // Empty if accepted, else the rule that failed, in words.
  std::string Check(size_t num_inliers, size_t num_correspondences, size_t cameras_with_inliers,
                    size_t num_cameras) const;
};

struct IterativeRansacOptions {
  size_t num_hypotheses = 5;
  int iterations_per_batch = 20;
  int samples_per_recent = 3;
  // The inlier threshold, the solver choice, the iteration cap and the seed are the batch
  // RANSAC's (RansacOptions, passed beside these): one place for both estimators.
  // With a single camera the paper's camera rule says nothing, and a repeated structure can give
  // a consistent wrong cluster of the first few dozen matches (entry-P10: 70 of 73 matches 22 m
  // off). Early acceptance (Step) then waits for Active Search's own stop, this many matches;
  // Finish() decides on whatever there is.
  size_t min_correspondences_single_camera = 100;
  // ... and has drawn this many samples, so it accepts the best of them, not the first: one
  // minimal sample of a planar facade can give a pose that its refinement carries to a wrong
  // minimum with every match an inlier (fountain-P11 0005.jpg: 115 of 115, 7.4 m off).
  int min_iterations_single_camera = 20;
  // Beyond the paper: local optimization (LO-RANSAC, Chum, Matas, Kittler 2003). Whenever the
  // best hypothesis has grown to `lo_growth` times the inliers it had when last optimized (and
  // has at least `lo_min_inliers`), it is refined on its inliers (RefineRigPose) and re-scored,
  // and the refined pose replaces it if it has at least as many inliers. Co-visibility-guided
  // samples come from one camera (a mapping image saw the three points), and a pose from three
  // points of one camera is often too coarse to make the other cameras' matches inliers: the
  // rule's "more than half of the cameras" then waits for the final RANSAC (robotcar: every
  // feature of the frame matched, 5x the median time); refined on its ~100 inliers it passes.
  bool local_optimization = true;
  size_t lo_min_inliers = 8;
  double lo_growth = 1.5;
  // Beyond the paper: before a hypothesis is accepted early, whether its inliers pin it down
  // (core/pose/pose_ambiguity.h). The first matches of a frame can lie on one small patch that a
  // distinct pose fits as well (fountain-P11: accepted 8 m and 51 deg off); then the distinct
  // pose joins the hypotheses and early acceptance waits for the next batch's matches, which
  // come from elsewhere in the images. Finish() decides without it (the localizer's own check
  // of the final pose rejects a pose still ambiguous then). samples = 0: off.
  AmbiguityOptions ambiguity;
};

struct Hypothesis {
  Rigid3d rig_from_world;
  size_t num_inliers = 0;
  size_t cameras_with_inliers = 0;
  // Inliers when this pose was last locally optimized (0: never).
  size_t optimized_at = 0;
};

class IterativeRansac {
 public:
  // `covisible(a, b)`: whether correspondences a and b (indices) were seen together in the map.
  // May be empty: the second and third correspondences of a sample are then drawn uniformly.
  using Covisibility = std::function<bool(size_t a, size_t b)>;

  IterativeRansac(std::vector<Rigid3d> cams_from_rig, AcceptanceRule rule, RansacOptions ransac,
                  IterativeRansacOptions options, Covisibility covisible);

  // Adds correspondences; the next Step() samples from them first.
  void Add(const std::vector<RigCorrespondence>& batch);
  // Re-scores the kept hypotheses, then samples. Returns true once a hypothesis is accepted.
  bool Step();
  // Plain RANSAC over everything (when matching ran out of features without acceptance), then
  // the acceptance check. Returns true if accepted.
  bool Finish();

  bool accepted() const { return accepted_; }
  // Best hypothesis (the accepted one if any). Valid if has_hypothesis().
  bool has_hypothesis() const { return !hypotheses_.empty(); }
  const Hypothesis& best() const { return hypotheses_.front(); }
  const std::vector<Hypothesis>& hypotheses() const { return hypotheses_; }
  const std::vector<RigCorrespondence>& correspondences() const { return correspondences_; }
  int iterations() const { return iterations_; }
  // Local optimizations run, and how many of them replaced the best hypothesis.
  int local_optimizations() const { return local_optimizations_; }
  int local_improvements() const { return local_improvements_; }
  const std::string& rejection() const { return rejection_; }
  // Early acceptances put off because the passing pose was ambiguous, and the last such reason.
  int ambiguity_deferrals() const { return ambiguity_deferrals_; }
  const std::string& last_ambiguity() const { return last_ambiguity_; }
  // Accepted early after the ambiguity probe found the pose unambiguous.
  bool accepted_after_probe() const { return accepted_after_probe_; }

 private:
  bool EarlyAcceptanceAllowed() const {
    if (deferred_at_ != 0 && correspondences_.size() == deferred_at_) return false;
    return cams_from_rig_.size() > 1 ||
           (correspondences_.size() >= options_.min_correspondences_single_camera &&
            iterations_ >= options_.min_iterations_single_camera);
  }
  // `needed` > 0: may stop early with a count below it (see CountInliersPerCamera).
  Hypothesis Score(const Rigid3d& rig_from_world, size_t needed = 0) const;
  // Whether any pose could pass the rule on the correspondences so far (all of them inliers):
  // Step() samples only then.
  bool AcceptancePossible() const;
  void Consider(const Rigid3d& rig_from_world);
  // `probe`: a passing hypothesis is first probed for ambiguity (early acceptance only).
  bool CheckBest(bool probe);
  // Local optimization of the best hypothesis when it is due (see the options); whether it ran.
  bool OptimizeBest();
  void SortHypotheses();
  // Re-scores the kept hypotheses on all correspondences (keeping when each was optimized).
  void RescoreAll();
  // CheckBest(); if nothing passes, the best is locally optimized (when due) and checked again.
  bool CheckBestOptimizing(bool probe);
  // Two distinct correspondences co-visible with `first`, uniformly among those that are, or
  // false if there are fewer than two.
  bool PickCovisible(size_t first, size_t* second, size_t* third);

  std::vector<Rigid3d> cams_from_rig_;
  AcceptanceRule rule_;
  RansacOptions ransac_;
  IterativeRansacOptions options_;
  Covisibility covisible_;
  std::vector<RigCorrespondence> correspondences_;
  std::vector<int> times_sampled_first_;
  std::vector<size_t> covisible_scratch_;
  std::vector<size_t> per_camera_;  // correspondences per camera
  size_t recent_begin_ = 0;
  std::vector<Hypothesis> hypotheses_;  // sorted, best first
  std::mt19937_64 rng_;
  int iterations_ = 0;
  int local_optimizations_ = 0;
  int local_improvements_ = 0;
  std::vector<char> mask_scratch_;
  bool accepted_ = false;
  std::string rejection_;
  size_t deferred_at_ = 0;  // correspondences when an early acceptance was last put off
  int ambiguity_deferrals_ = 0;
  std::string last_ambiguity_;
  bool accepted_after_probe_ = false;
};

}  // namespace rigloc
