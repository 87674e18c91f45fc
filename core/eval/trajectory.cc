#include "core/eval/trajectory.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <sstream>

#include "core/eval/canvas.h"
#include "core/eval/evaluation.h"
#include "core/io/binary_io.h"
#include "core/util/error.h"

namespace rigloc {
namespace {

// Index of the ground-truth pose nearest to t within tolerance, or -1.
long Nearest(const std::vector<StampedPose>& ground_truth, double t, double tolerance) {
  auto it = std::lower_bound(ground_truth.begin(), ground_truth.end(), t,
                             [](const StampedPose& pose, double value) { return pose.timestamp < value; });
  long best = -1;
  double best_dt = tolerance;
  for (auto candidate : {it, it == ground_truth.begin() ? it : it - 1}) {
    if (candidate == ground_truth.end()) continue;
    const double dt = std::abs(candidate->timestamp - t);
    if (dt <= best_dt) best_dt = dt, best = candidate - ground_truth.begin();
  }
  return best;
}

double Rmse(const std::vector<double>& values) {
  if (values.empty()) return 0;
  double sum = 0;
  for (double v : values) sum += v * v;
  return std::sqrt(sum / values.size());
}

}  // namespace

TrajectoryMetrics EvaluateTrajectory(const std::string& name,
                                     const std::vector<StampedPose>& ground_truth,
                                     const std::vector<StampedPose>& estimates,
                                     double rpe_delta_s, double tolerance) {
  TrajectoryMetrics metrics;
  metrics.name = name;
  metrics.num_poses = estimates.size();
  metrics.rpe_delta_s = rpe_delta_s;
  std::vector<StampedPose> sorted = estimates;
  std::sort(sorted.begin(), sorted.end(),
            [](const auto& a, const auto& b) { return a.timestamp < b.timestamp; });
  std::vector<long> match(sorted.size());
  std::vector<double> errors;
  for (size_t i = 0; i < sorted.size(); ++i) {
    match[i] = Nearest(ground_truth, sorted[i].timestamp, tolerance);
    if (match[i] < 0) continue;
    const double error = (sorted[i].world_from_rig.translation -
                          ground_truth[match[i]].world_from_rig.translation)
                             .head<2>()
                             .norm();
    errors.push_back(error);
    metrics.errors.push_back({sorted[i].timestamp, error});
  }
  metrics.num_matched = errors.size();
  if (errors.empty()) return metrics;
  metrics.ate_rmse_m = Rmse(errors);
  metrics.ate_median_m = Percentile(errors, 0.5);
  metrics.ate_max_m = *std::max_element(errors.begin(), errors.end());
  const size_t quarter = std::max<size_t>(1, errors.size() / 4);
  metrics.ate_first_quarter_m = Rmse({errors.begin(), errors.begin() + quarter});
  metrics.ate_last_quarter_m = Rmse({errors.end() - quarter, errors.end()});
  // RPE: pairs (i, j) with t_j - t_i within 10 % of the delta.
  std::vector<double> translation_errors, rotation_errors;
  size_t j = 0;
  for (size_t i = 0; i < sorted.size(); ++i) {
    if (match[i] < 0) continue;
    const double target = sorted[i].timestamp + rpe_delta_s;
    while (j < sorted.size() && sorted[j].timestamp < target - 0.1 * rpe_delta_s) ++j;
    if (j >= sorted.size()) break;
    if (match[j] < 0 || sorted[j].timestamp > target + 0.1 * rpe_delta_s) continue;
    const Rigid3d estimated = sorted[i].world_from_rig.Inverse() * sorted[j].world_from_rig;
    const Rigid3d truth = ground_truth[match[i]].world_from_rig.Inverse() *
                          ground_truth[match[j]].world_from_rig;
    const Rigid3d error = truth.Inverse() * estimated;
    translation_errors.push_back(error.translation.norm());
    rotation_errors.push_back(RotationAngle(error.rotation, Eigen::Quaterniond::Identity()) * 180 / M_PI);
  }
  metrics.rpe_pairs = translation_errors.size();
  metrics.rpe_translation_rmse_m = Rmse(translation_errors);
  metrics.rpe_rotation_rmse_deg = Rmse(rotation_errors);
  return metrics;
}

std::vector<StampedPose> IntegrateVio(const StampedPose& start, const std::vector<VioMotion>& vio) {
  std::vector<StampedPose> poses;
  poses.reserve(vio.size() + 1);
  poses.push_back(start);
  Rigid3d world_from_rig = start.world_from_rig;
  for (const VioMotion& motion : vio) {
    if (motion.timestamp_curr <= start.timestamp) continue;
    world_from_rig = world_from_rig * motion.prev_rig_from_curr_rig;
    poses.push_back({motion.timestamp_curr, world_from_rig});
  }
  return poses;
}

std::string FormatTrajectoryTable(const std::vector<TrajectoryMetrics>& metrics) {
  std::ostringstream out;
  char line[512];
  std::snprintf(line, sizeof(line), "%-14s %7s %7s %9s %9s %9s %9s %9s %10s %10s\n", "trajectory",
                "poses", "matched", "ATE[m]", "median", "max", "1st 1/4", "last 1/4",
                "RPE t[m]", "RPE r[deg]");
  out << line;
  for (const auto& m : metrics) {
    std::snprintf(line, sizeof(line),
                  "%-14s %7zu %7zu %9.3f %9.3f %9.3f %9.3f %9.3f %10.3f %10.3f\n", m.name.c_str(),
                  m.num_poses, m.num_matched, m.ate_rmse_m, m.ate_median_m, m.ate_max_m,
                  m.ate_first_quarter_m, m.ate_last_quarter_m, m.rpe_translation_rmse_m,
                  m.rpe_rotation_rmse_deg);
    out << line;
  }
  if (!metrics.empty())
    out << "ATE: horizontal RMSE vs ground truth; RPE over " << metrics.front().rpe_delta_s
        << " s\n";
  return out.str();
}

namespace {

// The top view's frame: the ground truth's extent plus a margin, 1000 pixels wide.
struct TopView {
  double min_x = -1, max_x = 1, min_y = -1, max_y = 1, scale = 1;
  int width = 1000, height = 200, top = 60;
  TopView(const std::vector<StampedPose>& ground_truth, int top_margin) : top(top_margin) {
    if (!ground_truth.empty()) {
      min_x = min_y = std::numeric_limits<double>::max();
      max_x = max_y = -min_x;
    }
    for (const auto& pose : ground_truth) {
      const Eigen::Vector3d& p = pose.world_from_rig.translation;
      min_x = std::min(min_x, p.x()), max_x = std::max(max_x, p.x());
      min_y = std::min(min_y, p.y()), max_y = std::max(max_y, p.y());
    }
    const double margin = 0.08 * std::max({max_x - min_x, max_y - min_y, 1.0});
    min_x -= margin, max_x += margin, min_y -= margin, max_y += margin;
    scale = width / (max_x - min_x);
    height = std::max(200, static_cast<int>((max_y - min_y) * scale));
  }
  Point2 operator()(const Eigen::Vector3d& p) const {
    return {(p.x() - min_x) * scale, top + (max_y - p.y()) * scale};
  }
};

}  // namespace

void PlotTrajectories(const std::string& path_without_extension, const std::string& title,
                      const std::vector<StampedPose>& ground_truth,
                      const std::vector<PlottedTrajectory>& trajectories) {
  static const Rgb kColors[] = {Rgb::Hex(0x28a03c), Rgb::Hex(0x1e6ec8), Rgb::Hex(0xdc2828), Rgb::Hex(0xff9600)};
  const TopView to_px(ground_truth, 60);
  const int width = to_px.width, chart_height = 260;
  const int height = to_px.top + to_px.height + chart_height + 40;
  Canvas canvas(width, height);
  std::vector<Point2> points;
  for (const auto& pose : ground_truth) points.push_back(to_px(pose.world_from_rig.translation));
  canvas.Polyline(points, Rgb::Hex(0xa0a0a0), 4);
  // Error chart: horizontal error over time, clamped at the chart's range.
  double t_min = ground_truth.empty() ? 0 : ground_truth.front().timestamp;
  double t_max = ground_truth.empty() ? 1 : std::max(t_min + 1e-9, ground_truth.back().timestamp);
  // Errors on a log scale from 1 cm to 100 m, so that centimetres and VIO drift both show.
  const double log_min = -2, log_max = 2;
  const int chart_top = to_px.top + to_px.height + 20;
  auto to_chart = [&](double t, double e) {
    return Point2{40 + (t - t_min) / (t_max - t_min) * (width - 60),
                  chart_top + chart_height -
                      (std::clamp(std::log10(std::max(e, 1e-9)), log_min, log_max) - log_min) /
                          (log_max - log_min) * chart_height};
  };
  for (double e : {0.1, 1.0, 10.0}) {
    canvas.Line(to_chart(t_min, e), to_chart(t_max, e), Rgb::Hex(0xdcdcdc), 1);
    char tick[16];
    std::snprintf(tick, sizeof(tick), "%g", e);
    const Point2 at = to_chart(t_min, e);
    canvas.Text(tick, {at.x - 38, at.y + 4}, 11);
  }
  canvas.Rectangle(to_chart(t_min, 100), to_chart(t_max, 0.01), {}, 1);
  char label[256];
  std::snprintf(label, sizeof(label), "horizontal error [m], log scale 0.01 .. 100, over %.0f s", t_max - t_min);
  canvas.Text(label, {45, chart_top + 15.0}, 12.5);
  std::string legend = title + ":  grey truth";
  for (size_t k = 0; k < trajectories.size(); ++k) {
    const auto& trajectory = trajectories[k];
    const Rgb color = kColors[k % 4];
    points.clear();
    for (const auto& pose : *trajectory.poses) points.push_back(to_px(pose.world_from_rig.translation));
    std::vector<Point2> chart;
    for (const auto& [t, e] : trajectory.metrics->errors) chart.push_back(to_chart(t, e));
    if (trajectory.as_points) {
      for (const Point2& p : points) canvas.Dot(p, 3, color);
      for (const Point2& p : chart) canvas.Dot(p, 2, color);
    } else {
      canvas.Polyline(points, color, 2);
      canvas.Polyline(chart, color, 1);
    }
    char entry[128];
    std::snprintf(entry, sizeof(entry), ", %s (ATE %.2f m)", trajectory.metrics->name.c_str(),
                  trajectory.metrics->ate_rmse_m);
    legend += entry;
  }
  canvas.Text(legend, {10, 30}, 14);
  canvas.Write(path_without_extension);
}

double CausalFusionAteBound(double vio_step_sigma_m, double localization_ate_m,
                            double steps_per_localization) {
  RIGLOC_CHECK_INPUT(vio_step_sigma_m > 0 && std::isfinite(vio_step_sigma_m),
                     "fusion bound: the VIO noise per step must be > 0, got ", vio_step_sigma_m);
  RIGLOC_CHECK_INPUT(localization_ate_m > 0 && std::isfinite(localization_ate_m),
                     "fusion bound: the localization ATE must be > 0, got ", localization_ate_m);
  RIGLOC_CHECK_INPUT(steps_per_localization >= 1 && std::isfinite(steps_per_localization),
                     "fusion bound: the VIO steps per localization must be >= 1, got ",
                     steps_per_localization);
  const double r = localization_ate_m * localization_ate_m / 2;  // per axis
  const double s2 = vio_step_sigma_m * vio_step_sigma_m;
  const double q = steps_per_localization * s2;
  const double p = (-q + std::sqrt(q * q + 4 * q * r)) / 2;  // P^2 + q P - q r = 0
  return std::sqrt(2 * (p + s2 * (steps_per_localization - 1) / 2));
}

}  // namespace rigloc
