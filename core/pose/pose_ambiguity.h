// Whether an inlier set pins its pose down: a distinct pose that fits the same inliers about as
// well as the estimate means the matches so far cannot tell the two apart.
//
// The case it is for: the first matches of a frame can all lie on one small patch (fountain-P11
// 0005.jpg: 85 inliers on 150 x 140 px of a 1536 x 1024 image), seen nearly affinely, where a
// pose flipped about the patch fits as well as the true one (the planar pose ambiguity; under
// weak perspective the two are exact mirror solutions). The true pose explained every one of
// the 85 inliers of a pose 8 m and 51 deg off that the paper's rule had accepted. A count of
// inliers within the threshold cannot show it: real photos' residuals are a tenth of a 4 px
// threshold, and a pose 7 m off keeps 97 % of a right pose's inliers within it, at 38 times
// the fit's cost. So the probe compares fits: it draws minimal samples from the inliers (three
// of one camera, central P3P), keeps the distinct solution with the lowest truncated squared
// error on them (MSAC's cost), refines it on what it explains, and calls the estimate ambiguous
// when that cost exceeds the estimate's by at most `max_cost_increase` times the estimate's
// mean squared error: a difference the inliers' own noise could make.
#pragma once

#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "core/pose/generalized_absolute_pose.h"

namespace rigloc {

struct AmbiguityOptions {
  // Minimal samples drawn from the inliers (0: no probe).
  int samples = 32;
  // At most this many of the inliers (evenly spread over them) are probed.
  size_t max_inliers = 400;
  // A pose is distinct from the estimate if it is rotated more than this from it, or its centre
  // is farther than `min_relative_offset` times the inliers' median distance from the rig.
  double min_rotation = 5.0 * M_PI / 180.0;
  double min_relative_offset = 0.1;
  // Ambiguous when a distinct pose's cost on the inliers is at most the estimate's plus this
  // many times the estimate's mean squared error (12.6: chi-square of 6 degrees of freedom at
  // 95 %, the likelihood-ratio region of a 6-DoF pose).
  double max_cost_increase = 12.6;
  // ... and it explains (within the threshold) at least this share of them: with noisy features
  // the truncated cost charges a miss little (night: a pose explaining 13 of 28 inliers was
  // +9.9), while both poses of a true ambiguity explain nearly all.
  double min_explained_share = 0.8;
  uint64_t seed = 11;

  bool enabled() const { return samples > 0; }
  bool IsValid(std::string* error) const;
};

struct PoseAmbiguity {
  // The distinct pose that fits the inliers best (when one was found).
  bool have_alternative = false;
  Rigid3d rig_from_world;
  size_t explained = 0;  // of the inliers, within the threshold, by the alternative
  size_t inliers = 0;    // all of them (the probe may have used a subset)
  double offset_m = 0;  // between the two rig centres
  double rotation_rad = 0;
  double cost = 0;              // the estimate's, on its inliers
  double alternative_cost = 0;  // the alternative's, on the same inliers
  // (alternative_cost - cost) / (cost / inliers): the alternative's worse fit in units of the
  // estimate's mean squared error.
  double cost_increase = 0;
  bool ambiguous = false;  // cost_increase <= max_cost_increase, explained share >= the minimum

  // "a pose 8.10 m and 50.6 deg away fits the 85 inliers as well (cost +3.2 mean squared errors;
  // it explains 85 of them)", or that no distinct pose explains most of them.
  std::string Describe() const;
};

// `refine_estimate`: the estimate is a minimal sample's pose (a RANSAC hypothesis), refined on
// its inliers before the comparison; otherwise it is refined already. (A coarse hypothesis
// compared as it is loses to its own refinement, 1 m and 6 deg away.)
PoseAmbiguity ProbePoseAmbiguity(const std::vector<Rigid3d>& cams_from_rig,
                                 const std::vector<RigCorrespondence>& correspondences,
                                 const std::vector<char>& inlier_mask, const Rigid3d& rig_from_world,
                                 double max_angular_error, bool refine_estimate,
                                 const AmbiguityOptions& options);

}  // namespace rigloc
