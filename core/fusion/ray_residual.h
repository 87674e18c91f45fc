// The ray (bearing) residual of a world point seen by one camera of a rig, as a Ceres cost:
//   r = normalize(cam_from_rig * (rig_from_world * X)) - f          (3 components)
// with f the observed unit ray in the camera. For small errors |r| is the angular error in
// radians, so it works for every camera model, including fisheye rays beyond 90 degrees, where a
// pixel reprojection error is not defined. An optional 1/sigma (radians) whitens it.
// Parameters: rig_from_world's rotation as Eigen quaternion coefficients (x, y, z, w), then its
// translation.
#pragma once

#include <ceres/ceres.h>

#include <cmath>
#include <vector>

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
// The residual and, if asked for, its Jacobians (3 x 4 in the quaternion's coefficients and 3 x 3
// in the translation, row-major) of one ray at `parameters`; false behind the camera centre.
inline bool EvaluateRay(const RayResidual& r, double const* const* parameters, double* residual,
                        double* d_coeffs, double* d_translation);

class RayCost final : public ceres::SizedCostFunction<3, 4, 3> {
 public:
  explicit RayCost(const RayResidual& residual) : r_(residual) {}

  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    return EvaluateRay(r_, parameters, residuals, jacobians ? jacobians[0] : nullptr,
                       jacobians ? jacobians[1] : nullptr);
  }

 private:
  RayResidual r_;
};

// All rays of one pose in one residual block, each under the Cauchy loss rho(s) = b^2 log(1 +
// s / b^2) of its own squared residual s (b = loss_scale), written into the residual itself:
// r' = sqrt(rho(s) / s) r, with its exact Jacobian. Sum |r'|^2 = sum rho(s), so the cost and
// its gradient are those of one RayCost block per ray under ceres::CauchyLoss; only the Gauss-
// Newton approximation of the Hessian differs. A sliding window of a few hundred rays per node
// spent about half its solve in Ceres' per-block bookkeeping.
class RobustRaysCost final : public ceres::CostFunction {
 public:
  RobustRaysCost(std::vector<RayResidual> rays, double loss_scale);
  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override;

 private:
  std::vector<RayResidual> rays_;
  double b2_;
};

inline bool EvaluateRay(const RayResidual& r, double const* const* parameters, double* residual_out,
                        double* d_coeffs_out, double* d_translation_out) {
  const Eigen::Map<const Eigen::Vector3d> v(parameters[0]);  // x, y, z
  const double w = parameters[0][3];
  const Eigen::Map<const Eigen::Vector3d> t(parameters[1]);
  const Eigen::Vector3d& X = r.point;
  const Eigen::Vector3d a = v.cross(X);
  const Eigen::Vector3d rotated = X + 2 * w * a + 2 * v.cross(a);
  const Eigen::Vector3d in_cam = r.cam_rotation * (rotated + t) + r.cam_translation;
  const double norm = in_cam.norm();
  if (!(norm > 0)) return false;
  const Eigen::Vector3d u = in_cam / norm;
  Eigen::Map<Eigen::Vector3d> residual(residual_out);
  residual = r.weight * (u - r.ray);
  if (d_coeffs_out == nullptr && d_translation_out == nullptr) return true;
  // d r / d in_cam = weight (I - u u^T) / |in_cam|; then through the camera's rotation.
  const Eigen::Matrix3d d_rig =
      (r.weight / norm) * (Eigen::Matrix3d::Identity() - u * u.transpose()) * r.cam_rotation;
  if (d_translation_out != nullptr) {
    Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> d_t(d_translation_out);
    d_t = d_rig;
  }
  if (d_coeffs_out != nullptr) {
    Eigen::Matrix<double, 3, 4> d_q;
    // d rotated / d v = -2w [X]x - 2 [a]x - 2 [v]x [X]x ;  d rotated / d w = 2 a.
    d_q.leftCols<3>() = -2 * w * CrossMatrix(X) - 2 * CrossMatrix(a) - 2 * CrossMatrix(v) * CrossMatrix(X);
    d_q.col(3) = 2 * a;
    Eigen::Map<Eigen::Matrix<double, 3, 4, Eigen::RowMajor>> d_coeffs(d_coeffs_out);
    d_coeffs = d_rig * d_q;
  }
  return true;
}

inline RobustRaysCost::RobustRaysCost(std::vector<RayResidual> rays, double loss_scale)
    : rays_(std::move(rays)), b2_(loss_scale * loss_scale) {
  set_num_residuals(static_cast<int>(3 * rays_.size()));
  mutable_parameter_block_sizes()->assign({4, 3});
}

inline bool RobustRaysCost::Evaluate(double const* const* parameters, double* residuals,
                                     double** jacobians) const {
  const bool want_q = jacobians && jacobians[0], want_t = jacobians && jacobians[1];
  for (size_t i = 0; i < rays_.size(); ++i) {
    double r[3], jq[12], jt[9];
    if (!EvaluateRay(rays_[i], parameters, r, want_q ? jq : nullptr, want_t ? jt : nullptr))
      return false;
    // h(s) = rho(s) / s and its derivative; a series near 0 (x = s / b^2), where both forms
    // cancel: h = 1 - x / 2 + x^2 / 3, h' = (-1/2 + 2 x / 3) / b^2.
    const double s = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
    const double x = s / b2_;
    double h, dh;
    if (x < 1e-4) {
      h = 1 - x / 2 + x * x / 3;
      dh = (-0.5 + 2 * x / 3) / b2_;
    } else {
      const double rho = b2_ * std::log1p(x);
      h = rho / s;
      dh = (s / (1 + x) - rho) / (s * s);
    }
    const double g = std::sqrt(h);
    const double dg = dh / (2 * g);  // d g / d s
    for (int k = 0; k < 3; ++k) residuals[3 * i + k] = g * r[k];
    // d(g r) = g dr + r (dg/ds) 2 r^T dr
    auto correct = [&](const double* j, int cols, double* out) {
      for (int c = 0; c < cols; ++c) {
        const double rt_j = r[0] * j[c] + r[1] * j[cols + c] + r[2] * j[2 * cols + c];
        for (int k = 0; k < 3; ++k) out[k * cols + c] = g * j[k * cols + c] + 2 * dg * r[k] * rt_j;
      }
    };
    if (want_q) correct(jq, 4, jacobians[0] + 12 * i);
    if (want_t) correct(jt, 3, jacobians[1] + 9 * i);
  }
  return true;
}

inline ceres::CostFunction* RayResidual::Create(const Rigid3d& cam_from_rig,
                                                const Eigen::Vector3d& ray_in_cam,
                                                const Eigen::Vector3d& point_in_world,
                                                double inverse_sigma) {
  return new RayCost(RayResidual(cam_from_rig, ray_in_cam, point_in_world, inverse_sigma));
}

}  // namespace rigloc
