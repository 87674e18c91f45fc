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

// A node's rays taken `offset` seconds after the node's time (a long exposure, issue 22): the
// rays see rig_(t+e)_from_world = M(e)^-1 rig_t_from_world with M(e) = (Exp(e w), e v) the
// rig's motion over e under its twist [w; v] (rig frame). Parameters: the node's rotation
// (quaternion coefficients x, y, z, w), its translation and the offset e (1); the rays are a
// RobustRaysCost's, evaluated at the moved pose, their Jacobians chained through it.
class TimedRaysCost final : public ceres::CostFunction {
 public:
  TimedRaysCost(std::vector<RayResidual> rays, double loss_scale, const Eigen::Vector3d& angular_velocity,
                const Eigen::Vector3d& velocity)
      : inner_(std::move(rays), loss_scale), w_(angular_velocity), v_(velocity) {
    set_num_residuals(inner_.num_residuals());
    mutable_parameter_block_sizes()->assign({4, 3, 1});
  }
  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override;

 private:
  RobustRaysCost inner_;
  Eigen::Vector3d w_, v_;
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

inline bool TimedRaysCost::Evaluate(double const* const* parameters, double* residuals,
                                    double** jacobians) const {
  const double e = parameters[2][0];
  const Eigen::Map<const Eigen::Quaterniond> q(parameters[0]);  // coefficients x, y, z, w
  const Eigen::Map<const Eigen::Vector3d> t(parameters[1]);
  // p = Exp(-e w) as a quaternion; q' = p q, t' = R(p) (t - e v).
  const double speed = w_.norm();
  const double half = -0.5 * e * speed;
  const Eigen::Vector3d p_vec = speed > 0 ? Eigen::Vector3d(std::sin(half) * w_ / speed)
                                          : Eigen::Vector3d(-0.5 * e * w_);
  const Eigen::Quaterniond p(std::cos(half), p_vec.x(), p_vec.y(), p_vec.z());
  const Eigen::Quaterniond moved_q = p * q;
  const Eigen::Vector3d moved_t = p * (t - e * v_);
  const double* moved[2] = {moved_q.coeffs().data(), moved_t.data()};
  const int m = num_residuals();
  const bool want = jacobians != nullptr && (jacobians[0] || jacobians[1] || jacobians[2]);
  // The inner Jacobians, reused across evaluations (a window solve evaluates each node's rays
  // every iteration); per thread, as Ceres may evaluate blocks on several.
  thread_local std::vector<double> jq, jt;
  double* inner_jacobians[2] = {nullptr, nullptr};
  if (want) {
    jq.resize(static_cast<size_t>(m) * 4);
    jt.resize(static_cast<size_t>(m) * 3);
    inner_jacobians[0] = jq.data();
    inner_jacobians[1] = jt.data();
  }
  if (!inner_.Evaluate(moved, residuals, want ? inner_jacobians : nullptr)) return false;
  if (!want) return true;
  using RowMajor4 = Eigen::Matrix<double, Eigen::Dynamic, 4, Eigen::RowMajor>;
  using RowMajor3 = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;
  const Eigen::Map<const RowMajor4> d_moved_q(jq.data(), m, 4);
  const Eigen::Map<const RowMajor3> d_moved_t(jt.data(), m, 3);
  // d(p q)/dq in coefficients (x, y, z, w): [p_w I + [p_v]x, p_v; -p_v^T, p_w].
  Eigen::Matrix4d left = Eigen::Matrix4d::Zero();
  left.topLeftCorner<3, 3>() = p.w() * Eigen::Matrix3d::Identity() + CrossMatrix(p.vec());
  left.topRightCorner<3, 1>() = p.vec();
  left.bottomLeftCorner<1, 3>() = -p.vec().transpose();
  left(3, 3) = p.w();
  const Eigen::Matrix3d rotation = p.toRotationMatrix();
  if (jacobians[0]) Eigen::Map<RowMajor4>(jacobians[0], m, 4) = d_moved_q * left;
  if (jacobians[1]) Eigen::Map<RowMajor3>(jacobians[1], m, 3) = d_moved_t * rotation;
  if (jacobians[2]) {
    // dp/de: w' = (|w| / 2) sin(-e |w| / 2), v' = -(1/2) cos(-e |w| / 2) w; then d(p q)/dp.
    const double dp_w = 0.5 * speed * std::sin(half);
    const Eigen::Vector3d dp_v = -0.5 * std::cos(half) * w_;
    Eigen::Vector4d dq;  // (x, y, z, w) of dp q
    dq.head<3>() = q.w() * dp_v + dp_w * q.vec() + dp_v.cross(q.vec());
    dq[3] = dp_w * q.w() - dp_v.dot(q.vec());
    // dt'/de = -w x t' - R(p) v.
    const Eigen::Vector3d dt = -w_.cross(moved_t) - rotation * v_;
    Eigen::Map<Eigen::VectorXd>(jacobians[2], m) = d_moved_q * dq + d_moved_t * dt;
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
