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
//   r_ray: the ray residual (core/pose/ray_residual.h) of every 2D-3D inlier of node k through
//          its camera of the rig, whitened by sigma_1 (pixels / focal length), Cauchy loss.
// When the window is full the oldest node is dropped and the new oldest node is held constant
// (fixing, the simple alternative to marginalization: it was optimized with N - 1 successors).
#pragma once

#include <deque>
#include <optional>
#include <string>
#include <vector>

#include "core/fusion/vio_buffer.h"
#include "core/geometry/rig.h"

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
  bool estimate_vio_scale = true;
  double vio_scale_sigma = 0.05;
  int max_iterations = 10;
  // All of a node's rays in one residual block with the loss inside it (RobustRaysCost: the
  // same cost and gradient), instead of one Ceres block per ray.
  bool one_block_per_node = true;
  // A node leaving the window is marginalized: its rays, its VIO link and the prior it carried
  // become a Gaussian prior on the next node and the VIO scale (Schur complement at the current
  // estimate). false: the next node is held fixed instead, as if its estimate were exact.
  bool marginalize_oldest = true;

  bool IsValid(std::string* error) const;
};

struct WindowNode {
  double timestamp = 0;
  Rigid3d rig_from_world;
  std::vector<RayObservation> observations;
  IntegratedMotion motion_from_previous;  // unused for the oldest node
  bool fixed = false;
};

// The marginalized past as a prior on the oldest node and the VIO scale:
// r = sqrt_information * [vec(q q_lin^-1); t - t_lin; s - s_lin] + offset, whose squared norm
// is, up to a constant, the dropped factors' cost linearized at (q_lin, t_lin, s_lin). The
// rotation's tangent is Ceres' EigenQuaternionManifold's (left-multiplied).
struct MarginalPrior {
  Eigen::Quaterniond rotation_lin = Eigen::Quaterniond::Identity();  // rig_from_world
  Eigen::Vector3d translation_lin = Eigen::Vector3d::Zero();
  double scale_lin = 1;
  Eigen::Matrix<double, 7, 7> sqrt_information = Eigen::Matrix<double, 7, 7>::Zero();
  Eigen::Matrix<double, 7, 1> offset = Eigen::Matrix<double, 7, 1>::Zero();
};

struct WindowSolveSummary {
  bool usable = false;
  int iterations = 0;
  double time_ms = 0;
  double initial_cost = 0;
  double final_cost = 0;
};

class SlidingWindow {
 public:
  // Throws InputError for invalid options or rig.
  SlidingWindow(const RigCalibration& rig, SlidingWindowOptions options);

  // Appends a node. `motion_from_previous` links it to the newest node (ignored for the first).
  // Drops the oldest node if the window is full.
  void AddNode(double timestamp, const Rigid3d& rig_from_world,
               std::vector<RayObservation> observations,
               const IntegratedMotion& motion_from_previous);
  WindowSolveSummary Optimize();
  void Clear();

  bool empty() const { return nodes_.empty(); }
  size_t size() const { return nodes_.size(); }
  const WindowNode& newest() const { return nodes_.back(); }
  const std::deque<WindowNode>& nodes() const { return nodes_; }
  double vio_scale() const { return vio_scale_; }
  // The prior on nodes().front() once a node was marginalized (marginalize_oldest).
  const std::optional<MarginalPrior>& marginal_prior() const { return prior_; }

 private:
  // Folds the oldest node's factors into prior_ on the second oldest (see MarginalPrior).
  void MarginalizeOldest();
  std::vector<Rigid3d> cams_from_rig_;
  SlidingWindowOptions options_;
  double ray_inverse_sigma_ = 1;
  std::deque<WindowNode> nodes_;
  double vio_scale_ = 1;
  std::optional<MarginalPrior> prior_;
};

}  // namespace rigloc
