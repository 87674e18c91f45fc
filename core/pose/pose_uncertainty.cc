#include "core/pose/pose_uncertainty.h"

#include <Eigen/Eigenvalues>
#include <array>
#include <algorithm>
#include <cmath>
#include <map>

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

std::vector<int> ClusterByImageRegion(const std::vector<RigCorrespondence>& correspondences,
                                      const std::vector<char>& inlier_mask) {
  std::vector<int> cluster(correspondences.size(), -1);
  std::map<uint32_t, std::vector<size_t>> by_camera;
  for (size_t i = 0; i < correspondences.size(); ++i)
    if (inlier_mask[i]) by_camera[correspondences[i].camera].push_back(i);
  // The ray's angles about the camera's y and x axes (fisheye rays beyond 90 deg included).
  auto across = [&](size_t i) {
    const Eigen::Vector3d& f = correspondences[i].ray_in_cam;
    return std::atan2(f.x(), f.z());
  };
  auto down = [&](size_t i) {
    const Eigen::Vector3d& f = correspondences[i].ray_in_cam;
    return std::atan2(f.y(), f.z());
  };
  constexpr size_t kCells = kClusterCellsPerAxis;
  int next = 0;
  for (auto& [camera, own] : by_camera) {
    std::sort(own.begin(), own.end(), [&](size_t a, size_t b) { return across(a) < across(b); });
    for (size_t column = 0; column < kCells; ++column) {
      const size_t begin = own.size() * column / kCells, end = own.size() * (column + 1) / kCells;
      std::sort(own.begin() + begin, own.begin() + end, [&](size_t a, size_t b) { return down(a) < down(b); });
      for (size_t row = 0; row < kCells; ++row) {
        const size_t first = begin + (end - begin) * row / kCells, last = begin + (end - begin) * (row + 1) / kCells;
        if (last <= first) continue;
        for (size_t k = first; k < last; ++k) cluster[own[k]] = next;
        ++next;
      }
    }
  }
  return cluster;
}

double CauchyVarianceFactor(const std::vector<double>& squared_norms, double scale) {
  // Huber's sandwich for psi(r) = w(s) r, w = 1 / (1 + s / a^2), s = |r|^2, 2-D residuals:
  // per component E[psi^2] = E[w^2 s] / 2 and E[dpsi/dr] = E[w + s dw/ds] = E[w^2]; against
  // least squares' E[s] / 2.
  const double a2 = scale * scale;
  double w2s = 0, s = 0, w2 = 0;
  for (const double value : squared_norms) {
    const double w = 1 / (1 + value / a2);
    w2s += w * w * value;
    s += value;
    w2 += w * w;
  }
  if (!(s > 0) || !(w2 > 0) || !(a2 > 0)) return 1;
  const double mean_w2 = w2 / static_cast<double>(squared_norms.size());
  return (w2s / s) / (mean_w2 * mean_w2);
}

double TruncatedResidualVariance(double mean_squared_norm, double threshold) {
  const double plain = mean_squared_norm / 2;
  if (!(threshold > 0) || !(mean_squared_norm > 0)) return plain;
  const double a2 = threshold * threshold;
  // The kept mean squared norm for variance s2; increasing in s2, a2 / 2 in the limit.
  auto kept = [&](double s2) {
    const double q = a2 / (2 * s2);
    const double e = std::exp(-q);
    return 2 * s2 * (1 - (q > 1e-8 ? q * e / (1 - e) : 1 - q / 2));
  };
  const double cap = 4 * plain;
  if (kept(cap) <= mean_squared_norm) return cap;
  double low = plain, high = cap;  // kept(s2) <= 2 s2, so s2 >= plain
  for (int i = 0; i < 60 && high - low > 1e-12 * high; ++i) {
    const double mid = 0.5 * (low + high);
    (kept(mid) < mean_squared_norm ? low : high) = mid;
  }
  return 0.5 * (low + high);
}

double ResidualSigma(const std::vector<Rigid3d>& cams_from_rig,
                     const std::vector<RigCorrespondence>& correspondences,
                     const std::vector<char>& inlier_mask, const Rigid3d& rig_from_world, double threshold) {
  const Eigen::Matrix3d R = rig_from_world.RotationMatrix();
  double squared = 0;
  size_t n = 0;
  for (size_t i = 0; i < correspondences.size(); ++i) {
    if (!inlier_mask[i]) continue;
    const RigCorrespondence& c = correspondences[i];
    Eigen::Vector3d r;
    if (!RigPoseRayResidual(cams_from_rig[c.camera].RotationMatrix(), cams_from_rig[c.camera].translation, R,
                            rig_from_world.translation, c.point_in_world, c.ray_in_cam, &r, nullptr))
      continue;
    squared += r.squaredNorm();
    ++n;
  }
  if (n < 4) return 0;
  return std::sqrt(TruncatedResidualVariance(squared / n, threshold));
}

PoseUncertainty EstimatePoseUncertainty(const std::vector<Rigid3d>& cams_from_rig,
                                        const std::vector<RigCorrespondence>& correspondences,
                                        const std::vector<char>& inlier_mask,
                                        const Rigid3d& rig_from_world, CovarianceModel model,
                                        double inlier_threshold) {
  PoseUncertainty out;
  using Matrix6 = Eigen::Matrix<double, 6, 6>;
  // The refinement's parameters: rig_from_world' = (Exp(w) R, t + dt); J of the ray residual
  // u - f as in RefineRigPose.
  const Eigen::Matrix3d R = rig_from_world.RotationMatrix();
  const Eigen::Vector3d& t = rig_from_world.translation;
  Matrix6 H = Matrix6::Zero();
  double squared = 0;
  size_t n = 0;
  std::vector<size_t> used;  // the inliers with a residual, and their scores
  std::vector<Eigen::Matrix<double, 6, 1>> scores;
  std::vector<double> squared_norms;
  Matrix6 bread_m = Matrix6::Zero();  // the M-estimate's (with a threshold; else H)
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
    squared_norms.push_back(r.squaredNorm());
    used.push_back(i);
    if (inlier_threshold > 0) {
      // The Cauchy M-estimate's own score w J^T r and its derivative (the bread), for the
      // cluster-robust sandwich below: w + 2 w' s >= 0 within the threshold.
      const double a2 = inlier_threshold * inlier_threshold, s2 = r.squaredNorm();
      const double w = 1 / (1 + s2 / a2), dw = -1 / (a2 * (1 + s2 / a2) * (1 + s2 / a2));
      scores.push_back(w * J.transpose() * r);
      bread_m += J.transpose() * (w * Eigen::Matrix3d::Identity() + 2 * dw * r * r.transpose()) * J;
    } else {
      scores.push_back(J.transpose() * r);
    }
    ++n;
  }
  if (n < 4) return out;
  // Two error components per ray (the residual lies in the tangent plane), 6 parameters; the
  // inliers are those within the threshold, a truncated sample whose spread understates the
  // errors' (by 1.46x in variance at a threshold of 2 sigma); and the pose is the Cauchy
  // M-estimate of RefineRigPose (its scale the threshold), not the least-squares one.
  const double degrees_of_freedom = 2.0 * n / (2.0 * n - 6);
  const double per_component =
      inlier_threshold > 0 ? CauchyVarianceFactor(squared_norms, inlier_threshold) *
                                 TruncatedResidualVariance(squared / n, inlier_threshold)
                           : squared / (2.0 * n);
  const double variance = std::max(degrees_of_freedom * per_component, 1e-16);
  const Eigen::LDLT<Matrix6> ldlt(H);
  if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().minCoeff() > 1e-12 * ldlt.vectorD().maxCoeff()))
    return out;
  // (White's heteroscedasticity-robust sandwich H^-1 (sum J^T r r^T J) H^-1 instead was tried
  // on 2026-12-17: no better on the synthetic world, twice the NEES on the Strecha scenes.)
  Matrix6 covariance_wt = variance * ldlt.solve(Matrix6::Identity());
  // Errors shared by neighbouring inliers (the map's points near one another come from the same
  // map images and share their pose errors; a calibration error moves one region of an image as a
  // whole) do not shrink as 1/n. The cluster-robust covariance (Liang and Zeger 1986) sees them:
  // inliers grouped by where they lie in their camera, B^-1 (sum_g s_g s_g^T) B^-1 with s_g the
  // cluster's sum of the scores w J^T r and B the scores' derivative (H for least squares). The result is never more confident than the classical one: in the
  // classical covariance's whitened frame, eigenvalues of the robust one below 1 are raised to 1.
  const std::vector<int> cluster = model == CovarianceModel::kClusterWidened
                                       ? ClusterByImageRegion(correspondences, inlier_mask)
                                       : std::vector<int>();
  const int clusters = cluster.empty() ? 0 : *std::max_element(cluster.begin(), cluster.end()) + 1;
  if (clusters > 6 && n > 12) {
    std::vector<Eigen::Matrix<double, 6, 1>> score(clusters, Eigen::Matrix<double, 6, 1>::Zero());
    for (size_t k = 0; k < used.size(); ++k) score[cluster[used[k]]] += scores[k];
    Matrix6 meat = Matrix6::Zero();
    for (const auto& s : score) meat += s * s.transpose();
    // The small-sample factor of the cluster-robust estimator (as Stata's).
    const double G = clusters;
    const double factor = G / (G - 1) * (n - 1.0) / (n - 6.0);
    const Matrix6 inverse_B =
        inlier_threshold > 0 ? Matrix6(bread_m.ldlt().solve(Matrix6::Identity())) : ldlt.solve(Matrix6::Identity());
    const Matrix6 robust_unsymmetric = factor * inverse_B * meat * inverse_B;
    const Matrix6 robust = 0.5 * (robust_unsymmetric + robust_unsymmetric.transpose());
    const Eigen::LLT<Matrix6> classical(covariance_wt);
    if (classical.info() == Eigen::Success) {
      const Matrix6 L = classical.matrixL();
      const Matrix6 whitened_unsymmetric =
          L.triangularView<Eigen::Lower>().solve(L.triangularView<Eigen::Lower>().solve(robust).transpose());
      const Matrix6 whitened = 0.5 * (whitened_unsymmetric + whitened_unsymmetric.transpose());
      const Eigen::SelfAdjointEigenSolver<Matrix6> solver(whitened);
      if (solver.info() == Eigen::Success && solver.eigenvalues().allFinite()) {
        const Eigen::Matrix<double, 6, 1> raised = solver.eigenvalues().cwiseMax(1.0);
        const Matrix6 widened = L * solver.eigenvectors() * raised.asDiagonal() *
                                solver.eigenvectors().transpose() * L.transpose();
        covariance_wt = 0.5 * (widened + widened.transpose());
      }
    }
  }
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
