// The ray residual of a rig pose, r = u - f with u = z / |z| the unit ray to a map point X and f
// the observed unit ray, with its hand-derived Jacobians for the parametrizations of the
// refiners (tests/generalized_pose_test.cc checks them against finite differences at random
// poses):
//   - the rig pose: z = Rc (R X + t) + tc, perturbed as (Exp(w) R, t + dt): J = dr/d[w; dt]
//     (RefineRigPose, EstimatePoseUncertainty);
//   - also the camera's pose: z = A (Rc (R X + t) + tc) + b, the camera perturbed as
//     (Exp(a) A, Exp(a) b + db): J = dr/d[w; dt; a; db] (RefineRigPoseWithCalibrationUncertainty).
// The Ceres forms of the same residual (RayCost, RobustRaysCost in core/fusion/ray_residual.h, on a
// quaternion's coefficients) are checked against autodiff there.
#pragma once

#include <Eigen/Core>

#include "core/geometry/rigid3.h"

namespace rigloc {

// False (r and J untouched) when z = 0.
inline bool RigPoseRayResidual(const Eigen::Matrix3d& Rc, const Eigen::Vector3d& tc,
                               const Eigen::Matrix3d& R, const Eigen::Vector3d& t,
                               const Eigen::Vector3d& X, const Eigen::Vector3d& f,
                               Eigen::Vector3d* r, Eigen::Matrix<double, 3, 6>* J) {
  const Eigen::Vector3d rotated = R * X;
  const Eigen::Vector3d z = Rc * (rotated + t) + tc;
  const double norm = z.norm();
  if (!(norm > 0)) return false;
  const Eigen::Vector3d u = z / norm;
  *r = u - f;
  if (J) {
    // du/dz = (I - u u^T) / |z|; dz/dw = -Rc [R X]x; dz/dt = Rc.
    const Eigen::Matrix3d d_rig = (Eigen::Matrix3d::Identity() - u * u.transpose()) * Rc / norm;
    J->leftCols<3>() = -d_rig * CrossMatrix(rotated);
    J->rightCols<3>() = d_rig;
  }
  return true;
}

inline bool CalibratedRayResidual(const Eigen::Matrix3d& Rc, const Eigen::Vector3d& tc,
                                  const Eigen::Matrix3d& A, const Eigen::Vector3d& b,
                                  const Eigen::Matrix3d& R, const Eigen::Vector3d& t,
                                  const Eigen::Vector3d& X, const Eigen::Vector3d& f,
                                  Eigen::Vector3d* r, Eigen::Matrix<double, 3, 12>* J) {
  const Eigen::Vector3d z = A * (Rc * (R * X + t) + tc) + b;
  const double norm = z.norm();
  if (!(norm > 0)) return false;
  const Eigen::Vector3d u = z / norm;
  *r = u - f;
  if (J) {
    // z' = Exp(a) z + db under the camera's perturbation: dz/da = -[z]x, dz/ddb = I.
    const Eigen::Matrix3d du = (Eigen::Matrix3d::Identity() - u * u.transpose()) / norm;
    const Eigen::Matrix3d dz_rig = A * Rc;
    J->block<3, 3>(0, 0) = -du * dz_rig * CrossMatrix(R * X);
    J->block<3, 3>(0, 3) = du * dz_rig;
    J->block<3, 3>(0, 6) = -du * CrossMatrix(z);
    J->block<3, 3>(0, 9) = du;
  }
  return true;
}

}  // namespace rigloc
