#include "core/localizer/camera_check.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

namespace rigloc {

bool CameraCheckOptions::IsValid(std::string* error) const {
  if (!(min_explained >= 0 && min_explained <= 1)) {
    *error = "camera_check.min_explained = " + std::to_string(min_explained) +
             ". Violated constraint: within [0, 1]";
    return false;
  }
  if (!(others_angle_factor >= 1 && others_angle_factor <= 10)) {
    *error = "camera_check.others_angle_factor = " + std::to_string(others_angle_factor) +
             ". Violated constraint: within [1, 10]";
    return false;
  }
  if (!(min_joint_f >= 0 && min_joint_f <= 1e6)) {
    *error = "camera_check.min_joint_f = " + std::to_string(min_joint_f) +
             ". Violated constraint: within [0, 1e6]";
    return false;
  }
  if (min_others_inliers < 3) {
    *error = "camera_check.min_others_inliers = " + std::to_string(min_others_inliers) +
             ". Violated constraint: >= 3 (the rays that determine a pose)";
    return false;
  }
  if (min_own_inliers < 4) {
    *error = "camera_check.min_own_inliers = " + std::to_string(min_own_inliers) +
             ". Violated constraint: >= 4 (a P3P sample and one more)";
    return false;
  }
  return true;
}

namespace {

// Sum of squared angular errors of the masked correspondences under a pose.
double SquaredErrorSum(const std::vector<Rigid3d>& cams_from_rig,
                       const std::vector<RigCorrespondence>& correspondences,
                       const std::vector<char>& mask, const Rigid3d& rig_from_world) {
  double sum = 0;
  for (size_t i = 0; i < correspondences.size(); ++i) {
    if (!mask[i]) continue;
    const double e = AngularError(cams_from_rig[correspondences[i].camera], rig_from_world,
                                  correspondences[i]);
    sum += e * e;
  }
  return sum;
}

// The F statistic of one rig pose for the `own` and `others` masked sets against a pose for
// each (see camera_check.h). Least squares: the refinement's Cauchy scale far above the
// errors of these inlier sets.
double JointF(const std::vector<Rigid3d>& cams_from_rig,
              const std::vector<RigCorrespondence>& correspondences, const std::vector<char>& own,
              const Rigid3d& own_rig_from_world, const std::vector<char>& others,
              const Rigid3d& others_rig_from_world, double max_angular_error) {
  const double scale = 100 * max_angular_error;
  std::vector<char> joint(correspondences.size(), 0);
  size_t n = 0;
  for (size_t i = 0; i < joint.size(); ++i) {
    joint[i] = own[i] || others[i];
    n += joint[i];
  }
  const Rigid3d own_fit =
      RefineRigPose(cams_from_rig, correspondences, own, own_rig_from_world, scale);
  const Rigid3d others_fit =
      RefineRigPose(cams_from_rig, correspondences, others, others_rig_from_world, scale);
  // Started from both separate fits, the better joint fit: least squares from one start can
  // stop in the other's basin.
  double joint_cost = std::numeric_limits<double>::infinity();
  for (const Rigid3d& start : {own_fit, others_fit})
    joint_cost = std::min(joint_cost, SquaredErrorSum(cams_from_rig, correspondences, joint,
                                                      RefineRigPose(cams_from_rig, correspondences,
                                                                    joint, start, scale)));
  const double separate_cost = SquaredErrorSum(cams_from_rig, correspondences, own, own_fit) +
                               SquaredErrorSum(cams_from_rig, correspondences, others, others_fit);
  // Two error components per ray, 6 parameters per separate pose.
  const double dof = 2.0 * static_cast<double>(n) - 12;
  if (!(dof > 0)) return 0;
  const double variance = std::max(separate_cost / dof, 1e-18);
  return std::max(joint_cost - separate_cost, 0.0) / 6 / variance;
}

}  // namespace

std::vector<CameraCheck> CheckCameras(const std::vector<Rigid3d>& cams_from_rig,
                                      const std::vector<RigCorrespondence>& correspondences,
                                      const Rigid3d& rig_from_world, double max_angular_error,
                                      const CameraCheckOptions& options, RansacOptions ransac) {
  std::vector<std::vector<RigCorrespondence>> per_camera(cams_from_rig.size());
  for (RigCorrespondence c : correspondences) {
    const uint32_t slot = c.camera;
    c.camera = 0;
    per_camera[slot].push_back(c);
  }
  ransac.max_angular_error = max_angular_error;
  const std::vector<Rigid3d> identity(1);
  std::vector<char> rig_mask;
  CountInliers(cams_from_rig, correspondences, rig_from_world, max_angular_error, &rig_mask);
  std::vector<CameraCheck> checks(cams_from_rig.size());
  for (size_t slot = 0; slot < cams_from_rig.size(); ++slot) {
    CameraCheck& check = checks[slot];
    check.camera = static_cast<uint32_t>(slot);
    const std::vector<RigCorrespondence>& own = per_camera[slot];
    check.matches = own.size();
    const Rigid3d rig_implied = cams_from_rig[slot] * rig_from_world;  // cam_from_world
    check.rig_inliers = CountInliers(identity, own, rig_implied, max_angular_error, nullptr);
    if (own.size() < options.min_matches) continue;
    // The camera's own pose, its RANSAC started from the pose the rig implies: the adaptive
    // stop starts from that pose's inlier ratio instead of running until a sample finds one
    // as good (the check was 6-24 ms of a 14-30 ms onenorth-dense dusk frame, the own RANSACs
    // running to thousands of samples on outlier-heavy matches). A camera the rig's pose does
    // not explain searches as long as before. A cap on the samples was faster still and not
    // kept: it weakens the check where a camera's inlier ratio is low (docs/BENCHMARKS.md).
    const RansacResult alone = EstimateRigPoseRansac(identity, own, ransac, &rig_implied);
    if (!alone.success || alone.num_inliers < options.min_own_inliers) continue;
    const Rigid3d cam_from_world =
        RefineRigPose(identity, own, alone.inlier_mask, alone.rig_from_world, max_angular_error);
    check.own_inliers = CountInliers(identity, own, cam_from_world, max_angular_error, nullptr);
    if (check.own_inliers < options.min_own_inliers) continue;
    // The pose of the others: the accepted pose refined on the other cameras' inliers.
    std::vector<char> others_mask = rig_mask;
    size_t others = 0;
    for (size_t i = 0; i < correspondences.size(); ++i) {
      if (correspondences[i].camera == slot) others_mask[i] = 0;
      others += others_mask[i];
    }
    if (others < options.min_others_inliers) continue;
    const Rigid3d others_pose =
        RefineRigPose(cams_from_rig, correspondences, others_mask, rig_from_world, max_angular_error);
    const Rigid3d others_implied = cams_from_rig[slot] * others_pose;
    const double others_angle = options.others_angle_factor * max_angular_error;
    for (const RigCorrespondence& c : own)
      check.others_inliers += AngularError(Rigid3d(), cam_from_world, c) < max_angular_error &&
                              AngularError(Rigid3d(), others_implied, c) < others_angle;
    check.judged = true;
    check.position_offset_m =
        (cam_from_world.Inverse().translation - rig_implied.Inverse().translation).norm();
    check.rotation_offset_rad = cam_from_world.rotation.angularDistance(rig_implied.rotation);
    check.consistent = static_cast<double>(check.others_inliers) >=
                       options.min_explained * static_cast<double>(check.own_inliers);
    if (check.consistent) continue;
    // The count failed: is the disagreement more than the others' pose uncertainty allows?
    // The camera's own inliers, as a mask over all correspondences (own is in slot order).
    std::vector<char> own_mask(correspondences.size(), 0);
    for (size_t i = 0, k = 0; i < correspondences.size(); ++i) {
      if (correspondences[i].camera != slot) continue;
      own_mask[i] = AngularError(Rigid3d(), cam_from_world, own[k++]) < max_angular_error;
    }
    const Rigid3d own_rig_from_world = cams_from_rig[slot].Inverse() * cam_from_world;
    check.joint_f = JointF(cams_from_rig, correspondences, own_mask, own_rig_from_world,
                           others_mask, others_pose, max_angular_error);
    check.consistent = check.joint_f <= options.min_joint_f;
  }
  return checks;
}

}  // namespace rigloc
