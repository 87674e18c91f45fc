#include "core/pose/pose_uncertainty.h"

#include <Eigen/Eigenvalues>
#include <array>
#include <cmath>

#include "core/pose/ray_jacobian.h"

namespace rigloc {
namespace {
// Two-sided 68 % of a 1-D Gaussian, in sigmas.
constexpr double k68 = 0.994458;
}  // namespace

double Radius2D(const Eigen::Matrix2d& covariance, double probability) {
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> solver(covariance);
  const double l1 = std::max(solver.eigenvalues()(0), 0.0), l2 = std::max(solver.eigenvalues()(1), 0.0);
  if (!(l1 + l2 > 0)) return 0;
  // P(|e| < r) = 1/(2 pi) Int (1 - exp(-r^2 / (2 g(phi)))) dphi, g = l1 cos^2 + l2 sin^2
  // (whitened polar coordinates), solved for r by bisection; the cos^2 of the 128 angles once.
  constexpr int kSteps = 128;
  static const std::array<double, kSteps> cos2 = [] {
    std::array<double, kSteps> table{};
    for (int k = 0; k < kSteps; ++k) table[k] = std::pow(std::cos((k + 0.5) * 2 * M_PI / kSteps), 2);
    return table;
  }();
  std::array<double, kSteps> g{};
  for (int k = 0; k < kSteps; ++k) g[k] = l1 * cos2[k] + l2 * (1 - cos2[k]);
  auto probability_within = [&](double r) {
    double sum = 0;
    for (int k = 0; k < kSteps; ++k) sum += g[k] > 0 ? 1 - std::exp(-r * r / (2 * g[k])) : 1;
    return sum / kSteps;
  };
  // Between the radii of the smaller and the larger axis' circular Gaussian.
  const double r68 = std::sqrt(-2 * std::log(1 - probability));
  double low = r68 * std::sqrt(std::min(l1, l2)), high = r68 * std::sqrt(std::max(l1, l2));
  for (int i = 0; i < 40 && high - low > 1e-9 * high; ++i) {
    const double mid = 0.5 * (low + high);
    (probability_within(mid) < probability ? low : high) = mid;
  }
  return 0.5 * (low + high);
}

PoseUncertainty EstimatePoseUncertainty(const std::vector<Rigid3d>& cams_from_rig,
                                        const std::vector<RigCorrespondence>& correspondences,
                                        const std::vector<char>& inlier_mask,
                                        const Rigid3d& rig_from_world) {
  PoseUncertainty out;
  using Matrix6 = Eigen::Matrix<double, 6, 6>;
  // The refinement's parameters: rig_from_world' = (Exp(w) R, t + dt); J of the ray residual
  // u - f as in RefineRigPose.
  const Eigen::Matrix3d R = rig_from_world.RotationMatrix();
  const Eigen::Vector3d& t = rig_from_world.translation;
  Matrix6 H = Matrix6::Zero();
  double squared = 0;
  size_t n = 0;
  for (size_t i = 0; i < correspondences.size(); ++i) {
    if (!inlier_mask[i]) continue;
    const RigCorrespondence& c = correspondences[i];
    Eigen::Vector3d r;
    Eigen::Matrix<double, 3, 6> J;
    if (!RigPoseRayResidual(cams_from_rig[c.camera].RotationMatrix(), cams_from_rig[c.camera].translation,
                            R, t, c.point_in_world, c.ray_in_cam, &r, &J))
      continue;
    H += J.transpose() * J;
    squared += r.squaredNorm();
    ++n;
  }
  if (n < 4) return out;
  // Two error components per ray (the residual lies in the tangent plane), 6 parameters.
  const double variance = std::max(squared / (2.0 * n - 6), 1e-16);
  const Eigen::LDLT<Matrix6> ldlt(H);
  if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().minCoeff() > 1e-12 * ldlt.vectorD().maxCoeff()))
    return out;
  // (White's heteroscedasticity-robust sandwich H^-1 (sum J^T r r^T J) H^-1 instead was tried
  // on 2026-12-17: no better on the synthetic world, twice the NEES on the Strecha scenes.)
  const Matrix6 covariance_wt = variance * ldlt.solve(Matrix6::Identity());
  const Matrix6 N = RightPerturbationFromRigFromWorldTangent(rig_from_world);
  const Matrix6 unsymmetric = N * covariance_wt * N.transpose();
  const Matrix6 covariance = 0.5 * (unsymmetric + unsymmetric.transpose());  // no aliasing
  out = UncertaintyFromCovariance(covariance, rig_from_world.Inverse());
  out.sigma_ray = std::sqrt(variance);
  return out;
}

Matrix6d RightPerturbationFromRigFromWorldTangent(const Rigid3d& rig_from_world) {
  // [w; dt] = M [dtheta; dp] with M = [[-I, 0], [[t]x, -I]], so [dtheta; dp] = N [w; dt],
  // N = M^-1 = [[-I, 0], [-[t]x, -I]].
  Matrix6d N = Matrix6d::Zero();
  N.topLeftCorner<3, 3>() = -Eigen::Matrix3d::Identity();
  N.bottomLeftCorner<3, 3>() = -CrossMatrix(rig_from_world.translation);
  N.bottomRightCorner<3, 3>() = -Eigen::Matrix3d::Identity();
  return N;
}

Matrix6d RightPerturbationTransport(const Rigid3d& start_from_end) {
  // world_from_start (Exp(a), b) start_from_end = world_from_start start_from_end
  // (R^T Exp(a) R, R^T (Exp(a) t + b - t)) ~ (Exp(R^T a), R^T (b - [t]x a)).
  const Eigen::Matrix3d Rt = start_from_end.RotationMatrix().transpose();
  Matrix6d A = Matrix6d::Zero();
  A.topLeftCorner<3, 3>() = Rt;
  A.bottomLeftCorner<3, 3>() = -Rt * CrossMatrix(start_from_end.translation);
  A.bottomRightCorner<3, 3>() = Rt;
  return A;
}

PoseUncertainty UncertaintyFromCovariance(const Matrix6d& covariance, const Rigid3d& world_from_rig) {
  PoseUncertainty out;
  if (!covariance.allFinite()) return out;
  if (!((covariance - covariance.transpose()).cwiseAbs().maxCoeff() <=
        1e-9 * covariance.cwiseAbs().maxCoeff()))
    return out;
  const Eigen::LLT<Matrix6d> cholesky(covariance);  // positive definite
  if (cholesky.info() != Eigen::Success || !(cholesky.matrixL().toDenseMatrix().diagonal().minCoeff() > 0))
    return out;
  out.covariance = covariance;
  // World frame: position error Q dp, rotation error Q dtheta (Q = world_from_rig's rotation).
  const Eigen::Matrix3d Q = world_from_rig.RotationMatrix();
  const Eigen::Matrix3d position = Q * covariance.bottomRightCorner<3, 3>() * Q.transpose();
  const Eigen::Matrix3d rotation = Q * covariance.topLeftCorner<3, 3>() * Q.transpose();
  out.horizontal_m = Radius2D(position.topLeftCorner<2, 2>(), 0.68);
  out.vertical_m = k68 * std::sqrt(std::max(position(2, 2), 0.0));
  out.heading_rad = k68 * std::sqrt(std::max(rotation(2, 2), 0.0));
  out.valid = true;
  return out;
}

Eigen::Matrix<double, 6, 1> PoseErrorInRig(const Rigid3d& world_from_rig_estimate,
                                           const Rigid3d& world_from_rig_truth) {
  // truth = estimate * (Exp(dtheta), dp): dtheta = Log(Q_est^T Q_true), dp = Q_est^T (c_true - c_est).
  const Eigen::Quaterniond relative = world_from_rig_estimate.rotation.conjugate() * world_from_rig_truth.rotation;
  const Eigen::AngleAxisd axis_angle(relative.normalized());
  Eigen::Matrix<double, 6, 1> error;
  error.head<3>() = axis_angle.angle() * axis_angle.axis();
  error.tail<3>() = world_from_rig_estimate.rotation.conjugate() *
                    (world_from_rig_truth.translation - world_from_rig_estimate.translation);
  return error;
}

double HeadingError(const Rigid3d& world_from_rig_estimate, const Rigid3d& world_from_rig_truth) {
  const Eigen::Vector3d in_rig = PoseErrorInRig(world_from_rig_estimate, world_from_rig_truth).head<3>();
  return (world_from_rig_estimate.rotation * in_rig).z();
}

double NormalizedSquaredError(const PoseUncertainty& uncertainty,
                              const Eigen::Matrix<double, 6, 1>& error) {
  if (!uncertainty.valid) return 0;
  return error.dot(uncertainty.covariance.ldlt().solve(error));
}

}  // namespace rigloc
