#include "core/pose/calibrated_refinement.h"

#include <algorithm>
#include <cmath>

#include "core/pose/ray_jacobian.h"

namespace rigloc {
namespace {

Eigen::Matrix3d Exp(const Eigen::Vector3d& w) {
  const double angle = w.norm();
  return angle > 0 ? Eigen::AngleAxisd(angle, w / angle).toRotationMatrix()
                   : Eigen::Matrix3d::Identity();
}

Eigen::Vector3d Log(const Eigen::Matrix3d& R) {
  const Eigen::AngleAxisd axis_angle(R);
  return axis_angle.angle() * axis_angle.axis();
}

struct State {
  Eigen::Matrix3d R;  // rig_from_world
  Eigen::Vector3d t;
  std::vector<Eigen::Matrix3d> A;  // corrections D_c = (A_c, b_c)
  std::vector<Eigen::Vector3d> b;
};

}  // namespace

// Over 80 lines: one Levenberg-Marquardt loop over the pose and every camera's correction, whose
// normal equations (the pose block, the corrections' blocks and their Schur complement), damping
// and step acceptance share their matrices; split, each part would take most of them as arguments.
Rigid3d RefineRigPoseWithCalibrationUncertainty(
    const std::vector<Rigid3d>& cams_from_rig, const std::vector<RigCorrespondence>& correspondences,
    const std::vector<char>& inlier_mask, const Rigid3d& rig_from_world, double loss_scale,
    const CalibrationUncertainty& uncertainty, std::vector<Rigid3d>* corrections) {
  const size_t num_cameras = cams_from_rig.size();
  if (corrections) corrections->assign(num_cameras, Rigid3d());
  std::vector<size_t> used;
  std::vector<char> camera_used(num_cameras, 0);
  for (size_t i = 0; i < correspondences.size(); ++i)
    if (inlier_mask[i]) {
      used.push_back(i);
      camera_used[correspondences[i].camera] = 1;
    }
  if (!uncertainty.enabled() || std::count(camera_used.begin(), camera_used.end(), 1) < 2 ||
      used.size() < 6)
    return rig_from_world;
  std::vector<Eigen::Matrix3d> cam_rotations;
  for (const Rigid3d& cam_from_rig : cams_from_rig) cam_rotations.push_back(cam_from_rig.RotationMatrix());

  // The ray noise from the rigid fit: the median residual of a 2-D Gaussian is 1.1774 sigma.
  std::vector<double> norms;
  for (size_t i : used)
    norms.push_back(AngularError(cams_from_rig[correspondences[i].camera], rig_from_world,
                                 correspondences[i]));
  std::nth_element(norms.begin(), norms.begin() + norms.size() / 2, norms.end());
  const double sigma_ray = std::max(norms[norms.size() / 2] / 1.1774, 1e-6);
  const double prior_r = sigma_ray * sigma_ray / (uncertainty.rotation_rad * uncertainty.rotation_rad);
  const double prior_t = sigma_ray * sigma_ray / (uncertainty.translation_m * uncertainty.translation_m);

  const int n = static_cast<int>(6 + 6 * num_cameras);
  const double a2 = loss_scale * loss_scale;
  using MatrixX = Eigen::MatrixXd;
  using VectorX = Eigen::VectorXd;
  // Cost 1/2 sum rho(|r|^2) + 1/2 prior; with H, the reweighted normal equations.
  auto evaluate = [&](const State& s, MatrixX* H, VectorX* g) {
    double cost = 0;
    if (H) {
      H->setZero(n, n);
      g->setZero(n);
    }
    for (size_t i : used) {
      const RigCorrespondence& c = correspondences[i];
      const size_t k = c.camera;
      Eigen::Vector3d r;
      Eigen::Matrix<double, 3, 12> J;
      if (!CalibratedRayResidual(cam_rotations[k], cams_from_rig[k].translation, s.A[k], s.b[k], s.R,
                                 s.t, c.point_in_world, c.ray_in_cam, &r, H ? &J : nullptr))
        continue;
      const double sq = r.squaredNorm();
      cost += 0.5 * a2 * std::log1p(sq / a2);
      if (!H) continue;
      const double weight = 1 / (1 + sq / a2);
      const int o = static_cast<int>(6 + 6 * k);
      const Eigen::Matrix<double, 12, 12> JtJ = weight * J.transpose() * J;
      const Eigen::Matrix<double, 12, 1> Jtr = weight * J.transpose() * r;
      H->block<6, 6>(0, 0) += JtJ.block<6, 6>(0, 0);
      H->block<6, 6>(0, o) += JtJ.block<6, 6>(0, 6);
      H->block<6, 6>(o, 0) += JtJ.block<6, 6>(6, 0);
      H->block<6, 6>(o, o) += JtJ.block<6, 6>(6, 6);
      g->segment<6>(0) += Jtr.head<6>();
      g->segment<6>(o) += Jtr.tail<6>();
    }
    for (size_t k = 0; k < num_cameras; ++k) {
      const Eigen::Vector3d a = Log(s.A[k]);
      cost += 0.5 * (prior_r * a.squaredNorm() + prior_t * s.b[k].squaredNorm());
      if (!H) continue;
      const int o = static_cast<int>(6 + 6 * k);
      H->block<3, 3>(o, o) += prior_r * Eigen::Matrix3d::Identity();
      H->block<3, 3>(o + 3, o + 3) += prior_t * Eigen::Matrix3d::Identity();
      g->segment<3>(o) += prior_r * a;
      g->segment<3>(o + 3) += prior_t * s.b[k];
    }
    return cost;
  };
  auto apply = [&](const State& s, const VectorX& step) {
    State next = s;
    next.R = Exp(step.segment<3>(0)) * s.R;
    next.t = s.t + step.segment<3>(3);
    for (size_t k = 0; k < num_cameras; ++k) {
      const int o = static_cast<int>(6 + 6 * k);
      const Eigen::Matrix3d turn = Exp(step.segment<3>(o));
      next.A[k] = turn * s.A[k];
      next.b[k] = turn * s.b[k] + step.segment<3>(o + 3);
    }
    return next;
  };
  State state{rig_from_world.RotationMatrix(), rig_from_world.translation,
              std::vector<Eigen::Matrix3d>(num_cameras, Eigen::Matrix3d::Identity()),
              std::vector<Eigen::Vector3d>(num_cameras, Eigen::Vector3d::Zero())};
  MatrixX H;
  VectorX g;
  double cost = evaluate(state, &H, &g);
  double lambda = 1e-4;
  for (int iteration = 0; iteration < 50 && g.lpNorm<Eigen::Infinity>() > 1e-12; ++iteration) {
    bool accepted = false;
    State next;
    double next_cost = cost;
    VectorX step;
    for (int attempt = 0; attempt < 10 && !accepted; ++attempt) {
      MatrixX A = H;
      A.diagonal() += lambda * H.diagonal().cwiseMax(1e-12);
      step = -A.ldlt().solve(g);
      if (!step.allFinite()) break;
      next = apply(state, step);
      next_cost = evaluate(next, nullptr, nullptr);
      if (std::isfinite(next_cost) && next_cost < cost) {
        accepted = true;
        lambda = std::max(lambda / 3, 1e-12);
      } else {
        lambda *= 10;
      }
    }
    if (!accepted) break;
    const double decrease = (cost - next_cost) / std::max(cost, 1e-300);
    state = next;
    cost = evaluate(state, &H, &g);
    if (decrease < 1e-6 || step.norm() < 1e-10) break;
  }
  if (!state.R.allFinite() || !state.t.allFinite()) return rig_from_world;
  if (corrections)
    for (size_t k = 0; k < num_cameras; ++k)
      (*corrections)[k] = Rigid3d(Eigen::Quaterniond(state.A[k]).normalized(), state.b[k]);
  return Rigid3d(Eigen::Quaterniond(state.R).normalized(), state.t);
}

}  // namespace rigloc
