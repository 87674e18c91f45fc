#include "core/eval/plot.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "core/io/binary_io.h"
#include "core/util/strings.h"

namespace rigloc {
namespace {

struct Style {
  cv::Scalar bgr;
  const char* svg;
};

Style StyleOf(const FrameEvaluation& frame) {
  if (frame.rotation_error_deg <= 5 && frame.position_error_m <= 0.5)
    return {cv::Scalar(60, 160, 40), "#28a03c"};
  if (frame.rotation_error_deg <= 10 && frame.position_error_m <= 5)
    return {cv::Scalar(0, 150, 255), "#ff9600"};
  return {cv::Scalar(40, 40, 220), "#dc2828"};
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
    return cv::Point2d((p.x() - min_x) * scale, 60 + (max_y - p.y()) * scale);
  };

  cv::Mat image(height, width, CV_8UC3, cv::Scalar(255, 255, 255));
  std::ostringstream svg;
  svg << "<svg xmlns='http://www.w3.org/2000/svg' width='" << width << "' height='" << height
      << "'>\n<rect width='100%' height='100%' fill='white'/>\n";
  svg << "<text x='10' y='22' font-family='sans-serif' font-size='16'>" << EscapeXml(title) << "</text>\n";
  svg << "<polyline fill='none' stroke='#999' stroke-width='2' points='";
  for (size_t i = 0; i < ground_truth.size(); ++i) {
    const cv::Point2d p = to_px(ground_truth[i].world_from_rig.translation);
    svg << p.x << "," << p.y << " ";
    if (i > 0)
      cv::line(image, to_px(ground_truth[i - 1].world_from_rig.translation), p,
               cv::Scalar(150, 150, 150), 2, cv::LINE_AA);
  }
  svg << "'/>\n";
  // Estimates keyed by timestamp order, styled by their frame's error class.
  std::vector<StampedPose> sorted = estimates;
  std::sort(sorted.begin(), sorted.end(),
            [](const auto& a, const auto& b) { return a.timestamp < b.timestamp; });
  size_t cursor = 0;
  for (const auto& frame : summary.frames) {
    if (!frame.has_estimate) continue;
    while (cursor < sorted.size() && sorted[cursor].timestamp < frame.timestamp - 1e-3) ++cursor;
    if (cursor >= sorted.size()) break;
    const Style style = StyleOf(frame);
    const cv::Point2d p = to_px(sorted[cursor].world_from_rig.translation);
    cv::circle(image, p, 4, style.bgr, cv::FILLED, cv::LINE_AA);
    svg << "<circle cx='" << p.x << "' cy='" << p.y << "' r='4' fill='" << style.svg << "'/>\n";
  }
  char caption[256];
  std::snprintf(caption, sizeof(caption),
                "%s  frames %zu, localized %zu; green <=5deg/0.5m, orange <=10deg/5m, red worse",
                title.c_str(), summary.num_frames, summary.num_estimates);
  cv::putText(image, caption, cv::Point(10, 30), cv::FONT_HERSHEY_SIMPLEX, 0.55,
              cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  const int bar = static_cast<int>(100 * scale);
  cv::line(image, cv::Point(width - bar - 20, height - 20), cv::Point(width - 20, height - 20),
           cv::Scalar(0, 0, 0), 2);
  cv::putText(image, "100 m", cv::Point(width - bar - 20, height - 28), cv::FONT_HERSHEY_SIMPLEX,
              0.5, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  svg << "</svg>\n";
  cv::imwrite(path_without_extension + ".png", image);
  WriteFileAtomically(path_without_extension + ".svg", svg.str());
}

}  // namespace rigloc
