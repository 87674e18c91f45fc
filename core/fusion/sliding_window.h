// Sliding-window pose graph of Geppert et al. 2019, eq. 2 ("Pose fusion with VIO"):
//
//   min  sum_k || r_vio(x_k, x_k+1; s) ||^2_Sigma0  +  sum_k sum_j rho( || r_ray(x_k, X_j) ||^2_Sigma1 )
//       + || (s - 1) / sigma_s ||^2
//
// over the poses x_k = rig_from_world of the N newest accepted localizations and, beyond the
// paper, one VIO scale factor s for the window (the VIO's scale error is systematic, not noise).
//   r_vio: the relative pose rig_k_from_rig_k+1 predicted by the nodes against the VIO motion
//          integrated over the interval (translation scaled by s), as [2 vec(q_err); t_err],
//          whitened by the integrated sigmas (VioBuffer) with floors per metre and per second;
//   r_ray: the ray residual (core/fusion/ray_residual.h) of every 2D-3D inlier of node k through
//          its camera of the rig, whitened by sigma_1 (pixels / focal length), Cauchy loss.
// When the window is full the oldest node is marginalized: its factors become a Gaussian prior
// on the next node, the VIO scale and the yaw-rate bias (MarginalPrior; with
// marginalize_oldest = false the next node is held fixed instead).
#pragma once

#include <deque>
#include <optional>
#include <string>
#include <vector>

#include "core/fusion/vio_buffer.h"
#include "core/geometry/rig.h"
#include "core/types/frame.h"

namespace rigloc {

// A 2D-3D inlier of a localization: the feature's unit ray in its camera and the map point.
struct RayObservation {
  uint32_t camera = 0;
  Eigen::Vector3d ray_in_cam = Eigen::Vector3d::UnitZ();
  Eigen::Vector3d point_in_world = Eigen::Vector3d::Zero();
};

struct SlidingWindowOptions {
  int window_size = 10;               // N nodes
  double ray_sigma_px = 1.5;          // Sigma_1, through the rig's mean focal length
  double ray_loss_scale = 1.0;        // Cauchy scale on the whitened ray residual
  int max_observations_per_node = 200;  // evenly subsampled beyond this
  // Floors added (in quadrature) to the VIO's own sigmas: VIO noise is rarely white.
  double vio_sigma_translation_per_metre = 0.005;
  double vio_sigma_rotation_per_second = 0.002;  // radians per second
  // Where the translation floor applies: the solve's VIO links only (false), or also those of
  // the newest node's covariance and of a leaving node's marginal prior (true, as before
  // 2026-12-25). The floor guards the solve against VIO error that is not white; as a stated
  // noise it made the fused bounds conservative (docs/BENCHMARKS.md, "Fused poses over five
  // traversals"): the VIO's non-white translation error is its scale, which the window
  // estimates. The rotation floor applies everywhere (without it the fused heading is
  // overconfident: yaw drifts beyond a bias constant over the window).
  bool translation_floor_in_covariance = false;
  bool estimate_vio_scale = true;
  double vio_scale_sigma = 0.05;
  double vio_scale_walk = 2e-4;  // per sqrt(s), applied as nodes are marginalized
  // A yaw-rate bias of the VIO (rad/s about the rig's z; VIO yaw drifts, a gyro's bias is the
  // usual cause): one per window, prior 0 +- yaw_rate_bias_sigma, random walk
  // yaw_rate_bias_walk (rad/s per sqrt(s)) applied as nodes are marginalized, and in the
  // newest node's covariance (as the scale's) the walk over the window's span, walk^2 span / 3:
  // the estimate is the bias' average over the window, not its value at the newest node.
  bool estimate_yaw_rate_bias = true;
  double yaw_rate_bias_sigma = 0.01;
  // 3.3e-4: the simulated VIO's (2e-6 rad per step^2 at 30 Hz, docs/SIMULATION.md); set it to
  // your VIO's (rigloc-server --vio-yaw-bias-walk). The 1e-4 used until 2026-12-25 made the
  // bias' covariance, and so the heading after a stretch without localizations, overconfident
  // (docs/BENCHMARKS.md, "Fused poses over five traversals").
  double yaw_rate_bias_walk = 3.3e-4;
  int max_iterations = 10;
  // All of a node's rays in one residual block with the loss inside it (RobustRaysCost: the
  // same cost and gradient), instead of one Ceres block per ray.
  bool one_block_per_node = true;
  // A node leaving the window is marginalized: its rays, its VIO link and the prior it carried
  // become a Gaussian prior on the next node, the VIO scale and yaw-rate bias (Schur complement
  // at the current estimate). false: the next node is held fixed instead, as if its estimate
  // were exact.
  bool marginalize_oldest = true;
  // After each solve, the newest node's marginal covariance (newest_covariance()), for the
  // fused pose's stated accuracy and the gate; false (offline use) skips it.
  bool compute_covariance = true;

  bool IsValid(std::string* error) const;
};

// A node's exposure timing (issue 22): its rays show the rig delay_offset_s after the node's
// time (the node is at the frame's timestamp plus the stated mean delay), an offset with the
// prior N(0, delay_sigma_s^2), along the rig's twist there. The window estimates the offset
// with the node: the VIO links say where the rig was at the node's time, the rays where it was
// at the exposure. delay_sigma_s = 0: the rays are at the node's time.
struct NodeExposure {
  double delay_sigma_s = 0;
  RigTwist twist;
  double delay_mean_s = 0;  // the node's time less this is the frame's timestamp
  bool timed() const { return delay_sigma_s > 0; }
};

struct WindowNode {
  double timestamp = 0;
  Rigid3d rig_from_world;
  std::vector<RayObservation> observations;
  IntegratedMotion motion_from_previous;  // unused for the oldest node
  bool fixed = false;
  NodeExposure exposure;
  double delay_offset_s = 0;  // the estimate (timed nodes)
};

// The marginalized past as a prior on the oldest node, the VIO scale and yaw-rate bias:
// r = sqrt_information * [vec(q q_lin^-1); t - t_lin; s - s_lin; b - b_lin] + offset, whose
// squared norm is, up to a constant, the dropped factors' cost linearized at the _lin values.
// The rotation's tangent is Ceres' EigenQuaternionManifold's (left-multiplied).
struct MarginalPrior {
  Eigen::Quaterniond rotation_lin = Eigen::Quaterniond::Identity();  // rig_from_world
  Eigen::Vector3d translation_lin = Eigen::Vector3d::Zero();
  double scale_lin = 1;
  double yaw_rate_bias_lin = 0;
  Eigen::Matrix<double, 8, 8> sqrt_information = Eigen::Matrix<double, 8, 8>::Zero();
  Eigen::Matrix<double, 8, 1> offset = Eigen::Matrix<double, 8, 1>::Zero();
};

// A VIO motion over dt seconds corrected by the window's VIO scale and yaw-rate bias:
// rotation R Rz(-b dt), translation s Rz(-b dt / 2) t (the bias turned the rig's heading
// uniformly over the interval; first order).
template <typename T>
void CorrectVioMotion(const Eigen::Quaternion<T>& rotation, const Eigen::Matrix<T, 3, 1>& translation,
                      const T& scale, const T& yaw_rate_bias, double dt,
                      Eigen::Quaternion<T>* corrected_rotation,
                      Eigen::Matrix<T, 3, 1>* corrected_translation) {
  using std::cos;
  using std::sin;
  const T angle = -yaw_rate_bias * T(dt);
  const Eigen::Quaternion<T> whole(cos(angle / T(2)), T(0), T(0), sin(angle / T(2)));
  const Eigen::Quaternion<T> half(cos(angle / T(4)), T(0), T(0), sin(angle / T(4)));
  *corrected_rotation = rotation * whole;
  *corrected_translation = scale * (half * translation);
}

// CorrectVioMotion on a Rigid3d.
Rigid3d CorrectedVio(const Rigid3d& start_from_end, double dt, double scale, double yaw_rate_bias);

// The covariance of a fused state: [dtheta; dp] of a pose (right perturbation of
// world_from_rig in the rig frame), the VIO scale, the yaw-rate bias.
using StateCovariance = Eigen::Matrix<double, 8, 8>;

struct WindowSolveSummary {
  bool usable = false;
  int iterations = 0;
  double time_ms = 0;
  double initial_cost = 0;
  double final_cost = 0;
};

// Everything a SlidingWindow holds besides its options and rig (a session snapshot's).
struct SlidingWindowState {
  std::deque<WindowNode> nodes;
  double vio_scale = 1;
  double yaw_rate_bias = 0;
  std::optional<MarginalPrior> prior;
  std::optional<StateCovariance> newest_covariance;
};

class SlidingWindow {
 public:
  // Throws InputError for invalid options or rig.
  SlidingWindow(const RigCalibration& rig, SlidingWindowOptions options);

  // Appends a node. `motion_from_previous` links it to the newest node (ignored for the first).
  // Drops the oldest node if the window is full.
  void AddNode(double timestamp, const Rigid3d& rig_from_world,
               std::vector<RayObservation> observations,
               const IntegratedMotion& motion_from_previous, const NodeExposure& exposure = {});
  WindowSolveSummary Optimize();
  void Clear();
  // The window's state, and its restoration (the same window, bit for bit). Restore throws
  // InputError for a state that does not fit (more nodes than window_size, a camera index
  // outside the rig, a non-finite value).
  SlidingWindowState State() const;
  void Restore(SlidingWindowState state);

  bool empty() const { return nodes_.empty(); }
  size_t size() const { return nodes_.size(); }
  const WindowNode& newest() const { return nodes_.back(); }
  const std::deque<WindowNode>& nodes() const { return nodes_; }
  double vio_scale() const { return vio_scale_; }
  double yaw_rate_bias() const { return yaw_rate_bias_; }
  // A VIO motion over dt seconds corrected by the current scale and yaw-rate bias.
  Rigid3d CorrectVio(const Rigid3d& start_from_end, double dt) const;
  // The prior on nodes().front() once a node was marginalized (marginalize_oldest).
  const std::optional<MarginalPrior>& marginal_prior() const { return prior_; }
  // After a usable Optimize(): the marginal covariance of the newest node, the VIO scale and the
  // yaw-rate bias, [dtheta; dp; s; b] (dtheta, dp: the right perturbation of its
  // world_from_rig in its rig frame, as core/pose/pose_uncertainty.h), from the window's normal
  // equations at the solution (the rays through their loss). Rows and columns of what is not
  // estimated are zero. nullopt before a solve, after a change, or when singular.
  const std::optional<StateCovariance>& newest_covariance() const { return newest_covariance_; }
  const SlidingWindowOptions& options() const { return options_; }

 private:
  // Folds the oldest node's factors into prior_ on the second oldest (see MarginalPrior).
  void MarginalizeOldest();
  std::vector<Rigid3d> cams_from_rig_;
  SlidingWindowOptions options_;
  double ray_inverse_sigma_ = 1;
  std::deque<WindowNode> nodes_;
  double vio_scale_ = 1;
  double yaw_rate_bias_ = 0;
  std::optional<MarginalPrior> prior_;
  std::optional<StateCovariance> newest_covariance_;
};

}  // namespace rigloc
