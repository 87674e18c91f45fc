#include "core/sim/city.h"

#include <algorithm>
#include <cmath>

#include "core/util/error.h"

namespace rigloc {

CityGrid::CityGrid(int blocks_x, int blocks_y, double block_size, double facade_offset)
    : blocks_x_(blocks_x), blocks_y_(blocks_y), block_size_(block_size), facade_offset_(facade_offset) {
  for (int blocks : {blocks_x, blocks_y})
    RIGLOC_CHECK_INPUT(blocks >= 2 && blocks <= 200 && blocks % 2 == 0, "a city of ", blocks_x, " x ",
                       blocks_y, " blocks: each count must be even and within 2..200");
  RIGLOC_CHECK_INPUT(block_size > 2 * facade_offset + 4 && block_size <= 2000, "city block size ",
                     block_size, " m leaves no room for buildings (must be > 2 x facade offset ",
                     facade_offset, " m + 4 m, and <= 2000 m)");
  south_west_ = -0.5 * block_size * Eigen::Vector2d(blocks_x, blocks_y);
}

Eigen::Vector2d CityGrid::Intersection(int i, int j) const {
  return south_west_ + block_size_ * Eigen::Vector2d(i, j);
}

std::vector<CityGrid::Street> CityGrid::Streets() const {
  std::vector<Street> streets;
  for (int j = 0; j <= blocks_y_; ++j)
    for (int i = 0; i < blocks_x_; ++i) streets.push_back({Intersection(i, j), Intersection(i + 1, j), false});
  for (int i = 0; i <= blocks_x_; ++i)
    for (int j = 0; j < blocks_y_; ++j) streets.push_back({Intersection(i, j), Intersection(i, j + 1), true});
  return streets;
}

double CityGrid::street_length() const {
  return block_size_ * ((blocks_y_ + 1.0) * blocks_x_ + (blocks_x_ + 1.0) * blocks_y_);
}

std::vector<Eigen::Vector2d> CityGrid::Route() const {
  // Intersections in driving order, then only the turns kept.
  std::vector<Eigen::Vector2d> path;
  for (int j = 0; j <= blocks_y_; ++j) {  // east-west streets: row j east if j is even, else west
    const bool east = j % 2 == 0;
    path.push_back(Intersection(east ? 0 : blocks_x_, j));
    path.push_back(Intersection(east ? blocks_x_ : 0, j));
  }
  // Ends at the north-east corner (blocks_y even). North-south streets: column i south when
  // blocks_x - i is even, else north; ends at the south-west corner going south (blocks_x even).
  for (int i = blocks_x_; i >= 0; --i) {
    const bool south = (blocks_x_ - i) % 2 == 0;
    path.push_back(Intersection(i, south ? blocks_y_ : 0));
    path.push_back(Intersection(i, south ? 0 : blocks_y_));
  }
  std::vector<Eigen::Vector2d> unique;
  for (const Eigen::Vector2d& point : path)
    if (unique.empty() || (point - unique.back()).norm() > 1e-6) unique.push_back(point);
  while (unique.size() > 1 && (unique.back() - unique.front()).norm() < 1e-6) unique.pop_back();
  std::vector<Eigen::Vector2d> corners;
  const size_t n = unique.size();
  for (size_t k = 0; k < n; ++k) {
    const Eigen::Vector2d in = unique[k] - unique[(k + n - 1) % n], out = unique[(k + 1) % n] - unique[k];
    if (std::abs(in.x() * out.y() - in.y() * out.x()) > 1e-6 * in.norm() * out.norm() || in.dot(out) < 0)
      corners.push_back(unique[k]);
  }
  return corners;
}

bool CityGrid::Occluded(const Eigen::Vector2d& a, const Eigen::Vector2d& b) const {
  const double inset = facade_offset_ + 1.0;
  const Eigen::Vector2d low = a.cwiseMin(b) - south_west_, high = a.cwiseMax(b) - south_west_;
  const int i0 = std::max(0, static_cast<int>(std::floor(low.x() / block_size_)));
  const int i1 = std::min(blocks_x_ - 1, static_cast<int>(std::floor(high.x() / block_size_)));
  const int j0 = std::max(0, static_cast<int>(std::floor(low.y() / block_size_)));
  const int j1 = std::min(blocks_y_ - 1, static_cast<int>(std::floor(high.y() / block_size_)));
  const Eigen::Vector2d d = b - a;
  for (int i = i0; i <= i1; ++i)
    for (int j = j0; j <= j1; ++j) {
      // The segment against the block's box (slabs): occluded if they overlap.
      const Eigen::Vector2d box_low = Intersection(i, j) + Eigen::Vector2d::Constant(inset);
      const Eigen::Vector2d box_high = Intersection(i + 1, j + 1) - Eigen::Vector2d::Constant(inset);
      double enter = 0, leave = 1;
      bool outside = false;
      for (int axis = 0; axis < 2 && !outside; ++axis) {
        if (std::abs(d[axis]) < 1e-12) {
          outside = a[axis] < box_low[axis] || a[axis] > box_high[axis];
          continue;
        }
        double t0 = (box_low[axis] - a[axis]) / d[axis], t1 = (box_high[axis] - a[axis]) / d[axis];
        if (t0 > t1) std::swap(t0, t1);
        enter = std::max(enter, t0);
        leave = std::min(leave, t1);
        outside = enter > leave;
      }
      if (!outside) return true;
    }
  return false;
}

}  // namespace rigloc
