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

  static ceres::CostFunction* Create(const Rigid3d& cam_from_rig, const Eigen::Vector3d& ray_in_cam,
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

}  // namespace rigloc
