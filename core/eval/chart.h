// Line charts of a few series over a shared x axis (e.g. latency percentiles against the number
// of vehicles of a load test), stacked panels in one figure, drawn once and written as PNG and
// SVG (core/eval/canvas.h).
#pragma once

#include <string>
#include <utility>
#include <vector>

namespace rigloc {

struct ChartSeries {
  std::string name;
  std::vector<std::pair<double, double>> points;  // (x, y); non-finite y values are skipped
};

struct ChartPanel {
  std::string y_label;
  bool log_y = false;  // log10 axis; values <= 0 are clamped to its bottom
  double y_min = 0, y_max = 1;
  std::vector<ChartSeries> series;
};

// `log_x`: log2 axis (counts such as 1, 16, 64); ticks at the x values of the first series.
void PlotChart(const std::string& path_without_extension, const std::string& title,
               const std::string& x_label, bool log_x, const std::vector<ChartPanel>& panels);

}  // namespace rigloc
