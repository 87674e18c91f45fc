#include "core/eval/chart.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "core/eval/canvas.h"

namespace rigloc {
namespace {

// Distinct up to eight series (then they repeat).
const Rgb kColors[] = {Rgb::Hex(0x0050c8), Rgb::Hex(0xdc0000), Rgb::Hex(0x009600), Rgb::Hex(0xff8c00),
                       Rgb::Hex(0xa000a0), Rgb::Hex(0x00a0a0), Rgb::Hex(0x804000), Rgb::Hex(0x606060)};
constexpr size_t kNumColors = sizeof(kColors) / sizeof(kColors[0]);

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
  Canvas canvas(width, height);
  canvas.Text(title, {10, 25}, 17);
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
    auto fy = [&](double y) { return panel.log_y ? std::log10(std::max(y, panel.y_min)) : y; };
    const double y0 = fy(panel.y_min), y1 = std::max(fy(panel.y_max), y0 + 1e-9);
    auto at = [&](double x, double y) {
      const double v = std::clamp(fy(y), y0, y1);
      return Point2{left + (fx(x) - x0) / (x1 - x0) * (width - left - right),
                    y_top + panel_height - (v - y0) / (y1 - y0) * panel_height};
    };
    // y grid: decades on a log axis, fifths otherwise.
    std::vector<double> y_ticks;
    if (panel.log_y) {
      for (double d = std::ceil(y0); d <= y1 + 1e-9; d += 1) y_ticks.push_back(std::pow(10, d));
    } else {
      for (int k = 0; k <= 5; ++k) y_ticks.push_back(panel.y_min + k * (panel.y_max - panel.y_min) / 5);
    }
    for (double y : y_ticks) {
      const Point2 a = at(xs.front(), y), b = at(xs.back(), y);
      canvas.Line(a, b, Rgb::Hex(0xe1e1e1), 1);
      canvas.Text(Tick(y), {a.x - 60, a.y + 4}, 11);
    }
    canvas.Rectangle({left, static_cast<double>(y_top)},
                     {static_cast<double>(width - right), static_cast<double>(y_top + panel_height)}, {}, 1);
    for (double x : xs) {
      const Point2 a = at(x, panel.y_min);
      const std::string label = Tick(x);
      // Kept inside the figure (at most about 7 px per character at 11 px).
      canvas.Text(label, {std::min(a.x - 8, width - 7.0 * label.size() - 2), a.y + 16}, 11);
    }
    canvas.Text(panel.y_label + (panel.log_y ? " (log scale)" : ""), {left + 5.0, y_top - 5.0}, 12.5);
    canvas.Text(x_label, {width / 2.0 - 40, y_top + panel_height + 34.0}, 12.5);
    // The legend in rows inside the panel (about 8 px per character at 11 px).
    double legend_x = left + 10, legend_y = y_top + 18.0;
    for (size_t s = 0; s < panel.series.size(); ++s) {
      const ChartSeries& series = panel.series[s];
      const Rgb color = kColors[s % kNumColors];
      std::vector<Point2> points;
      for (const auto& [x, y] : series.points)
        if (std::isfinite(y)) points.push_back(at(x, y));
      canvas.Polyline(points, color, 2);
      for (const Point2& point : points) canvas.Dot(point, 3, color);
      const double entry = 30 + 8 * static_cast<double>(series.name.size());
      if (legend_x > left + 10 && legend_x + entry > width - right) {
        legend_x = left + 10;
        legend_y += 16;
      }
      const Point2 legend{legend_x, legend_y};
      canvas.Line(legend, {legend.x + 20, legend.y}, color, 2);
      canvas.Text(series.name, {legend.x + 25, legend.y + 4}, 11, color);
      legend_x += entry;
    }
  }
  canvas.Write(path_without_extension);
}

}  // namespace rigloc
