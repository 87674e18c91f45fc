#include "core/pose/generalized_absolute_pose.h"

#include <cmath>
#include <opengv/absolute_pose/CentralAbsoluteAdapter.hpp>
#include <opengv/absolute_pose/NoncentralAbsoluteAdapter.hpp>
#include <opengv/absolute_pose/methods.hpp>
#include <random>

#include "core/pose/ray_jacobian.h"

namespace rigloc {

bool RansacOptions::IsValid(std::string* error) const {
  if (!(max_angular_error > 0 && max_angular_error < M_PI / 18)) {
    *error = "max_angular_error = " + std::to_string(max_angular_error) +
             ". Violated constraint: 0 < max_angular_error < 10 deg";
    return false;
  }
  if (min_iterations < 1 || max_iterations < min_iterations) {
    *error = "max_iterations = " + std::to_string(max_iterations) +
             ". Violated constraint: 1 <= min_iterations <= max_iterations";
    return false;
  }
  if (!(confidence > 0 && confidence < 1)) {
    *error = "confidence = " + std::to_string(confidence) + ". Violated constraint: 0 < c < 1";
    return false;
  }
  return true;
}

double AngularError(const Rigid3d& cam_from_rig, const Rigid3d& rig_from_world,
                    const RigCorrespondence& correspondence) {
  const Eigen::Vector3d predicted = cam_from_rig * (rig_from_world * correspondence.point_in_world);
  const double norm = predicted.norm();
  if (norm < 1e-12) return M_PI;
  const double cosine = std::clamp(predicted.dot(correspondence.ray_in_cam) / norm, -1.0, 1.0);
  return std::acos(cosine);
}

size_t CountInliers(const std::vector<Rigid3d>& cams_from_rig,
                    const std::vector<RigCorrespondence>& correspondences,
                    const Rigid3d& rig_from_world, double max_angular_error,
                    std::vector<char>* inlier_mask) {
  return CountInliersPerCamera(cams_from_rig, correspondences, rig_from_world, max_angular_error,
                               nullptr, inlier_mask);
}

size_t CountInliersPerCamera(const std::vector<Rigid3d>& cams_from_rig,
                             const std::vector<RigCorrespondence>& correspondences,
                             const Rigid3d& rig_from_world, double max_angular_error,
                             std::vector<size_t>* inliers_per_camera,
                             std::vector<char>* inlier_mask, size_t needed) {
  const double min_cosine = std::cos(max_angular_error);
  // Precompose cam_from_world per camera.
  std::vector<Eigen::Matrix3d> rotations(cams_from_rig.size());
  std::vector<Eigen::Vector3d> translations(cams_from_rig.size());
  for (size_t c = 0; c < cams_from_rig.size(); ++c) {
    const Rigid3d cam_from_world = cams_from_rig[c] * rig_from_world;
    rotations[c] = cam_from_world.RotationMatrix();
    translations[c] = cam_from_world.translation;
  }
  if (inlier_mask) inlier_mask->assign(correspondences.size(), 0);
  if (inliers_per_camera) inliers_per_camera->assign(cams_from_rig.size(), 0);
  size_t count = 0;
  const size_t n = correspondences.size();
  for (size_t i = 0; i < n; ++i) {
    // Every 16 correspondences: stop once even all the rest could not reach `needed`.
    if (needed > 0 && i % 16 == 0 && count + (n - i) < needed) break;
    const auto& corr = correspondences[i];
    const Eigen::Vector3d predicted =
        rotations[corr.camera] * corr.point_in_world + translations[corr.camera];
    const double norm = predicted.norm();
    if (norm > 1e-12 && predicted.dot(corr.ray_in_cam) >= min_cosine * norm) {
      ++count;
      if (inlier_mask) (*inlier_mask)[i] = 1;
      if (inliers_per_camera) ++(*inliers_per_camera)[corr.camera];
    }
  }
  return count;
}

std::vector<Rigid3d> SolveGeneralizedP3P(const std::vector<Rigid3d>& cams_from_rig,
                                         const RigCorrespondence* const sample[3]) {
  opengv::bearingVectors_t bearings;
  opengv::absolute_pose::NoncentralAbsoluteAdapter::camCorrespondences_t cameras;
  opengv::points_t points;
  opengv::translations_t offsets;
  opengv::rotations_t rotations;
  for (const auto& cam_from_rig : cams_from_rig) {
    const Rigid3d rig_from_cam = cam_from_rig.Inverse();
    offsets.push_back(rig_from_cam.translation);
    rotations.push_back(rig_from_cam.RotationMatrix());
  }
  for (int k = 0; k < 3; ++k) {
    bearings.push_back(sample[k]->ray_in_cam);
    cameras.push_back(sample[k]->camera);
    points.push_back(sample[k]->point_in_world);
  }
  opengv::absolute_pose::NoncentralAbsoluteAdapter adapter(bearings, cameras, points, offsets,
                                                          rotations);
  const opengv::transformations_t solutions = opengv::absolute_pose::gp3p(adapter, 0, 1, 2);
  std::vector<Rigid3d> poses;
  for (const auto& solution : solutions) {
    if (!solution.allFinite()) continue;
    // OpenGV returns [R | t] with point_in_world = R * point_in_rig + t, i.e. world_from_rig.
    const Eigen::Matrix3d rotation = solution.leftCols<3>();
    if (std::abs(rotation.determinant() - 1) > 1e-3) continue;
    poses.push_back(Rigid3d(Eigen::Quaterniond(rotation), solution.col(3)).Inverse());
  }
  return poses;
}

std::vector<Rigid3d> SolveCentralP3P(const Rigid3d& cam_from_rig,
                                     const RigCorrespondence* const sample[3]) {
  opengv::bearingVectors_t bearings;
  opengv::points_t points;
  for (int k = 0; k < 3; ++k) {
    bearings.push_back(sample[k]->ray_in_cam);
    points.push_back(sample[k]->point_in_world);
  }
  opengv::absolute_pose::CentralAbsoluteAdapter adapter(bearings, points);
  const opengv::transformations_t solutions = opengv::absolute_pose::p3p_kneip(adapter, 0, 1, 2);
  std::vector<Rigid3d> poses;
  const Rigid3d rig_from_cam = cam_from_rig.Inverse();
  for (const auto& solution : solutions) {
    if (!solution.allFinite()) continue;
    const Eigen::Matrix3d rotation = solution.leftCols<3>();
    if (std::abs(rotation.determinant() - 1) > 1e-3) continue;
    // [R | t] is world_from_cam.
    const Rigid3d cam_from_world = Rigid3d(Eigen::Quaterniond(rotation), solution.col(3)).Inverse();
    poses.push_back(rig_from_cam * cam_from_world);
  }
  return poses;
}

std::vector<Rigid3d> SolveMinimal(const std::vector<Rigid3d>& cams_from_rig,
                                  const RigCorrespondence* const sample[3], bool central) {
  if (central && sample[0]->camera == sample[1]->camera && sample[1]->camera == sample[2]->camera)
    return SolveCentralP3P(cams_from_rig[sample[0]->camera], sample);
  return SolveGeneralizedP3P(cams_from_rig, sample);
}

RansacResult EstimateRigPoseRansac(const std::vector<Rigid3d>& cams_from_rig,
                                   const std::vector<RigCorrespondence>& correspondences,
                                   const RansacOptions& options, const Rigid3d* initial) {
  RansacResult result;
  const size_t n = correspondences.size();
  if (n < 3) return result;
  std::mt19937_64 rng(options.seed);
  std::uniform_int_distribution<size_t> pick(0, n - 1);
  int max_iterations = options.max_iterations;
  // A pose with more inliers than the best: kept, and the adaptive stop recomputed (iterations
  // needed to draw one all-inlier sample with `confidence`).
  const auto adopt = [&](const Rigid3d& candidate, size_t inliers) {
    result.num_inliers = inliers;
    result.rig_from_world = candidate;
    result.success = true;
    const double ratio = static_cast<double>(inliers) / n;
    const double p_good = ratio * ratio * ratio;
    if (p_good >= 1.0) {
      max_iterations = options.min_iterations;
    } else if (p_good > 0) {
      const double needed = std::log(1 - options.confidence) / std::log(1 - p_good);
      max_iterations = std::clamp(static_cast<int>(std::ceil(needed)), options.min_iterations,
                                  options.max_iterations);
    }
  };
  const auto allowed = [&](const Rigid3d& pose) { return !options.pose_allowed || options.pose_allowed(pose); };
  if (initial && allowed(*initial)) {
    const size_t inliers = CountInliersPerCamera(cams_from_rig, correspondences, *initial,
                                                 options.max_angular_error, nullptr, nullptr);
    if (inliers >= 3) adopt(*initial, inliers);
  }
  for (int iteration = 0; iteration < max_iterations; ++iteration) {
    ++result.iterations;
    size_t indices[3];
    indices[0] = pick(rng);
    do indices[1] = pick(rng);
    while (indices[1] == indices[0]);
    do indices[2] = pick(rng);
    while (indices[2] == indices[0] || indices[2] == indices[1]);
    const RigCorrespondence* sample[3] = {&correspondences[indices[0]],
                                          &correspondences[indices[1]],
                                          &correspondences[indices[2]]};
    ++result.solver_calls;
    for (const Rigid3d& candidate :
         SolveMinimal(cams_from_rig, sample, options.central_for_one_camera_samples)) {
      if (!allowed(candidate)) continue;
      // Only a pose with more inliers than the best counts: its count may stop short of that.
      const size_t inliers =
          CountInliersPerCamera(cams_from_rig, correspondences, candidate,
                                options.max_angular_error, nullptr, nullptr, result.num_inliers + 1);
      if (inliers > result.num_inliers) adopt(candidate, inliers);
    }
  }
  if (result.success)
    CountInliers(cams_from_rig, correspondences, result.rig_from_world,
                 options.max_angular_error, &result.inlier_mask);
  return result;
}

// Over 80 lines: one Levenberg-Marquardt loop (robust weights, the 6x6 normal equations from the
// analytic Jacobian, damping, step acceptance) sharing its accumulators.
Rigid3d RefineRigPose(const std::vector<Rigid3d>& cams_from_rig,
                      const std::vector<RigCorrespondence>& correspondences,
                      const std::vector<char>& inlier_mask, const Rigid3d& rig_from_world,
                      double loss_scale) {
  // Levenberg-Marquardt on rig_from_world with the Cauchy loss as iteratively reweighted least
  // squares: the 6x6 normal equations of the ray residuals (the same residual and loss as
  // RayCost / ceres::CauchyLoss), a rotation update exp(w) R on the left and t + dt. A Ceres
  // problem of a few hundred residuals spent most of its time in set-up and bookkeeping (about
  // a quarter of a onenorth frame's localization time).
  std::vector<size_t> used;
  for (size_t i = 0; i < correspondences.size(); ++i)
    if (inlier_mask[i]) used.push_back(i);
  if (used.size() < 3) return rig_from_world;
  std::vector<Eigen::Matrix3d> cam_rotations;
  for (const Rigid3d& cam_from_rig : cams_from_rig) cam_rotations.push_back(cam_from_rig.RotationMatrix());
  const double a2 = loss_scale * loss_scale;
  using Matrix6 = Eigen::Matrix<double, 6, 6>;
  using Vector6 = Eigen::Matrix<double, 6, 1>;
  // Cost 1/2 sum rho(|r|^2) at (R, t); with `normal`, also the reweighted H and gradient g.
  auto evaluate = [&](const Eigen::Matrix3d& R, const Eigen::Vector3d& t, Matrix6* H, Vector6* g) {
    double cost = 0;
    if (H) {
      H->setZero();
      g->setZero();
    }
    Eigen::Vector3d r;
    Eigen::Matrix<double, 3, 6> J;
    for (size_t i : used) {
      const RigCorrespondence& c = correspondences[i];
      if (!RigPoseRayResidual(cam_rotations[c.camera], cams_from_rig[c.camera].translation, R, t,
                              c.point_in_world, c.ray_in_cam, &r, H ? &J : nullptr))
        continue;
      const double s = r.squaredNorm();
      cost += 0.5 * a2 * std::log1p(s / a2);
      if (!H) continue;
      const double weight = 1 / (1 + s / a2);
      H->noalias() += weight * J.transpose() * J;
      g->noalias() += weight * J.transpose() * r;
    }
    return cost;
  };
  Eigen::Matrix3d R = rig_from_world.RotationMatrix();
  Eigen::Vector3d t = rig_from_world.translation;
  double lambda = 1e-4;
  Matrix6 H;
  Vector6 g;
  double cost = evaluate(R, t, &H, &g);
  // Stop at a relative cost decrease below 1e-6 or a step below 1e-8 (Ceres' default function
  // and parameter tolerances), after at most 50 steps. Most refinements stop after 4-5; a pose
  // constrained by one planar cluster of points converges slowly along its weak direction
  // (fountain-P11's 0007.jpg: ~33 steps; after 10 it was still 2.1 deg / 0.28 m off, where
  // the optimum is 0.22 deg / 0.03 m; Ceres' 10 steps had reached 0.47 deg / 0.06 m).
  for (int iteration = 0; iteration < 50 && g.lpNorm<Eigen::Infinity>() > 1e-12; ++iteration) {
    bool accepted = false;
    double new_cost = cost;
    Vector6 step;
    Eigen::Matrix3d new_R;
    Eigen::Vector3d new_t;
    for (int attempt = 0; attempt < 10 && !accepted; ++attempt) {
      Matrix6 A = H;
      A.diagonal() += lambda * H.diagonal().cwiseMax(1e-12);
      step = -A.ldlt().solve(g);
      if (!step.allFinite()) break;
      const Eigen::Vector3d w = step.head<3>();
      const double angle = w.norm();
      new_R = (angle > 0 ? Eigen::AngleAxisd(angle, w / angle).toRotationMatrix()
                         : Eigen::Matrix3d::Identity()) * R;
      new_t = t + step.tail<3>();
      new_cost = evaluate(new_R, new_t, nullptr, nullptr);
      if (std::isfinite(new_cost) && new_cost < cost) {
        accepted = true;
        lambda = std::max(lambda / 3, 1e-12);
      } else {
        lambda *= 10;
      }
    }
    if (!accepted) break;
    const double decrease = (cost - new_cost) / std::max(cost, 1e-300);
    R = new_R;
    t = new_t;
    cost = evaluate(R, t, &H, &g);
    if (decrease < 1e-6 || step.norm() < 1e-8 * (t.norm() + 1e-8)) break;
  }
  if (!R.allFinite() || !t.allFinite()) return rig_from_world;
  return Rigid3d(Eigen::Quaterniond(R).normalized(), t);
}

}  // namespace rigloc
