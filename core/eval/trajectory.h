// Trajectory metrics for the fusion (Geppert et al. 2019, Fig. 4): ATE as the horizontal RMSE of
// positions against ground truth in the map frame (no alignment: the map frame is absolute), and
// RPE over a fixed time delta (translation and rotation of the relative motion). Also the
// VIO-only trajectory, integrated from the true start, to show its drift.
#pragma once

#include <string>
#include <vector>

#include "core/io/query_format.h"
#include "core/io/tum.h"

namespace rigloc {

struct TrajectoryMetrics {
  std::string name;
  size_t num_poses = 0;
  size_t num_matched = 0;        // poses with ground truth at their timestamp
  double ate_rmse_m = 0;         // horizontal
  double ate_median_m = 0;
  double ate_max_m = 0;
  double ate_first_quarter_m = 0;  // RMSE over the first / last quarter of the run (growth)
  double ate_last_quarter_m = 0;
  double rpe_delta_s = 1;
  size_t rpe_pairs = 0;
  double rpe_translation_rmse_m = 0;
  double rpe_rotation_rmse_deg = 0;
  std::vector<std::pair<double, double>> errors;  // (timestamp, horizontal error)
};

// `ground_truth` sorted by time; estimates are paired with the ground truth pose nearest in time
// within `tolerance` seconds.
TrajectoryMetrics EvaluateTrajectory(const std::string& name,
                                     const std::vector<StampedPose>& ground_truth,
                                     const std::vector<StampedPose>& estimates,
                                     double rpe_delta_s = 1.0, double tolerance = 1e-3);

// world_from_rig at the start, composed with every motion: one pose per motion end.
std::vector<StampedPose> IntegrateVio(const StampedPose& start, const std::vector<VioMotion>& vio);

std::string FormatTrajectoryTable(const std::vector<TrajectoryMetrics>& metrics);

// The smallest horizontal ATE a causal fusion can reach over its camera-rate poses, when the
// position is a random walk driven by the VIO's white noise (`vio_step_sigma_m` per VIO step
// and axis) and a localization with independent errors (horizontal RMSE `localization_ate_m`)
// arrives every `steps_per_localization` steps: the steady-state Kalman filter of that model,
// its variance right after a localization P = (P + k s^2) r / (P + k s^2 + r), averaged with
// the j s^2 (j < k) the VIO adds until the next. A scale error, a bias, rotation noise and
// correlated localization errors only add to it. Throws InputError unless the noise and the
// ATE are > 0 and the steps >= 1.
double CausalFusionAteBound(double vio_step_sigma_m, double localization_ate_m,
                            double steps_per_localization);

struct PlottedTrajectory {
  const TrajectoryMetrics* metrics;
  const std::vector<StampedPose>* poses;
  bool as_points;  // dots (localizations) instead of a line
};
// Top view of the trajectories over the ground truth, and their horizontal errors over time
// (PNG and SVG).
void PlotTrajectories(const std::string& path_without_extension, const std::string& title,
                      const std::vector<StampedPose>& ground_truth,
                      const std::vector<PlottedTrajectory>& trajectories);

}  // namespace rigloc
