#include "core/localizer/localizer_flags.h"

#include <cmath>

namespace rigloc {

void AddLocalizerFlags(Flags* flags) {
  flags->AddDouble("inlier-threshold-px", 4.0, "RANSAC inlier threshold, pixels");
  flags->AddDouble("ratio", 0.7, "2D-3D ratio test threshold");
  flags->AddBool("camera-check", true,
                 "check each camera alone against an accepted rig pose; name and leave out those "
                 "that disagree (calibration suspects)");
  flags->AddBool("guided-refinement", false,
                 "after a pose is accepted, match all features near their rays and refine on them");
  flags->AddDouble("calibration-sigma-m", 0,
                   "the rig calibration's uncertainty, metres per axis (with "
                   "--calibration-sigma-deg): the rig pose then also estimates small extrinsic "
                   "corrections under this prior; 0 trusts the calibration");
  flags->AddDouble("calibration-sigma-deg", 0, "the rig calibration's uncertainty, degrees per axis");
  flags->AddBool("ambiguity-check", true,
                 "reject a pose when a distinct pose (5 deg or a tenth of the scene's distance away) fits "
                 "its inliers as well, and put off early acceptance of one in rig mode");
  flags->AddBool("adapt-refinement-threshold", true,
                 "the last refinement and the covariance take the inliers within three measured sigmas of "
                 "the residuals when that is wider than the threshold (at most twice it)");
}

void ApplyLocalizerFlags(const Flags& flags, LocalizerOptions* options) {
  options->max_reprojection_error_px = flags.GetDouble("inlier-threshold-px");
  options->matching.ratio_2d3d = flags.GetDouble("ratio");
  options->camera_check.enabled = flags.GetBool("camera-check");
  options->guided_refinement = flags.GetBool("guided-refinement");
  options->calibration_uncertainty.translation_m = flags.GetDouble("calibration-sigma-m");
  options->calibration_uncertainty.rotation_rad = flags.GetDouble("calibration-sigma-deg") * M_PI / 180;
  options->adapt_refinement_threshold = flags.GetBool("adapt-refinement-threshold");
  if (!flags.GetBool("ambiguity-check")) {
    options->ambiguity.samples = 0;
    options->iterative_ransac.ambiguity.samples = 0;
  }
}

}  // namespace rigloc
