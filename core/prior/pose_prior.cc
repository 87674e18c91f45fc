#include "core/prior/pose_prior.h"

#include <algorithm>
#include <cmath>

#include "core/util/error.h"
#include "core/util/timer.h"

namespace rigloc {

void PosePrior::Check(const std::string& what) const {
  RIGLOC_CHECK_INPUT(position_in_world.allFinite(), what, ".position_in_world is not finite");
  // As for map points (Map::CheckConsistency): the map frame is local.
  RIGLOC_CHECK_INPUT(position_in_world.cwiseAbs().maxCoeff() <= 1e7, what, ".position_in_world (",
                     position_in_world.transpose(), ") is beyond 10,000 km of the map origin");
  RIGLOC_CHECK_INPUT(std::isfinite(heading), what, ".heading is not finite");
  RIGLOC_CHECK_INPUT(!rotation || (rotation->coeffs().allFinite() && std::abs(rotation->norm() - 1) < 1e-6),
                     what, ".rotation is not a unit quaternion");
  RIGLOC_CHECK_INPUT(std::isfinite(position_uncertainty) && position_uncertainty >= 0 &&
                         position_uncertainty <= 10000,
                     what, ".position_uncertainty_m = ", position_uncertainty,
                     ". Violated constraint: 0 <= d <= 10000");
  RIGLOC_CHECK_INPUT(std::isfinite(heading_uncertainty) && heading_uncertainty >= 0 &&
                         heading_uncertainty <= M_PI,
                     what, ".heading_uncertainty_deg = ", heading_uncertainty * 180 / M_PI,
                     ". Violated constraint: 0 <= theta <= 180");
}

bool InPriorCone(const Eigen::Vector3d& apex, const Eigen::Vector3d& ray,
                 const Eigen::Vector3d& point, double alpha, double position_uncertainty) {
  const Eigen::Vector3d to_point = point - apex;
  const double distance = to_point.norm();
  if (distance <= position_uncertainty) return true;
  const double widened = alpha + std::asin(position_uncertainty / distance);
  if (widened >= M_PI) return true;
  const double cosine = std::clamp(ray.dot(to_point) / distance, -1.0, 1.0);
  return std::acos(cosine) <= widened;
}

namespace {
uint64_t CellKey(long x, long y) {
  return (static_cast<uint64_t>(static_cast<uint32_t>(x)) << 32) | static_cast<uint32_t>(y);
}
// The cell of a key (map points lie within 1e7 m of the origin, so cells fit in 32 bits).
long CellX(uint64_t key) { return static_cast<int32_t>(static_cast<uint32_t>(key >> 32)); }
long CellY(uint64_t key) { return static_cast<int32_t>(static_cast<uint32_t>(key)); }
}  // namespace

PointGrid2D::PointGrid2D(const std::vector<Eigen::Vector3d>& points, double cell_size)
    : cell_size_(cell_size), points_(&points) {
  std::vector<std::pair<uint64_t, uint32_t>> keyed(points.size());
  for (size_t i = 0; i < points.size(); ++i)
    keyed[i] = {CellKey(static_cast<long>(std::floor(points[i].x() / cell_size)),
                        static_cast<long>(std::floor(points[i].y() / cell_size))),
                static_cast<uint32_t>(i)};
  std::sort(keyed.begin(), keyed.end());
  for (const Eigen::Vector3d& point : points) {
    const long x = static_cast<long>(std::floor(point.x() / cell_size));
    const long y = static_cast<long>(std::floor(point.y() / cell_size));
    min_x_ = std::min(min_x_, x);
    max_x_ = std::max(max_x_, x);
    min_y_ = std::min(min_y_, y);
    max_y_ = std::max(max_y_, y);
  }
  for (size_t i = 0; i < keyed.size(); ++i) {
    if (i == 0 || keyed[i].first != keyed[i - 1].first) {
      cell_keys_.push_back(keyed[i].first);
      cell_offsets_.push_back(static_cast<uint32_t>(i));
    }
    cell_points_.push_back(keyed[i].second);
  }
  cell_offsets_.push_back(static_cast<uint32_t>(keyed.size()));
}

void PointGrid2D::Query(const Eigen::Vector3d& center, double radius,
                        std::vector<uint32_t>* out) const {
  if (!points_) return;
  // Cell indices clamped before the cast (beyond long it is undefined behaviour); no map point
  // lies beyond 1e7 m, so clamped cells are empty.
  const auto cell_index = [&](double v) {
    return static_cast<long>(std::clamp(std::floor(v / cell_size_), -1e12, 1e12));
  };
  // The range is clipped to the cells that hold points, and when it still spans more cells than
  // are occupied, the occupied cells are visited instead: the work is bounded by the map, never
  // by the query (a prior far away or with a huge radius costs at most one pass over the cells).
  const long x0 = std::max(cell_index(center.x() - radius), min_x_);
  const long x1 = std::min(cell_index(center.x() + radius), max_x_);
  const long y0 = std::max(cell_index(center.y() - radius), min_y_);
  const long y1 = std::min(cell_index(center.y() + radius), max_y_);
  if (x0 > x1 || y0 > y1) return;
  const double radius2 = radius * radius;
  const auto add_cell = [&](size_t cell) {
    for (uint32_t k = cell_offsets_[cell]; k < cell_offsets_[cell + 1]; ++k) {
      const uint32_t p = cell_points_[k];
      if (((*points_)[p] - center).head<2>().squaredNorm() <= radius2) out->push_back(p);
    }
  };
  const double range_cells = (static_cast<double>(x1) - x0 + 1) * (static_cast<double>(y1) - y0 + 1);
  if (range_cells > static_cast<double>(cell_keys_.size())) {
    for (size_t cell = 0; cell < cell_keys_.size(); ++cell) {
      const long x = CellX(cell_keys_[cell]), y = CellY(cell_keys_[cell]);
      if (x >= x0 && x <= x1 && y >= y0 && y <= y1) add_cell(cell);
    }
    return;
  }
  for (long x = x0; x <= x1; ++x)
    for (long y = y0; y <= y1; ++y) {
      const auto it = std::lower_bound(cell_keys_.begin(), cell_keys_.end(), CellKey(x, y));
      if (it == cell_keys_.end() || *it != CellKey(x, y)) continue;
      add_cell(it - cell_keys_.begin());
    }
}

PriorFilter::PriorFilter(const Map& map, const PointGrid2D& grid, const RigCalibration& rig,
                         const PosePrior& prior, const PriorFilterOptions& options)
    : map_(map),
      in_range_(map.num_points(), 0),
      alpha_(options.alpha + 2 * prior.heading_uncertainty),
      position_uncertainty_(prior.position_uncertainty) {
  Timer timer;
  std::vector<uint32_t> candidates;
  grid.Query(prior.position_in_world, options.max_range + prior.position_uncertainty, &candidates);
  for (uint32_t p : candidates) in_range_[p] = 1;
  num_candidates_ = candidates.size();
  const Rigid3d world_from_rig(prior.rotation ? *prior.rotation : YawRotation(prior.heading),
                               prior.position_in_world);
  for (const auto& camera : rig.cameras) {
    const Rigid3d world_from_cam = world_from_rig * camera.cam_from_rig.Inverse();
    centers_.push_back(world_from_cam.translation);
    world_from_cam_rotations_.push_back(world_from_cam.RotationMatrix());
  }
  cos_alpha_ = std::cos(alpha_);
  sin_alpha_ = std::sin(alpha_);
  time_ms_ = timer.ElapsedMs();
}

void PriorFilter::SetRays(uint32_t camera, const std::vector<Eigen::Vector3d>& rays_in_cam) {
  rays_in_world_.resize(centers_.size());
  auto& rays = rays_in_world_[camera];
  rays.resize(rays_in_cam.size());
  for (size_t i = 0; i < rays_in_cam.size(); ++i)
    rays[i] = world_from_cam_rotations_[camera] * rays_in_cam[i];
}

bool PriorFilter::AllowsFeature(uint32_t camera, uint32_t feature, uint32_t point) const {
  if (!in_range_[point]) return false;
  // Wide cones (alpha > 90 deg) take the exact path; otherwise alpha + beta < pi always holds.
  if (alpha_ > M_PI / 2)
    return InPriorCone(centers_[camera], rays_in_world_[camera][feature],
                       map_.points_in_world[point], alpha_, position_uncertainty_);
  const Eigen::Vector3d to_point = map_.points_in_world[point] - centers_[camera];
  const double distance2 = to_point.squaredNorm();
  const double d2 = position_uncertainty_ * position_uncertainty_;
  if (distance2 <= d2) return true;
  const double distance = std::sqrt(distance2);
  const double sin_beta = position_uncertainty_ / distance;  // beta = asin(d / D)
  const double cos_beta = std::sqrt(1 - sin_beta * sin_beta);
  const double cos_widened = cos_alpha_ * cos_beta - sin_alpha_ * sin_beta;
  return rays_in_world_[camera][feature].dot(to_point) >= cos_widened * distance;
}

bool PriorFilter::Allows(uint32_t camera, const Eigen::Vector3d& ray_in_cam, uint32_t point) const {
  if (!in_range_[point]) return false;
  return InPriorCone(centers_[camera], world_from_cam_rotations_[camera] * ray_in_cam,
                     map_.points_in_world[point], alpha_, position_uncertainty_);
}

bool PoseWithinPrior(const PosePrior& prior, const Rigid3d& world_from_rig, std::string* why) {
  const double offset = (world_from_rig.translation - prior.position_in_world).head<2>().norm();
  if (offset > prior.position_uncertainty) {
    if (why)
      *why = "pose is " + std::to_string(offset) + " m from the prior, beyond its position uncertainty of " +
             std::to_string(prior.position_uncertainty) + " m";
    return false;
  }
  const Eigen::Quaterniond expected = prior.rotation ? *prior.rotation : YawRotation(prior.heading);
  const double angle = world_from_rig.rotation.angularDistance(expected);
  if (angle > 2 * prior.heading_uncertainty) {
    if (why)
      *why = "pose is rotated " + std::to_string(angle * 180 / M_PI) + " deg from the prior, beyond twice its heading uncertainty of " +
             std::to_string(prior.heading_uncertainty * 180 / M_PI) + " deg";
    return false;
  }
  return true;
}

PosePrior PriorFromGps(const GpsPrior& gps, PosePrior bounds) {
  bounds.position_in_world = gps.position_in_world;
  bounds.heading = gps.heading;
  bounds.rotation.reset();
  return bounds;
}

}  // namespace rigloc
