// A closed road loop parameterized by arc length s (metres) in the world xy plane (x east, y north,
// z up): a rounded rectangle driven counter-clockwise, or any closed path of straight legs with
// rounded turns (a route through a city's streets).
#pragma once

#include <Eigen/Core>
#include <vector>

namespace rigloc {

class RoadLoop {
 public:
  // `length` is the perimeter; corners have radius `corner_radius`.
  RoadLoop(double length, double corner_radius);
  // The closed path through `corners` (in driving order, the last joined to the first), each
  // turn rounded with radius `turn_radius` (less where the legs are too short). Throws InputError
  // for fewer than 3 corners, a repeated corner or a U-turn.
  static RoadLoop Through(const std::vector<Eigen::Vector2d>& corners, double turn_radius);

  double length() const { return length_; }
  // Centre-line point at arc length s (wrapped into [0, length)).
  Eigen::Vector2d Position(double s) const;
  // Unit tangent (driving direction) and left normal at s.
  Eigen::Vector2d Tangent(double s) const;
  Eigen::Vector2d LeftNormal(double s) const {
    const Eigen::Vector2d t = Tangent(s);
    return {-t.y(), t.x()};
  }
  double Heading(double s) const;  // yaw of the tangent, radians

 private:
  RoadLoop() = default;
  // Resamples the closed polyline `dense` (first point repeated last) every ~0.25 m, scaled so
  // that it is `length` long.
  void Resample(const std::vector<Eigen::Vector2d>& dense, double length);
  double Wrap(double s) const;
  double length_ = 0;
  double step_ = 0;
  std::vector<Eigen::Vector2d> samples_;  // centre line every step_ metres
};

}  // namespace rigloc
