#include "core/eval/plot.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "core/eval/canvas.h"

namespace rigloc {
namespace {

Rgb ColorOf(const FrameEvaluation& frame) {
  if (frame.rotation_error_deg <= 5 && frame.position_error_m <= 0.5) return Rgb::Hex(0x28a03c);
  if (frame.rotation_error_deg <= 10 && frame.position_error_m <= 5) return Rgb::Hex(0xff9600);
  return Rgb::Hex(0xdc2828);
}

}  // namespace

void PlotTrajectory(const std::string& path_without_extension, const std::string& title,
                    const std::vector<StampedPose>& ground_truth,
                    const std::vector<StampedPose>& estimates, const EvaluationSummary& summary) {
  double min_x = std::numeric_limits<double>::max(), max_x = -min_x;
  double min_y = min_x, max_y = -min_x;
  for (const auto& pose : ground_truth) {
    min_x = std::min(min_x, pose.world_from_rig.translation.x());
    max_x = std::max(max_x, pose.world_from_rig.translation.x());
    min_y = std::min(min_y, pose.world_from_rig.translation.y());
    max_y = std::max(max_y, pose.world_from_rig.translation.y());
  }
  if (ground_truth.empty()) min_x = min_y = -1, max_x = max_y = 1;
  const double margin = 0.08 * std::max({max_x - min_x, max_y - min_y, 1.0});
  min_x -= margin, max_x += margin, min_y -= margin, max_y += margin;
  const int width = 1000;
  const double scale = width / (max_x - min_x);
  const int height = std::max(200, static_cast<int>((max_y - min_y) * scale)) + 60;
  auto to_px = [&](const Eigen::Vector3d& p) {
    return Point2{(p.x() - min_x) * scale, 60 + (max_y - p.y()) * scale};
  };

  Canvas canvas(width, height);
  std::vector<Point2> truth;
  for (const auto& pose : ground_truth) truth.push_back(to_px(pose.world_from_rig.translation));
  canvas.Polyline(truth, Rgb::Hex(0x969696), 2);
  // Estimates keyed by timestamp order, coloured by their frame's error class.
  std::vector<StampedPose> sorted = estimates;
  std::sort(sorted.begin(), sorted.end(), [](const auto& a, const auto& b) { return a.timestamp < b.timestamp; });
  size_t cursor = 0;
  for (const auto& frame : summary.frames) {
    if (!frame.has_estimate) continue;
    while (cursor < sorted.size() && sorted[cursor].timestamp < frame.timestamp - 1e-3) ++cursor;
    if (cursor >= sorted.size()) break;
    canvas.Dot(to_px(sorted[cursor].world_from_rig.translation), 4, ColorOf(frame));
  }
  char caption[256];
  std::snprintf(caption, sizeof(caption),
                "%s  frames %zu, localized %zu; green <=5deg/0.5m, orange <=10deg/5m, red worse",
                title.c_str(), summary.num_frames, summary.num_estimates);
  canvas.Text(caption, {10, 30}, 15);
  const double bar = 100 * scale;
  canvas.Line({width - bar - 20, height - 20.0}, {width - 20.0, height - 20.0}, {}, 2);
  canvas.Text("100 m", {width - bar - 20, height - 28.0}, 14);
  canvas.Write(path_without_extension);
}

}  // namespace rigloc
