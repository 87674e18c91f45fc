#include "core/sim/road.h"

#include <cmath>

#include "core/util/error.h"

namespace rigloc {

RoadLoop::RoadLoop(double length, double corner_radius) : length_(length) {
  RIGLOC_CHECK_INPUT(length >= 100, "loop length ", length, " m is too short (>= 100 m)");
  // Perimeter = 2 (W + H) - (8 - 2 pi) R, with W = 0.6 S, H = 0.4 S.
  const double radius = std::min(corner_radius, length / 20);
  const double sum = (length + (8 - 2 * M_PI) * radius) / 2;
  const double width = 0.6 * sum, height = 0.4 * sum;
  // Build the outline densely from straight segments and quarter arcs (counter-clockwise).
  std::vector<Eigen::Vector2d> dense;
  const double hw = width / 2 - radius, hh = height / 2 - radius;
  const Eigen::Vector2d corners[4] = {{hw, -hh}, {hw, hh}, {-hw, hh}, {-hw, -hh}};
  const double start_angle[4] = {-M_PI / 2, 0, M_PI / 2, M_PI};
  constexpr int kArcSteps = 90;
  for (int c = 0; c < 4; ++c) {
    for (int i = 0; i <= kArcSteps; ++i) {
      const double angle = start_angle[c] + (M_PI / 2) * i / kArcSteps;
      dense.push_back(corners[c] + radius * Eigen::Vector2d(std::cos(angle), std::sin(angle)));
    }
  }
  dense.push_back(dense.front());
  Resample(dense, length);
}

RoadLoop RoadLoop::Through(const std::vector<Eigen::Vector2d>& corners, double turn_radius) {
  RIGLOC_CHECK_INPUT(corners.size() >= 3, "a road loop needs at least 3 corners, got ", corners.size());
  RIGLOC_CHECK_INPUT(turn_radius >= 0, "turn radius ", turn_radius, " m is negative");
  const size_t n = corners.size();
  std::vector<Eigen::Vector2d> dense;
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector2d& previous = corners[(i + n - 1) % n];
    const Eigen::Vector2d& corner = corners[i];
    const Eigen::Vector2d& next = corners[(i + 1) % n];
    const double in_length = (corner - previous).norm(), out_length = (next - corner).norm();
    RIGLOC_CHECK_INPUT(in_length > 1e-6 && out_length > 1e-6, "road corner ", i, " (", corner.x(),
                       ", ", corner.y(), ") repeats its neighbour");
    const Eigen::Vector2d in = (corner - previous) / in_length, out = (next - corner) / out_length;
    const double cross = in.x() * out.y() - in.y() * out.x();
    const double turn = std::atan2(cross, in.dot(out));  // signed, left positive
    RIGLOC_CHECK_INPUT(std::abs(turn) < M_PI - 1e-3, "road corner ", i, " (", corner.x(), ", ",
                       corner.y(), ") is a U-turn");
    // The arc tangent to both legs, set back from the corner by r tan(|turn| / 2), at most half of
    // either leg.
    const double half = std::abs(turn) / 2;
    const double radius =
        std::tan(half) > 1e-9 ? std::min(turn_radius, 0.5 * std::min(in_length, out_length) / std::tan(half)) : 0;
    const double setback = radius * std::tan(half);
    if (radius <= 0 || std::abs(turn) < 1e-6) {
      dense.push_back(corner);
      continue;
    }
    const Eigen::Vector2d start = corner - setback * in;
    const Eigen::Vector2d left_of_in(-in.y(), in.x());
    const Eigen::Vector2d centre = start + (turn > 0 ? radius : -radius) * left_of_in;
    const double start_angle = std::atan2(start.y() - centre.y(), start.x() - centre.x());
    const int steps = std::max(2, static_cast<int>(std::ceil(std::abs(turn) * radius / 0.25)));
    for (int k = 0; k <= steps; ++k) {
      const double angle = start_angle + turn * k / steps;
      dense.push_back(centre + radius * Eigen::Vector2d(std::cos(angle), std::sin(angle)));
    }
  }
  dense.push_back(dense.front());
  double total = 0;
  for (size_t i = 1; i < dense.size(); ++i) total += (dense[i] - dense[i - 1]).norm();
  RoadLoop road;
  road.Resample(dense, total);
  return road;
}

void RoadLoop::Resample(const std::vector<Eigen::Vector2d>& dense, double length) {
  length_ = length;
  // Resample at uniform arc length.
  std::vector<double> cumulative(1, 0.0);
  for (size_t i = 1; i < dense.size(); ++i)
    cumulative.push_back(cumulative.back() + (dense[i] - dense[i - 1]).norm());
  const double total = cumulative.back();
  const int n = static_cast<int>(std::ceil(total / 0.25));
  step_ = length_ / n;
  size_t segment = 1;
  for (int i = 0; i < n; ++i) {
    const double target = total * i / n;
    while (segment + 1 < cumulative.size() && cumulative[segment] < target) ++segment;
    const double a = cumulative[segment - 1], b = cumulative[segment];
    const double f = b > a ? (target - a) / (b - a) : 0;
    // Scale so that the resampled loop has exactly `length` (the arcs are polygonal).
    samples_.push_back((dense[segment - 1] + f * (dense[segment] - dense[segment - 1])) *
                       (length_ / total));
  }
}

double RoadLoop::Wrap(double s) const {
  s = std::fmod(s, length_);
  return s < 0 ? s + length_ : s;
}

Eigen::Vector2d RoadLoop::Position(double s) const {
  const double u = Wrap(s) / step_;
  const size_t i = static_cast<size_t>(u) % samples_.size();
  const size_t j = (i + 1) % samples_.size();
  const double f = u - std::floor(u);
  return samples_[i] + f * (samples_[j] - samples_[i]);
}

Eigen::Vector2d RoadLoop::Tangent(double s) const {
  const double h = 2.0;
  return (Position(s + h) - Position(s - h)).normalized();
}

double RoadLoop::Heading(double s) const {
  const Eigen::Vector2d t = Tangent(s);
  return std::atan2(t.y(), t.x());
}

}  // namespace rigloc
