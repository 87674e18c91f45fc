// Absolute pose of a multi-camera rig (a generalized camera) from 2D-3D correspondences.
//
// A correspondence i links a unit ray f_i in camera c_i to a world point X_i:
//   f_i ~ cam_from_rig[c_i] * rig_from_world * X_i.
// Minimal solver: generalized P3P (Kneip, Furgale, Siegwart, ICRA 2013) as implemented by OpenGV's
// absolute_pose::gp3p, inside RANSAC (Fischler & Bolles 1981) with an angular inlier test
//   angle(f_i, cam_from_rig[c_i] * rig_from_world * X_i) < max_angular_error,
// then non-linear refinement of the ray residual on the inliers (RefineRigPose: its own
// Levenberg-Marquardt with the Cauchy loss; a Ceres problem cost more in set-up than in solving).
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "core/geometry/rigid3.h"

namespace rigloc {

struct RigCorrespondence {
  uint32_t camera = 0;
  Eigen::Vector3d ray_in_cam = Eigen::Vector3d::UnitZ();  // unit length
  Eigen::Vector3d point_in_world = Eigen::Vector3d::Zero();
};

struct RansacOptions {
  double max_angular_error = 0.01;  // radians
  // A sample whose three rays come from one camera (always so with a single camera) is the
  // central P3P problem of that camera: solve it with the central solver (Kneip, Scaramuzza,
  // Siegwart, CVPR 2011; OpenGV's p3p_kneip, 0.8 us) instead of generalized P3P (OpenGV's gp3p,
  // 22 us, and ill-conditioned when the three rays share a centre). Same poses.
  bool central_for_one_camera_samples = true;
  int min_iterations = 10;
  int max_iterations = 5000;
  double confidence = 0.9999;
  uint64_t seed = 1;
  // When set, a candidate pose it refuses is never scored nor kept (a pose prior's bounds,
  // PoseWithinPrior): a frame whose first matches fit two poses (a planar patch seen nearly
  // affinely) cannot be accepted at the one the prior rules out.
  std::function<bool(const Rigid3d& rig_from_world)> pose_allowed;

  bool IsValid(std::string* error) const;
};

struct RansacResult {
  bool success = false;
  Rigid3d rig_from_world;
  std::vector<char> inlier_mask;
  size_t num_inliers = 0;
  int iterations = 0;
  int solver_calls = 0;
};

// Angle (radians) between the observed ray and the predicted one; pi for points behind the camera.
double AngularError(const Rigid3d& cam_from_rig, const Rigid3d& rig_from_world,
                    const RigCorrespondence& correspondence);

// Counts inliers of a pose, per camera too (`inliers_per_camera` sized to the rig if given), and
// fills the mask if given. With `needed` > 0 it may stop as soon as the count can no longer reach
// `needed`, returning a count below it (and partial per-camera counts and mask): for a caller
// that discards such poses anyway.
size_t CountInliersPerCamera(const std::vector<Rigid3d>& cams_from_rig,
                             const std::vector<RigCorrespondence>& correspondences,
                             const Rigid3d& rig_from_world, double max_angular_error,
                             std::vector<size_t>* inliers_per_camera,
                             std::vector<char>* inlier_mask, size_t needed = 0);

// Counts inliers of a pose (and fills the mask if given).
size_t CountInliers(const std::vector<Rigid3d>& cams_from_rig,
                    const std::vector<RigCorrespondence>& correspondences,
                    const Rigid3d& rig_from_world, double max_angular_error,
                    std::vector<char>* inlier_mask);

// Up to 4 candidate rig_from_world poses from 3 correspondences (generalized P3P).
std::vector<Rigid3d> SolveGeneralizedP3P(const std::vector<Rigid3d>& cams_from_rig,
                                         const RigCorrespondence* const sample[3]);

// Up to 4 candidate rig_from_world poses from 3 correspondences of one camera (central P3P).
std::vector<Rigid3d> SolveCentralP3P(const Rigid3d& cam_from_rig,
                                     const RigCorrespondence* const sample[3]);

// The minimal solver RANSAC uses for this rig: central P3P when the three correspondences come
// from one camera (if enabled), generalized P3P otherwise.
std::vector<Rigid3d> SolveMinimal(const std::vector<Rigid3d>& cams_from_rig,
                                  const RigCorrespondence* const sample[3], bool central);

// `initial`, when given, is scored first as if a sample had produced it: the adaptive stop then
// starts from its inlier ratio (a good guess ends the search after few samples; a bad one
// changes nothing), and it is returned if no sample beats it.
RansacResult EstimateRigPoseRansac(const std::vector<Rigid3d>& cams_from_rig,
                                   const std::vector<RigCorrespondence>& correspondences,
                                   const RansacOptions& options, const Rigid3d* initial = nullptr);

// Minimizes sum rho(|| normalize(cam_from_rig * rig_from_world * X) - f ||^2) over the inliers,
// rho = Cauchy with scale `loss_scale` (radians, ~ chord length).
Rigid3d RefineRigPose(const std::vector<Rigid3d>& cams_from_rig,
                      const std::vector<RigCorrespondence>& correspondences,
                      const std::vector<char>& inlier_mask, const Rigid3d& rig_from_world,
                      double loss_scale);

}  // namespace rigloc
