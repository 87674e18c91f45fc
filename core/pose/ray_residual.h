// The ray (bearing) residual of a world point seen by one camera of a rig, as a Ceres cost:
//   r = normalize(cam_from_rig * (rig_from_world * X)) - f          (3 components)
// with f the observed unit ray in the camera. For small errors |r| is the angular error in
// radians, so it works for every camera model, including fisheye rays beyond 90 degrees, where a
// pixel reprojection error is not defined. An optional 1/sigma (radians) whitens it.
// Parameters: rig_from_world's rotation as Eigen quaternion coefficients (x, y, z, w), then its
// translation.
#pragma once

#include <ceres/ceres.h>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "core/geometry/rigid3.h"

namespace rigloc {

struct RayResidual {
  RayResidual(const Rigid3d& cam_from_rig, const Eigen::Vector3d& ray_in_cam,
              const Eigen::Vector3d& point_in_world, double inverse_sigma)
      : cam_rotation(cam_from_rig.RotationMatrix()),
        cam_translation(cam_from_rig.translation),
        ray(ray_in_cam),
        point(point_in_world),
        weight(inverse_sigma) {}

  template <typename T>
  bool operator()(const T* q_coeffs, const T* translation, T* residual) const {
    const Eigen::Map<const Eigen::Quaternion<T>> rotation(q_coeffs);
    const Eigen::Map<const Eigen::Matrix<T, 3, 1>> t(translation);
    const Eigen::Matrix<T, 3, 1> in_rig = rotation * point.cast<T>() + t;
    const Eigen::Matrix<T, 3, 1> in_cam =
        cam_rotation.cast<T>() * in_rig + cam_translation.cast<T>();
    const T norm = in_cam.norm();
    for (int k = 0; k < 3; ++k) residual[k] = T(weight) * (in_cam[k] / norm - T(ray[k]));
    return true;
  }

  // The cost with analytic Jacobians (RayCost below); `CreateAutoDiff` differentiates
  // operator() instead (the reference the tests compare RayCost with).
  static ceres::CostFunction* Create(const Rigid3d& cam_from_rig, const Eigen::Vector3d& ray_in_cam,
                                     const Eigen::Vector3d& point_in_world,
                                     double inverse_sigma = 1.0);
  static ceres::CostFunction* CreateAutoDiff(const Rigid3d& cam_from_rig,
                                             const Eigen::Vector3d& ray_in_cam,
                                             const Eigen::Vector3d& point_in_world,
                                             double inverse_sigma = 1.0) {
    return new ceres::AutoDiffCostFunction<RayResidual, 3, 4, 3>(
        new RayResidual(cam_from_rig, ray_in_cam, point_in_world, inverse_sigma));
  }

  Eigen::Matrix3d cam_rotation;
  Eigen::Vector3d cam_translation;
  Eigen::Vector3d ray;
  Eigen::Vector3d point;
  double weight;
};

// RayResidual with hand-derived Jacobians: the same function of the same parameters (Eigen's
// quaternion-vector product, v + 2w (q x v) + 2 q x (q x v), differentiated in the 4 ambient
// coefficients, as autodiff does), several times cheaper per evaluation than autodiff.
class RayCost final : public ceres::SizedCostFunction<3, 4, 3> {
 public:
  explicit RayCost(const RayResidual& residual) : r_(residual) {}

  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    const Eigen::Map<const Eigen::Vector3d> v(parameters[0]);  // x, y, z
    const double w = parameters[0][3];
    const Eigen::Map<const Eigen::Vector3d> t(parameters[1]);
    const Eigen::Vector3d& X = r_.point;
    const Eigen::Vector3d a = v.cross(X);
    const Eigen::Vector3d rotated = X + 2 * w * a + 2 * v.cross(a);
    const Eigen::Vector3d in_cam = r_.cam_rotation * (rotated + t) + r_.cam_translation;
    const double norm = in_cam.norm();
    if (!(norm > 0)) return false;
    const Eigen::Vector3d u = in_cam / norm;
    Eigen::Map<Eigen::Vector3d> residual(residuals);
    residual = r_.weight * (u - r_.ray);
    if (jacobians == nullptr) return true;
    // d r / d in_cam = weight (I - u u^T) / |in_cam|; then through the camera's rotation.
    const Eigen::Matrix3d d_rig =
        (r_.weight / norm) * (Eigen::Matrix3d::Identity() - u * u.transpose()) * r_.cam_rotation;
    if (jacobians[1] != nullptr) {
      Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> d_t(jacobians[1]);
      d_t = d_rig;
    }
    if (jacobians[0] != nullptr) {
      Eigen::Matrix<double, 3, 4> d_q;
      // d rotated / d v = -2w [X]x - 2 [a]x - 2 [v]x [X]x ;  d rotated / d w = 2 a.
      d_q.leftCols<3>() = -2 * w * CrossMatrix(X) - 2 * CrossMatrix(a) - 2 * CrossMatrix(v) * CrossMatrix(X);
      d_q.col(3) = 2 * a;
      Eigen::Map<Eigen::Matrix<double, 3, 4, Eigen::RowMajor>> d_coeffs(jacobians[0]);
      d_coeffs = d_rig * d_q;
    }
    return true;
  }

 private:
  RayResidual r_;
};

inline ceres::CostFunction* RayResidual::Create(const Rigid3d& cam_from_rig,
                                                const Eigen::Vector3d& ray_in_cam,
                                                const Eigen::Vector3d& point_in_world,
                                                double inverse_sigma) {
  return new RayCost(RayResidual(cam_from_rig, ray_in_cam, point_in_world, inverse_sigma));
}

}  // namespace rigloc
