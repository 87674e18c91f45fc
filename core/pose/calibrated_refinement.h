// Rig pose refinement that knows the rig calibration is not perfect (beyond the paper; issue 23).
// A real rig's cam_from_rig is off by a centimetre or a tenth of a degree: a side camera turned
// by 0.2 deg sees a facade 10 m away 3.5 cm along the direction of travel, and the rigid
// refinement pulls the rig pose there (rigloc-bench --workload carrig --rig-vs-cameras
// --calibration-error-m 0.02 --calibration-error-deg 0.2: the rig 1.3x its cameras' median
// error, biased along travel). Here every camera's extrinsic gets a small correction
// D_c (cam_from_rig' = D_c cam_from_rig) with a Gaussian prior of the calibration's stated
// uncertainty, estimated with the rig pose (maximum a posteriori): a camera that disagrees a
// little is explained by its correction instead of moving the rig, in proportion to how
// uncertain the calibration is said to be.
#pragma once

#include <vector>

#include "core/geometry/rigid3.h"
#include "core/pose/generalized_absolute_pose.h"

namespace rigloc {

struct CalibrationUncertainty {
  double translation_m = 0;  // per-axis sigma of a camera's position in the rig
  double rotation_rad = 0;   // per-axis sigma of its orientation
  bool enabled() const { return translation_m > 0 && rotation_rad > 0; }
};

// Levenberg-Marquardt on rig_from_world and one correction per camera slot, on the masked
// correspondences with the Cauchy loss of RefineRigPose (`loss_scale`) and the priors, the ray
// noise estimated from the rigid residuals (their median). Returns rig_from_world; with
// `corrections`, also the D_c. The input pose is returned for fewer than 2 cameras with
// correspondences or a failed step.
Rigid3d RefineRigPoseWithCalibrationUncertainty(
    const std::vector<Rigid3d>& cams_from_rig, const std::vector<RigCorrespondence>& correspondences,
    const std::vector<char>& inlier_mask, const Rigid3d& rig_from_world, double loss_scale,
    const CalibrationUncertainty& uncertainty, std::vector<Rigid3d>* corrections = nullptr);

}  // namespace rigloc
