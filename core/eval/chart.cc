#include "core/eval/chart.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "core/io/binary_io.h"
#include "core/util/error.h"
#include "core/util/strings.h"

namespace rigloc {
namespace {

const cv::Scalar kBgr[] = {{200, 80, 0}, {0, 0, 220}, {0, 150, 0}, {0, 140, 255}, {160, 0, 160}};
const char* const kSvg[] = {"#0050c8", "#dc0000", "#009600", "#ff8c00", "#a000a0"};

std::string Tick(double value) {
  char text[32];
  std::snprintf(text, sizeof(text), "%.3g", value);
  return text;
}

}  // namespace

void PlotChart(const std::string& path_without_extension, const std::string& title,
               const std::string& x_label, bool log_x, const std::vector<ChartPanel>& panels) {
  const int width = 900, panel_height = 300, left = 70, right = 20, top = 40, gap = 60;
  const int height = top + static_cast<int>(panels.size()) * (panel_height + gap);
  cv::Mat image(height, width, CV_8UC3, cv::Scalar(255, 255, 255));
  std::ostringstream svg;
  svg << "<svg xmlns='http://www.w3.org/2000/svg' width='" << width << "' height='" << height
      << "'>\n<rect width='100%' height='100%' fill='white'/>\n";
  auto text = [&](const std::string& s, cv::Point at, double scale) {
    cv::putText(image, s, at, cv::FONT_HERSHEY_SIMPLEX, scale, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
    svg << "<text x='" << at.x << "' y='" << at.y << "' font-family='sans-serif' font-size='"
        << static_cast<int>(scale * 28) << "'>" << EscapeXml(s) << "</text>\n";
  };
  text(title, cv::Point(10, 25), 0.6);
  // The x range and ticks from all series.
  std::vector<double> xs;
  for (const auto& panel : panels)
    for (const auto& series : panel.series)
      for (const auto& [x, y] : series.points) xs.push_back(x);
  std::sort(xs.begin(), xs.end());
  xs.erase(std::unique(xs.begin(), xs.end()), xs.end());
  if (xs.empty()) xs = {1};
  auto fx = [&](double x) { return log_x ? std::log2(std::max(x, 1e-9)) : x; };
  const double x0 = fx(xs.front()), x1 = std::max(fx(xs.back()), x0 + 1e-9);
  for (size_t p = 0; p < panels.size(); ++p) {
    const ChartPanel& panel = panels[p];
    const int y_top = top + static_cast<int>(p) * (panel_height + gap) + 10;
    auto fy = [&](double y) {
      return panel.log_y ? std::log10(std::max(y, panel.y_min)) : y;
    };
    const double y0 = fy(panel.y_min), y1 = std::max(fy(panel.y_max), y0 + 1e-9);
    auto at = [&](double x, double y) {
      const double v = std::clamp(fy(y), y0, y1);
      return cv::Point2d(left + (fx(x) - x0) / (x1 - x0) * (width - left - right),
                         y_top + panel_height - (v - y0) / (y1 - y0) * panel_height);
    };
    cv::rectangle(image, cv::Point(left, y_top), cv::Point(width - right, y_top + panel_height),
                  cv::Scalar(0, 0, 0), 1);
    svg << "<rect x='" << left << "' y='" << y_top << "' width='" << width - left - right
        << "' height='" << panel_height << "' fill='none' stroke='black'/>\n";
    // y grid: decades on a log axis, fifths otherwise.
    std::vector<double> y_ticks;
    if (panel.log_y) {
      for (double d = std::ceil(y0); d <= y1 + 1e-9; d += 1) y_ticks.push_back(std::pow(10, d));
    } else {
      for (int k = 0; k <= 5; ++k) y_ticks.push_back(panel.y_min + k * (panel.y_max - panel.y_min) / 5);
    }
    for (double y : y_ticks) {
      const cv::Point2d a = at(xs.front(), y), b = at(xs.back(), y);
      cv::line(image, a, b, cv::Scalar(225, 225, 225), 1);
      text(Tick(y), cv::Point(static_cast<int>(a.x) - 60, static_cast<int>(a.y) + 4), 0.4);
    }
    for (double x : xs) {
      const cv::Point2d a = at(x, panel.y_min);
      text(Tick(x), cv::Point(static_cast<int>(a.x) - 8, static_cast<int>(a.y) + 16), 0.4);
    }
    text(panel.y_label + (panel.log_y ? " (log scale)" : ""), cv::Point(left + 5, y_top - 5), 0.45);
    text(x_label, cv::Point(width / 2 - 40, y_top + panel_height + 34), 0.45);
    int legend_x = left + 10;
    for (size_t s = 0; s < panel.series.size(); ++s) {
      const ChartSeries& series = panel.series[s];
      const cv::Scalar bgr = kBgr[s % 5];
      std::vector<cv::Point2d> points;
      for (const auto& [x, y] : series.points)
        if (std::isfinite(y)) points.push_back(at(x, y));
      svg << "<polyline fill='none' stroke='" << kSvg[s % 5] << "' stroke-width='2' points='";
      for (size_t i = 0; i < points.size(); ++i) {
        cv::circle(image, points[i], 3, bgr, cv::FILLED, cv::LINE_AA);
        if (i > 0) cv::line(image, points[i - 1], points[i], bgr, 2, cv::LINE_AA);
        svg << points[i].x << "," << points[i].y << " ";
      }
      svg << "'/>\n";
      const cv::Point legend(legend_x, y_top + 18);
      cv::line(image, legend, legend + cv::Point(20, 0), bgr, 2, cv::LINE_AA);
      cv::putText(image, series.name, legend + cv::Point(25, 4), cv::FONT_HERSHEY_SIMPLEX, 0.4, bgr,
                  1, cv::LINE_AA);
      svg << "<text x='" << legend.x + 25 << "' y='" << legend.y + 4
          << "' font-family='sans-serif' font-size='11' fill='" << kSvg[s % 5] << "'>"
          << EscapeXml(series.name) << "</text>\n";
      legend_x += 30 + 8 * static_cast<int>(series.name.size());
    }
  }
  svg << "</svg>\n";
  RIGLOC_CHECK_INPUT(cv::imwrite(path_without_extension + ".png", image), "cannot write ",
                     path_without_extension, ".png");
  WriteFileAtomically(path_without_extension + ".svg", svg.str());
}

}  // namespace rigloc
