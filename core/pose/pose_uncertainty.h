// How far to trust a rig pose (beyond the paper; issue 22): the covariance of world_from_rig
// from the final refinement's normal equations on the inliers, scaled by the measured
// residuals, and the accuracies a person reads (68 %: horizontal and vertical position,
// heading), as ARCore Geospatial returns with every pose.
//
// The covariance is of a right perturbation of world_from_rig in the rig frame:
//   world_from_rig_true = world_from_rig * (Exp(dtheta), dp),  [dtheta (rad); dp (m)],
// row-major 6x6 in that order. Horizontal and vertical are the world frame's x-y plane and
// z axis, heading the rotation about the world's z axis (the map's frame: ENU with a
// geodetic origin).
#pragma once

#include <Eigen/Core>
#include <vector>

#include "core/geometry/rigid3.h"
#include "core/pose/generalized_absolute_pose.h"

namespace rigloc {

struct PoseUncertainty {
  bool valid = false;  // false: too few inliers, or a singular problem
  Eigen::Matrix<double, 6, 6> covariance = Eigen::Matrix<double, 6, 6>::Zero();
  double horizontal_m = 0;  // radius holding 68 % of the horizontal position error
  double vertical_m = 0;    // 68 % bound of the vertical error
  double heading_rad = 0;   // 68 % bound of the heading error
  double sigma_ray = 0;     // the residual scale used (radians per ray component)
};

using Matrix6d = Eigen::Matrix<double, 6, 6>;

// The derived accuracies of a covariance (a right perturbation of world_from_rig in the rig
// frame, as above): valid when it is finite, symmetric and positive definite.
PoseUncertainty UncertaintyFromCovariance(const Matrix6d& covariance, const Rigid3d& world_from_rig);

// The Jacobian of [dtheta; dp] (the right perturbation of world_from_rig) with respect to the
// tangent [w; dt] of rig_from_world' = (Exp(w) R, t + dt) (Ceres' EigenQuaternionManifold and an
// additive translation): [[-I, 0], [-[t]x, -I]].
Matrix6d RightPerturbationFromRigFromWorldTangent(const Rigid3d& rig_from_world);

// The right perturbation of world_from_end = world_from_start * start_from_end from that of
// world_from_start (first order): [dtheta; dp]_end = A [dtheta; dp]_start with
// A = [[R^T, 0], [-R^T [t]x, R^T]], (R, t) = start_from_end.
Matrix6d RightPerturbationTransport(const Rigid3d& start_from_end);

// From the masked correspondences (the inliers) at `rig_from_world` (the refined pose): the
// classical covariance (H^-1 scaled by the residuals' variance) widened where the
// cluster-robust one, with the inliers clustered by ClusterByImageRegion, is larger
// (docs/ARCHITECTURE.md, "Pose uncertainty"; measured in docs/BENCHMARKS.md).
// kClassical: that classical covariance alone (errors independent across inliers).
enum class CovarianceModel { kClusterWidened, kClassical };
PoseUncertainty EstimatePoseUncertainty(const std::vector<Rigid3d>& cams_from_rig,
                                        const std::vector<RigCorrespondence>& correspondences,
                                        const std::vector<char>& inlier_mask,
                                        const Rigid3d& rig_from_world,
                                        CovarianceModel model = CovarianceModel::kClusterWidened,
                                        double inlier_threshold = 0);

// The per-component standard deviation (radians) of the ray residuals of the masked
// correspondences at `rig_from_world`, kept within `threshold`: TruncatedResidualVariance of
// their mean squared norm. 0 with fewer than 4.
double ResidualSigma(const std::vector<Rigid3d>& cams_from_rig,
                     const std::vector<RigCorrespondence>& correspondences,
                     const std::vector<char>& inlier_mask, const Rigid3d& rig_from_world, double threshold);

// The per-component variance of 2-D Gaussian residuals from the mean squared norm of those
// kept within `threshold` (a truncated sample: the inliers of an angular threshold), solving
// E[|r|^2 | |r| < a] = 2 s^2 (1 - q e^-q / (1 - e^-q)), q = a^2 / (2 s^2), for s^2. Without a
// threshold (0), or when the kept residuals fill the disc nearly evenly (no Gaussian seen),
// capped at 4x the untruncated estimate mean_squared_norm / 2.
double TruncatedResidualVariance(double mean_squared_norm, double threshold);

// The variance of the Cauchy M-estimate (loss scale `scale`, as RefineRigPose) over that of
// least squares on the same 2-D residuals (their squared norms): above 1 where the loss
// down-weights residuals the noise explains, below 1 where it down-weights a heavy tail that
// would have inflated the least-squares estimate. 1 without residuals.
double CauchyVarianceFactor(const std::vector<double>& squared_norms, double scale);

// The inliers (mask set) of each camera in kClusterCellsPerAxis^2 cells of equal count: columns
// by the ray's horizontal angle, then rows by its vertical angle within each column. Cluster
// ids 0..G-1, -1 for the masked-out correspondences.
constexpr int kClusterCellsPerAxis = 4;
std::vector<int> ClusterByImageRegion(const std::vector<RigCorrespondence>& correspondences,
                                      const std::vector<char>& inlier_mask);

// The error of an estimate against the truth in the covariance's terms: [dtheta; dp] with
// truth = estimate * (Exp(dtheta), dp); and its normalized squared error (chi-square, 6 dof,
// for a calibrated covariance).
Eigen::Matrix<double, 6, 1> PoseErrorInRig(const Rigid3d& world_from_rig_estimate,
                                           const Rigid3d& world_from_rig_truth);
// The heading error as the accuracy states it: the world-z component of the rotation error
// (radians, signed); for an upright rig the change of its yaw.
double HeadingError(const Rigid3d& world_from_rig_estimate, const Rigid3d& world_from_rig_truth);
double NormalizedSquaredError(const PoseUncertainty& uncertainty,
                              const Eigen::Matrix<double, 6, 1>& error);

// The radius holding `probability` of a 2-D zero-mean Gaussian with this covariance.
double Radius2D(const Eigen::Matrix2d& covariance, double probability);

}  // namespace rigloc
