#include "core/fusion/sliding_window.h"

#include <ceres/ceres.h>

#include <algorithm>
#include <array>
#include <map>
#include <set>
#include <cmath>
#include <sstream>

#include "core/pose/pose_uncertainty.h"
#include "core/fusion/ray_residual.h"
#include "core/util/error.h"
#include "core/util/timer.h"

namespace rigloc {
namespace {

// r = [2 vec(c_R^-1 q_pred); c_R^-1 (t_pred - c_t)] whitened, with
// pred = rig_i_from_world * (rig_j_from_world)^-1 and c = the VIO's rig_i_from_rig_j corrected
// by the scale and yaw-rate bias (CorrectVioMotion).
struct RelativePoseResidual {
  RelativePoseResidual(const Rigid3d& i_from_j, double dt, double sigma_translation,
                       double sigma_rotation)
      : measured(i_from_j),
        dt(dt),
        inverse_sigma_translation(1 / sigma_translation),
        inverse_sigma_rotation(1 / sigma_rotation) {}

  template <typename T>
  bool operator()(const T* qi, const T* ti, const T* qj, const T* tj, const T* scale,
                  const T* yaw_rate_bias, T* residual) const {
    const Eigen::Map<const Eigen::Quaternion<T>> rotation_i(qi), rotation_j(qj);
    const Eigen::Map<const Eigen::Matrix<T, 3, 1>> translation_i(ti), translation_j(tj);
    const Eigen::Quaternion<T> rotation_pred = rotation_i * rotation_j.conjugate();
    const Eigen::Matrix<T, 3, 1> translation_pred = translation_i - rotation_pred * translation_j;
    Eigen::Quaternion<T> corrected_rotation;
    Eigen::Matrix<T, 3, 1> corrected_translation;
    CorrectVioMotion<T>(measured.rotation.cast<T>(), measured.translation.cast<T>(), scale[0],
                        yaw_rate_bias[0], dt, &corrected_rotation, &corrected_translation);
    const Eigen::Quaternion<T> measured_inverse = corrected_rotation.conjugate();
    Eigen::Quaternion<T> error = measured_inverse * rotation_pred;
    if (error.w() < T(0)) error.coeffs() = -error.coeffs();
    const Eigen::Matrix<T, 3, 1> translation_error =
        measured_inverse * (translation_pred - corrected_translation);
    for (int k = 0; k < 3; ++k) {
      residual[k] = T(2 * inverse_sigma_rotation) * error.vec()[k];
      residual[3 + k] = T(inverse_sigma_translation) * translation_error[k];
    }
    return true;
  }

  Rigid3d measured;
  double dt;
  double inverse_sigma_translation;
  double inverse_sigma_rotation;
};

// (x - mean) / sigma on one scalar (the VIO scale's and yaw-rate bias' priors).
struct ScalarPriorResidual {
  ScalarPriorResidual(double mean, double sigma) : mean(mean), inverse_sigma(1 / sigma) {}
  template <typename T>
  bool operator()(const T* x, T* residual) const {
    residual[0] = T(inverse_sigma) * (x[0] - T(mean));
    return true;
  }
  double mean;
  double inverse_sigma;
};

// The marginal prior's residual (MarginalPrior) on a node's rotation and translation, the scale
// and the yaw-rate bias.
struct MarginalPriorResidual {
  explicit MarginalPriorResidual(const MarginalPrior& prior) : prior(prior) {}
  template <typename T>
  bool operator()(const T* q, const T* t, const T* scale, const T* yaw_rate_bias,
                  T* residual) const {
    const Eigen::Map<const Eigen::Quaternion<T>> rotation(q);
    Eigen::Quaternion<T> delta = rotation * prior.rotation_lin.conjugate().cast<T>();
    if (delta.w() < T(0)) delta.coeffs() = -delta.coeffs();
    Eigen::Matrix<T, 8, 1> difference;
    difference.template head<3>() = delta.vec();
    for (int k = 0; k < 3; ++k) difference[3 + k] = t[k] - T(prior.translation_lin[k]);
    difference[6] = scale[0] - T(prior.scale_lin);
    difference[7] = yaw_rate_bias[0] - T(prior.yaw_rate_bias_lin);
    const Eigen::Matrix<T, 8, 1> r =
        prior.sqrt_information.cast<T>() * difference + prior.offset.cast<T>();
    for (int k = 0; k < 8; ++k) residual[k] = r[k];
    return true;
  }
  MarginalPrior prior;
};

}  // namespace

bool SlidingWindowOptions::IsValid(std::string* error) const {
  std::ostringstream message;
  if (window_size < 2) message << "window_size = " << window_size << ". Violated constraint: window_size >= 2";
  else if (!(ray_sigma_px > 0)) message << "ray_sigma_px = " << ray_sigma_px << ". Violated constraint: ray_sigma_px > 0";
  else if (!(ray_loss_scale > 0)) message << "ray_loss_scale = " << ray_loss_scale << ". Violated constraint: ray_loss_scale > 0";
  else if (max_observations_per_node < 3) message << "max_observations_per_node = " << max_observations_per_node << ". Violated constraint: max_observations_per_node >= 3";
  else if (!(vio_sigma_translation_per_metre >= 0)) message << "vio_sigma_translation_per_metre = " << vio_sigma_translation_per_metre << ". Violated constraint: >= 0";
  else if (!(vio_sigma_rotation_per_second >= 0)) message << "vio_sigma_rotation_per_second = " << vio_sigma_rotation_per_second << ". Violated constraint: >= 0";
  else if (!(vio_scale_sigma > 0)) message << "vio_scale_sigma = " << vio_scale_sigma << ". Violated constraint: vio_scale_sigma > 0";
  else if (!(vio_scale_walk >= 0 && std::isfinite(vio_scale_walk))) message << "vio_scale_walk = " << vio_scale_walk << ". Violated constraint: finite and >= 0";
  else if (!(yaw_rate_bias_sigma > 0 && std::isfinite(yaw_rate_bias_sigma))) message << "yaw_rate_bias_sigma = " << yaw_rate_bias_sigma << ". Violated constraint: finite and > 0";
  else if (!(yaw_rate_bias_walk >= 0 && std::isfinite(yaw_rate_bias_walk))) message << "yaw_rate_bias_walk = " << yaw_rate_bias_walk << ". Violated constraint: finite and >= 0";
  else if (max_iterations < 1) message << "max_iterations = " << max_iterations << ". Violated constraint: max_iterations >= 1";
  else return true;
  if (error) *error = message.str();
  return false;
}

namespace {

// A node's rays: one block (RobustRaysCost) or one block per ray under a shared Cauchy loss.
void AddRays(ceres::Problem* problem, const WindowNode& node, const std::vector<Rigid3d>& cams_from_rig,
             double ray_inverse_sigma, const SlidingWindowOptions& options, ceres::LossFunction* ray_loss,
             double* rotation, double* translation,
             std::vector<ceres::ResidualBlockId>* ids = nullptr, double* delay_offset = nullptr) {
  if (node.observations.empty()) return;
  // A timed node's rays are one block with its delay offset (TimedRaysCost), in either layout.
  if (options.one_block_per_node || ray_loss == nullptr || node.exposure.timed()) {
    std::vector<RayResidual> rays;
    rays.reserve(node.observations.size());
    for (const RayObservation& observation : node.observations)
      rays.emplace_back(cams_from_rig[observation.camera], observation.ray_in_cam,
                        observation.point_in_world, ray_inverse_sigma);
    const double loss_scale = options.ray_loss_scale;
    ceres::ResidualBlockId id;
    if (node.exposure.timed()) {
      RIGLOC_ASSERT(delay_offset != nullptr);
      id = problem->AddResidualBlock(new TimedRaysCost(std::move(rays), loss_scale, node.exposure.twist.angular_velocity,
                                                       node.exposure.twist.velocity),
                                     nullptr, rotation, translation, delay_offset);
      problem->AddResidualBlock(new ceres::AutoDiffCostFunction<ScalarPriorResidual, 1, 1>(
                                    new ScalarPriorResidual(0, node.exposure.delay_sigma_s)),
                                nullptr, delay_offset);
    } else {
      id = problem->AddResidualBlock(new RobustRaysCost(std::move(rays), loss_scale), nullptr, rotation,
                                     translation);
    }
    if (ids) ids->push_back(id);
    return;
  }
  for (const RayObservation& observation : node.observations) {
    const ceres::ResidualBlockId id = problem->AddResidualBlock(RayResidual::Create(cams_from_rig[observation.camera], observation.ray_in_cam,
                                                  observation.point_in_world, ray_inverse_sigma),
                              ray_loss, rotation, translation);
    if (ids) ids->push_back(id);
  }
}

// The VIO factor between `previous` and `node` (node.motion_from_previous), its sigmas floored
// (the translation's only with `translation_floor`).
void AddVioLink(ceres::Problem* problem, const WindowNode& previous, const WindowNode& node,
                const SlidingWindowOptions& options, bool translation_floor, double* rotation_previous,
                double* translation_previous, double* rotation, double* translation, double* scale,
                double* yaw_rate_bias) {
  const IntegratedMotion& motion = node.motion_from_previous;
  const double dt = node.timestamp - previous.timestamp;
  const double floor_t = translation_floor ? options.vio_sigma_translation_per_metre * motion.distance : 0.0;
  const double floor_r = options.vio_sigma_rotation_per_second * dt;
  const double sigma_t =
      std::sqrt(motion.sigma_translation * motion.sigma_translation + floor_t * floor_t + 1e-8);
  const double sigma_r =
      std::sqrt(motion.sigma_rotation * motion.sigma_rotation + floor_r * floor_r + 1e-10);
  problem->AddResidualBlock(
      new ceres::AutoDiffCostFunction<RelativePoseResidual, 6, 4, 3, 4, 3, 1, 1>(
          new RelativePoseResidual(motion.start_from_end, dt, sigma_t, sigma_r)),
      nullptr, rotation_previous, translation_previous, rotation, translation, scale, yaw_rate_bias);
}

// The past on the oldest node: the marginal prior once there is one (it carries the scale's and
// bias' priors), else the scale's and bias' own priors.
void AddPriors(ceres::Problem* problem, const std::optional<MarginalPrior>& prior,
               const SlidingWindowOptions& options, double* rotation, double* translation,
               double* scale, double* yaw_rate_bias) {
  if (prior) {
    problem->AddResidualBlock(new ceres::AutoDiffCostFunction<MarginalPriorResidual, 8, 4, 3, 1, 1>(
                                  new MarginalPriorResidual(*prior)),
                              nullptr, rotation, translation, scale, yaw_rate_bias);
    return;
  }
  problem->AddResidualBlock(new ceres::AutoDiffCostFunction<ScalarPriorResidual, 1, 1>(
                                new ScalarPriorResidual(1, options.vio_scale_sigma)),
                            nullptr, scale);
  problem->AddResidualBlock(new ceres::AutoDiffCostFunction<ScalarPriorResidual, 1, 1>(
                                new ScalarPriorResidual(0, options.yaw_rate_bias_sigma)),
                            nullptr, yaw_rate_bias);
}

// The marginal covariance of `wanted` (tangent sizes 3, 3, 1, 1: the newest node's rotation and
// translation, the scale, the bias; nullptr for one that is not estimated) from the problem's
// Jacobian at its current values over the estimated `blocks` (which include the wanted ones).
// The rays' information is scaled by their measured residuals (as a localization's covariance
// is, core/pose/pose_uncertainty.h): ray_sigma_px is the solve's robust weight, not a measured
// noise. `ray_blocks`: the rays' residual blocks; `nodes`: the nodes they belong to. Over 80
// lines: one sequence (per-block Jacobians, the residual scale, the information matrix, its
// Schur complement onto the wanted blocks, the tangent conversion) on shared matrices.
std::optional<StateCovariance> MarginalCovariance(ceres::Problem* problem,
                                                  const std::vector<double*>& blocks,
                                                  const std::vector<ceres::ResidualBlockId>& ray_blocks,
                                                  size_t nodes, const std::array<double*, 4>& wanted,
                                                  const Rigid3d& newest_rig_from_world) {
  // Columns of the estimated blocks in the normal matrix (tangent sizes).
  std::map<const double*, int> column;
  int num_cols = 0;
  for (double* block : blocks) {
    column[block] = num_cols;
    num_cols += problem->ParameterBlockTangentSize(block);
  }
  // J^T J of the rays and of the other factors, one residual block at a time (Ceres' whole-
  // problem Evaluate builds its program each call: 2.5 ms for a full window, against the
  // solve's 1.8 ms).
  Eigen::MatrixXd ray_information = Eigen::MatrixXd::Zero(num_cols, num_cols);
  Eigen::MatrixXd other_information = Eigen::MatrixXd::Zero(num_cols, num_cols);
  const std::set<ceres::ResidualBlockId> rays_set(ray_blocks.begin(), ray_blocks.end());
  std::vector<ceres::ResidualBlockId> all;
  problem->GetResidualBlocks(&all);
  double squared = 0;
  size_t ray_residuals = 0;
  std::vector<double*> parameters;
  std::vector<double> residuals;
  std::vector<std::vector<double>> jacobians;
  std::vector<double*> jacobian_pointers;
  using RowMajor = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  for (const ceres::ResidualBlockId id : all) {
    problem->GetParameterBlocksForResidualBlock(id, &parameters);
    const int m = problem->GetCostFunctionForResidualBlock(id)->num_residuals();
    residuals.resize(m);
    jacobians.resize(parameters.size());
    jacobian_pointers.assign(parameters.size(), nullptr);
    for (size_t k = 0; k < parameters.size(); ++k) {
      if (!column.count(parameters[k])) continue;  // held constant
      jacobians[k].assign(static_cast<size_t>(m) * problem->ParameterBlockTangentSize(parameters[k]), 0.0);
      jacobian_pointers[k] = jacobians[k].data();
    }
    double cost = 0;
    if (!problem->EvaluateResidualBlock(id, /*apply_loss_function=*/true, &cost, residuals.data(),
                                        jacobian_pointers.data()))
      return std::nullopt;
    const bool ray = rays_set.count(id) > 0;
    if (ray) {
      for (const double r : residuals) squared += r * r;
      ray_residuals += m;
    }
    Eigen::MatrixXd& information = ray ? ray_information : other_information;
    for (size_t a = 0; a < parameters.size(); ++a) {
      if (!jacobian_pointers[a]) continue;
      const int size_a = problem->ParameterBlockTangentSize(parameters[a]);
      const Eigen::Map<const RowMajor> j_a(jacobian_pointers[a], m, size_a);
      for (size_t b = 0; b < parameters.size(); ++b) {
        if (!jacobian_pointers[b]) continue;
        const int size_b = problem->ParameterBlockTangentSize(parameters[b]);
        const Eigen::Map<const RowMajor> j_b(jacobian_pointers[b], m, size_b);
        information.block(column[parameters[a]], column[parameters[b]], size_a, size_b) +=
            j_a.transpose() * j_b;
      }
    }
  }
  // Three residuals per ray with two degrees of freedom; six parameters per node.
  const double rays = ray_residuals / 3.0;
  const double dof = 2 * rays - 6.0 * nodes;
  const double variance_factor = dof > 0 ? std::clamp(squared / dof, 1e-4, 1e4) : 1.0;
  const Eigen::MatrixXd information = ray_information / variance_factor + other_information;
  const Eigen::LDLT<Eigen::MatrixXd> ldlt(information);
  if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().minCoeff() > 1e-12 * ldlt.vectorD().maxCoeff()))
    return std::nullopt;
  // Columns of the wanted tangent entries: [w (3); dt (3); s; b].
  std::vector<int> columns(8, -1);
  const int sizes[4] = {3, 3, 1, 1}, first[4] = {0, 3, 6, 7};
  for (int w = 0; w < 4; ++w) {
    if (wanted[w] == nullptr) continue;
    const auto it = column.find(wanted[w]);
    if (it == column.end()) continue;
    for (int i = 0; i < sizes[w]; ++i) columns[first[w] + i] = it->second + i;
  }
  if (columns[0] < 0 || columns[3] < 0) return std::nullopt;
  Eigen::MatrixXd unit = Eigen::MatrixXd::Zero(num_cols, 8);
  for (int i = 0; i < 8; ++i)
    if (columns[i] >= 0) unit(columns[i], i) = 1;
  const Eigen::MatrixXd solved = ldlt.solve(unit);
  StateCovariance tangent = StateCovariance::Zero();
  for (int i = 0; i < 8; ++i)
    for (int j = 0; j < 8; ++j)
      if (columns[i] >= 0 && columns[j] >= 0) tangent(i, j) = solved(columns[i], j);
  // Ceres' quaternion tangent d is half the rotation vector (Plus(q, d) = [cos|d|, sin|d| d/|d|]
  // q turns by 2|d|): w = 2 d. Then [w; dt] of rig_from_world to [dtheta; dp] of
  // world_from_rig; s and b unchanged.
  StateCovariance to_state = StateCovariance::Identity();
  Matrix6d half_to_full = Matrix6d::Identity();
  half_to_full.topLeftCorner<3, 3>() *= 2;
  to_state.topLeftCorner<6, 6>() =
      RightPerturbationFromRigFromWorldTangent(newest_rig_from_world) * half_to_full;
  const StateCovariance unsymmetric = to_state * tangent * to_state.transpose();
  const StateCovariance covariance = 0.5 * (unsymmetric + unsymmetric.transpose());
  if (!covariance.allFinite()) return std::nullopt;
  return covariance;
}

}  // namespace

SlidingWindow::SlidingWindow(const RigCalibration& rig, SlidingWindowOptions options)
    : options_(options) {
  std::string error;
  RIGLOC_CHECK_INPUT(options_.IsValid(&error), "sliding window options: ", error);
  rig.Check("sliding window rig");
  double focal = 0;
  for (const RigCamera& camera : rig.cameras) {
    cams_from_rig_.push_back(camera.cam_from_rig);
    focal += camera.camera.MeanFocalLength();
  }
  focal /= rig.cameras.size();
  ray_inverse_sigma_ = focal / options_.ray_sigma_px;
}

void SlidingWindow::AddNode(double timestamp, const Rigid3d& rig_from_world,
                            std::vector<RayObservation> observations,
                            const IntegratedMotion& motion_from_previous, const NodeExposure& exposure) {
  RIGLOC_ASSERT(std::isfinite(exposure.delay_sigma_s) && exposure.delay_sigma_s >= 0);
  for (const RayObservation& observation : observations)
    RIGLOC_ASSERT(observation.camera < cams_from_rig_.size());
  const size_t limit = options_.max_observations_per_node;
  if (observations.size() > limit) {
    std::vector<RayObservation> kept;
    kept.reserve(limit);
    for (size_t k = 0; k < limit; ++k) kept.push_back(observations[k * observations.size() / limit]);
    observations = std::move(kept);
  }
  WindowNode node;
  node.timestamp = timestamp;
  node.rig_from_world = rig_from_world;
  node.observations = std::move(observations);
  node.motion_from_previous = motion_from_previous;
  node.exposure = exposure;
  nodes_.push_back(std::move(node));
  newest_covariance_.reset();
  if (nodes_.size() > static_cast<size_t>(options_.window_size)) {
    if (options_.marginalize_oldest) MarginalizeOldest();
    nodes_.pop_front();
    if (!options_.marginalize_oldest) nodes_.front().fixed = true;
  }
}

void SlidingWindow::Clear() {
  nodes_.clear();
  newest_covariance_.reset();
  vio_scale_ = 1;
  yaw_rate_bias_ = 0;
  prior_.reset();
}

SlidingWindowState SlidingWindow::State() const {
  return SlidingWindowState{nodes_, vio_scale_, yaw_rate_bias_, prior_, newest_covariance_};
}

void SlidingWindow::Restore(SlidingWindowState state) {
  RIGLOC_CHECK_INPUT(state.nodes.size() <= static_cast<size_t>(options_.window_size), "window: ",
                     state.nodes.size(), " nodes, more than window_size = ", options_.window_size);
  RIGLOC_CHECK_INPUT(std::isfinite(state.vio_scale) && state.vio_scale > 0 && std::isfinite(state.yaw_rate_bias),
                     "window: VIO scale ", state.vio_scale, " or yaw-rate bias ", state.yaw_rate_bias,
                     " is not finite (or the scale not positive)");
  for (size_t k = 0; k < state.nodes.size(); ++k) {
    const WindowNode& node = state.nodes[k];
    RIGLOC_CHECK_INPUT(std::isfinite(node.timestamp) && IsFiniteTransform(node.rig_from_world) &&
                           IsFiniteTransform(node.motion_from_previous.start_from_end),
                       "window: node ", k, " has a non-finite timestamp or pose");
    RIGLOC_CHECK_INPUT(std::isfinite(node.exposure.delay_sigma_s) && node.exposure.delay_sigma_s >= 0 &&
                           node.exposure.delay_sigma_s <= 1 && node.exposure.twist.velocity.allFinite() &&
                           node.exposure.twist.angular_velocity.allFinite() && std::isfinite(node.delay_offset_s),
                       "window: node ", k, " has a bad exposure timing (delay sigma ", node.exposure.delay_sigma_s,
                       " s, offset ", node.delay_offset_s, " s)");
    RIGLOC_CHECK_INPUT(k == 0 || node.timestamp > state.nodes[k - 1].timestamp, "window: node ", k,
                       " (t=", node.timestamp, ") is not after the node before it");
    for (const RayObservation& observation : node.observations)
      RIGLOC_CHECK_INPUT(observation.camera < cams_from_rig_.size() && observation.ray_in_cam.allFinite() &&
                             observation.point_in_world.allFinite(),
                         "window: node ", k, " has an observation through camera ", observation.camera,
                         " of a rig of ", cams_from_rig_.size(), " or a non-finite ray or point");
  }
  if (state.prior)
    RIGLOC_CHECK_INPUT(state.prior->sqrt_information.allFinite() && state.prior->offset.allFinite() &&
                           state.prior->translation_lin.allFinite() && state.prior->rotation_lin.coeffs().allFinite(),
                       "window: the marginal prior is not finite");
  if (state.newest_covariance)
    RIGLOC_CHECK_INPUT(state.newest_covariance->allFinite(), "window: the newest covariance is not finite");
  nodes_ = std::move(state.nodes);
  vio_scale_ = state.vio_scale;
  yaw_rate_bias_ = state.yaw_rate_bias;
  prior_ = std::move(state.prior);
  newest_covariance_ = std::move(state.newest_covariance);
}

Rigid3d CorrectedVio(const Rigid3d& start_from_end, double dt, double scale, double yaw_rate_bias) {
  Eigen::Quaterniond rotation;
  Eigen::Vector3d translation;
  CorrectVioMotion<double>(start_from_end.rotation, start_from_end.translation, scale,
                           yaw_rate_bias, dt, &rotation, &translation);
  return Rigid3d(rotation, translation);
}

Rigid3d SlidingWindow::CorrectVio(const Rigid3d& start_from_end, double dt) const {
  return CorrectedVio(start_from_end, dt, vio_scale_, yaw_rate_bias_);
}

// Over 80 lines: the oldest node's linearization (its rays, its VIO link and the old prior) and
// the Schur complement onto what stays, on shared matrices in one pass.
void SlidingWindow::MarginalizeOldest() {
  RIGLOC_ASSERT(nodes_.size() >= 2);
  const WindowNode& oldest = nodes_[0];
  const WindowNode& next = nodes_[1];
  // The factors that leave with the oldest node, linearized at the current estimates.
  ceres::Problem::Options problem_options;
  problem_options.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  ceres::Problem problem(problem_options);
  ceres::EigenQuaternionManifold quaternion_manifold;
  Eigen::Quaterniond q0 = oldest.rig_from_world.rotation, q1 = next.rig_from_world.rotation;
  Eigen::Vector3d t0 = oldest.rig_from_world.translation, t1 = next.rig_from_world.translation;
  double scale = vio_scale_, bias = yaw_rate_bias_;
  problem.AddParameterBlock(q0.coeffs().data(), 4, &quaternion_manifold);
  problem.AddParameterBlock(t0.data(), 3);
  problem.AddParameterBlock(q1.coeffs().data(), 4, &quaternion_manifold);
  problem.AddParameterBlock(t1.data(), 3);
  problem.AddParameterBlock(&scale, 1);
  problem.AddParameterBlock(&bias, 1);
  // A timed node's delay offset leaves with it (its rays and its prior are all that touch it).
  double offset = oldest.delay_offset_s;
  const bool timed = oldest.exposure.timed();
  if (timed) problem.AddParameterBlock(&offset, 1);
  AddRays(&problem, oldest, cams_from_rig_, ray_inverse_sigma_, options_, nullptr, q0.coeffs().data(),
          t0.data(), nullptr, &offset);
  AddVioLink(&problem, oldest, next, options_, options_.translation_floor_in_covariance, q0.coeffs().data(),
             t0.data(), q1.coeffs().data(), t1.data(), &scale, &bias);
  AddPriors(&problem, prior_, options_, q0.coeffs().data(), t0.data(), &scale, &bias);
  ceres::Problem::EvaluateOptions evaluate;
  evaluate.parameter_blocks = {q0.coeffs().data(), t0.data()};
  if (timed) evaluate.parameter_blocks.push_back(&offset);
  for (double* block : {q1.coeffs().data(), t1.data(), &scale, &bias}) evaluate.parameter_blocks.push_back(block);
  evaluate.num_threads = 1;
  std::vector<double> residuals;
  ceres::CRSMatrix crs;
  if (!problem.Evaluate(evaluate, nullptr, &residuals, nullptr, &crs)) {
    prior_.reset();  // the next node then has no prior: the window loses the past, not the present
    return;
  }
  // Tangent columns: q0 (3), t0 (3), [offset (1)], then what stays: q1 (3), t1 (3), scale (1),
  // yaw-rate bias (1).
  const int m = timed ? 7 : 6;
  RIGLOC_ASSERT(crs.num_cols == m + 8 && crs.num_rows == static_cast<int>(residuals.size()));
  Eigen::MatrixXd jacobian = Eigen::MatrixXd::Zero(crs.num_rows, crs.num_cols);
  for (int row = 0; row < crs.num_rows; ++row)
    for (int k = crs.rows[row]; k < crs.rows[row + 1]; ++k) jacobian(row, crs.cols[k]) = crs.values[k];
  // Conditioned on what is not estimated.
  if (!options_.estimate_vio_scale) jacobian.col(m + 6).setZero();
  if (!options_.estimate_yaw_rate_bias) jacobian.col(m + 7).setZero();
  const Eigen::Map<const Eigen::VectorXd> r(residuals.data(), static_cast<Eigen::Index>(residuals.size()));
  const Eigen::MatrixXd h = jacobian.transpose() * jacobian;
  const Eigen::VectorXd b = jacobian.transpose() * r;
  // Schur complement onto (q1, t1, scale, bias).
  const Eigen::MatrixXd h_mm = h.topLeftCorner(m, m);
  const Eigen::LDLT<Eigen::MatrixXd> h_mm_ldlt(
      h_mm + 1e-12 * h_mm.diagonal().cwiseAbs().maxCoeff() * Eigen::MatrixXd::Identity(m, m));
  const Eigen::MatrixXd h_km = h.bottomLeftCorner(8, m);
  Eigen::Matrix<double, 8, 8> h_marginal =
      h.bottomRightCorner<8, 8>() - h_km * h_mm_ldlt.solve(h_km.transpose());
  Eigen::Matrix<double, 8, 1> b_marginal = b.tail<8>() - h_km * h_mm_ldlt.solve(b.head(m));
  // The scale and the bias walk while the window moves on: the variance of each grows by
  // walk^2 dt (Woodbury on the information, H' = (H^-1 + v e e^T)^-1 = H - k H e e^T H with
  // k = 1 / (1/v + e^T H e); the mean is kept, so b' = H' H^-1 b = b - k H e (e^T b)). Without
  // it a session of hours would freeze both at their early estimates.
  const double dt = std::max(0.0, next.timestamp - oldest.timestamp);
  const struct { int index; bool estimated; double walk; } walks[] = {
      {6, options_.estimate_vio_scale, options_.vio_scale_walk},
      {7, options_.estimate_yaw_rate_bias, options_.yaw_rate_bias_walk}};
  for (const auto& walk : walks) {
    const double variance = walk.walk * walk.walk * dt;
    if (!walk.estimated || !(variance > 0)) continue;
    const Eigen::Matrix<double, 8, 1> h_e = h_marginal.col(walk.index);
    const double k = 1 / (1 / variance + h_e[walk.index]);
    b_marginal -= k * h_e * b_marginal[walk.index];
    h_marginal -= k * h_e * h_e.transpose();
  }
  // A square root of the marginal information: H = V diag(l) V^T -> rows sqrt(l_i) v_i^T, and
  // offsets v_i^T b / sqrt(l_i), so that |S d + o|^2 = d^T H d + 2 b^T d + const. Directions
  // without information (l_i ~ 0) get no row.
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 8, 8>> eigen(
      0.5 * (h_marginal + h_marginal.transpose()));
  if (eigen.info() != Eigen::Success || !eigen.eigenvalues().allFinite() ||
      !b_marginal.allFinite()) {
    prior_.reset();
    return;
  }
  MarginalPrior prior;
  prior.rotation_lin = q1;
  prior.translation_lin = t1;
  prior.scale_lin = scale;
  prior.yaw_rate_bias_lin = bias;
  const double largest = eigen.eigenvalues().maxCoeff();
  for (int k = 0; k < 8; ++k) {
    const double l = eigen.eigenvalues()[k];
    if (!(l > 1e-10 * largest)) continue;
    const Eigen::Matrix<double, 8, 1> v = eigen.eigenvectors().col(k);
    prior.sqrt_information.row(k) = std::sqrt(l) * v.transpose();
    prior.offset[k] = v.dot(b_marginal) / std::sqrt(l);
  }
  prior_ = prior;
}

// Over 80 lines: the window's Ceres problem built in one place (parameter blocks and their
// manifolds, VIO links, ray blocks per node, the marginal prior, the priors on scale and bias),
// solved, and the covariance asked of the same problem; the blocks' pointers tie the steps.
WindowSolveSummary SlidingWindow::Optimize() {
  WindowSolveSummary summary;
  if (nodes_.empty()) return summary;
  const Timer timer;
  ceres::Problem::Options problem_options;
  problem_options.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  problem_options.loss_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  ceres::Problem problem(problem_options);
  ceres::CauchyLoss ray_loss(options_.ray_loss_scale);  // one for all ray factors
  ceres::EigenQuaternionManifold quaternion_manifold;
  std::vector<Eigen::Quaterniond> rotations(nodes_.size());
  std::vector<Eigen::Vector3d> translations(nodes_.size());
  std::vector<ceres::ResidualBlockId> ray_blocks;
  double scale = vio_scale_, bias = yaw_rate_bias_;
  std::vector<double> offsets(nodes_.size());  // the timed nodes' delay offsets
  for (size_t k = 0; k < nodes_.size(); ++k) {
    rotations[k] = nodes_[k].rig_from_world.rotation;
    translations[k] = nodes_[k].rig_from_world.translation;
    offsets[k] = nodes_[k].delay_offset_s;
  }
  // The window's factors over rotations, translations, scale and bias; `robust`: the rays under
  // their Cauchy loss (the solve), else plain least squares (the covariance: the rays are a
  // localization's inliers, and the loss would bias the residuals' scale) and the VIO links
  // without their translation floor (translation_floor_in_covariance).
  auto build = [&](ceres::Problem* problem, bool robust, std::vector<ceres::ResidualBlockId>* rays) {
    SlidingWindowOptions ray_options = options_;
    if (!robust) ray_options.ray_loss_scale = 1e6;  // rho(s) = s to 1e-12
    for (size_t k = 0; k < nodes_.size(); ++k) {
      problem->AddParameterBlock(rotations[k].coeffs().data(), 4, &quaternion_manifold);
      problem->AddParameterBlock(translations[k].data(), 3);
      AddRays(problem, nodes_[k], cams_from_rig_, ray_inverse_sigma_, ray_options,
              robust ? &ray_loss : nullptr, rotations[k].coeffs().data(), translations[k].data(), rays,
              &offsets[k]);
      if (k > 0)
        AddVioLink(problem, nodes_[k - 1], nodes_[k], options_,
                   robust || options_.translation_floor_in_covariance, rotations[k - 1].coeffs().data(),
                   translations[k - 1].data(), rotations[k].coeffs().data(), translations[k].data(),
                   &scale, &bias);
      if (nodes_[k].fixed) {
        problem->SetParameterBlockConstant(rotations[k].coeffs().data());
        problem->SetParameterBlockConstant(translations[k].data());
        if (problem->HasParameterBlock(&offsets[k])) problem->SetParameterBlockConstant(&offsets[k]);
      }
    }
    if (prior_ || nodes_.size() > 1)
      AddPriors(problem, prior_, options_, rotations[0].coeffs().data(), translations[0].data(),
                &scale, &bias);
    if (problem->HasParameterBlock(&scale) && !options_.estimate_vio_scale)
      problem->SetParameterBlockConstant(&scale);
    if (problem->HasParameterBlock(&bias) && !options_.estimate_yaw_rate_bias)
      problem->SetParameterBlockConstant(&bias);
  };
  build(&problem, /*robust=*/true, nullptr);
  ceres::Solver::Options solver_options;
  // Each ray factor touches one node (7 of the ~70 parameters): the dense normal equations
  // spent most of the solve multiplying zeros (7.0 -> 3.2 ms median on overcast, 15.0 -> 4.3 ms
  // on sunny with the analytic ray Jacobian, docs/BENCHMARKS.md). Dense only where Ceres was
  // built without a sparse library (Debian's has SuiteSparse and Eigen's).
  static const bool kSparse =
      ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::SUITE_SPARSE) ||
      ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::EIGEN_SPARSE);
  solver_options.linear_solver_type =
      kSparse ? ceres::SPARSE_NORMAL_CHOLESKY : ceres::DENSE_NORMAL_CHOLESKY;
  solver_options.max_num_iterations = options_.max_iterations;
  solver_options.num_threads = 1;
  solver_options.logging_type = ceres::SILENT;
  ceres::Solver::Summary solver_summary;
  ceres::Solve(solver_options, &problem, &solver_summary);
  summary.iterations = static_cast<int>(solver_summary.iterations.size());
  summary.initial_cost = solver_summary.initial_cost;
  summary.final_cost = solver_summary.final_cost;
  bool finite = std::isfinite(scale) && std::isfinite(bias);
  for (size_t k = 0; k < nodes_.size(); ++k)
    finite = finite && rotations[k].coeffs().allFinite() && translations[k].allFinite() &&
             std::isfinite(offsets[k]);
  summary.usable = solver_summary.IsSolutionUsable() && finite;
  newest_covariance_.reset();
  if (summary.usable) {
    for (size_t k = 0; k < nodes_.size(); ++k) {
      nodes_[k].rig_from_world = Rigid3d(rotations[k].normalized(), translations[k]);
      nodes_[k].delay_offset_s = offsets[k];
    }
    if (problem.HasParameterBlock(&scale)) vio_scale_ = scale;
    if (problem.HasParameterBlock(&bias)) yaw_rate_bias_ = bias;
    // The estimated blocks, in order, for the newest node's marginal covariance.
    std::vector<double*> blocks;
    for (size_t k = 0; k < nodes_.size(); ++k) {
      if (nodes_[k].fixed) continue;
      blocks.push_back(rotations[k].coeffs().data());
      blocks.push_back(translations[k].data());
      if (nodes_[k].exposure.timed()) blocks.push_back(&offsets[k]);
    }
    const bool scale_estimated = problem.HasParameterBlock(&scale) && options_.estimate_vio_scale;
    const bool bias_estimated = problem.HasParameterBlock(&bias) && options_.estimate_yaw_rate_bias;
    if (scale_estimated) blocks.push_back(&scale);
    if (bias_estimated) blocks.push_back(&bias);
    ceres::Problem covariance_problem(problem_options);
    if (options_.compute_covariance) build(&covariance_problem, /*robust=*/false, &ray_blocks);
    if (options_.compute_covariance && !nodes_.back().fixed)
      newest_covariance_ = MarginalCovariance(
          &covariance_problem, blocks, ray_blocks, nodes_.size(),
          {rotations.back().coeffs().data(), translations.back().data(),
           scale_estimated ? &scale : nullptr, bias_estimated ? &bias : nullptr},
          nodes_.back().rig_from_world);
    // The window holds the scale and the bias constant over its span, so its estimates are
    // their averages there; at the newest node they have walked away from that average, by a
    // variance of walk^2 span / 3 for a random walk. Poses propagated beyond the node take it.
    if (newest_covariance_) {
      const double span = std::max(0.0, nodes_.back().timestamp - nodes_.front().timestamp);
      if (scale_estimated) (*newest_covariance_)(6, 6) += std::pow(options_.vio_scale_walk, 2) * span / 3;
      if (bias_estimated) (*newest_covariance_)(7, 7) += std::pow(options_.yaw_rate_bias_walk, 2) * span / 3;
    }
  }
  summary.time_ms = timer.ElapsedMs();
  return summary;
}

}  // namespace rigloc
