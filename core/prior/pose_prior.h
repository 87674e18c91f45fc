// Candidate filtering with a pose prior (Geppert et al. 2019, "Candidate Filtering with Pose
// Prior"). A 3D point X can form an inlier with a feature only if it lies in the cone around the
// feature's ray r (in world, through the prior pose) with apex at the prior camera centre c and
// opening angle alpha (from the inlier radius). Heading uncertainty theta widens it to
// alpha' = alpha + 2 theta; position uncertainty d is a sphere of radius d around X that must
// intersect the cone:
//   |X - c| <= d,  or  angle(r, X - c) <= alpha' + asin(d / |X - c|).
// A prior fixes position and heading with the rig assumed level (rig z along world z), as a
// GPS/INS prior on a road vehicle does; or position and the whole orientation (a session's
// prediction from its fused state), theta then bounding the rotation error about any axis. Points farther than max_range + d from the prior position
// are never candidates; they are found with a grid over the map (cheap on large maps).
#pragma once

#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include "core/geometry/rig.h"
#include "core/map/map.h"
#include "core/types/frame.h"

namespace rigloc {

struct PosePrior {
  Eigen::Vector3d position_in_world = Eigen::Vector3d::Zero();  // rig origin
  double heading = 0;                  // yaw of the rig's x axis about world z, radians
  // world_from_rig's rotation when the whole orientation is known (unit; `heading` is then its
  // yaw); unset: the rig is level at `heading`.
  std::optional<Eigen::Quaterniond> rotation;
  double position_uncertainty = 50;    // d, metres
  double heading_uncertainty = 10 * M_PI / 180;  // theta, radians

  // Throws InputError naming the field (`what`) for non-finite or negative values.
  void Check(const std::string& what) const;
};

// Whether a pose agrees with the prior's bounds: its rig origin within the position
// uncertainty d of the prior's (horizontally), its rotation within 2 theta of the prior's (the
// whole orientation when known, else level at the heading): the widening the candidate filter
// allows for. Otherwise false, and `why` (if given) says which bound and by how much.
bool PoseWithinPrior(const PosePrior& prior, const Rigid3d& world_from_rig, std::string* why = nullptr);

// The prior of a GPS fix: `bounds` (its position and heading uncertainties, d and theta) at the
// fix's position and heading. The fix's own sigmas are not used: callers choose the bounds.
PosePrior PriorFromGps(const GpsPrior& gps, PosePrior bounds = PosePrior());

// Analytic cone test (see the header comment). `ray` must be unit length.
bool InPriorCone(const Eigen::Vector3d& apex, const Eigen::Vector3d& ray,
                 const Eigen::Vector3d& point, double alpha, double position_uncertainty);

// Points of the map on a regular xy grid, for the range pre-selection.
class PointGrid2D {
 public:
  PointGrid2D() = default;
  PointGrid2D(const std::vector<Eigen::Vector3d>& points, double cell_size);
  // Indices of the points within `radius` (xy) of `center`, appended to `out`. Costs at most
  // one pass over the occupied cells, whatever the center and radius.
  void Query(const Eigen::Vector3d& center, double radius, std::vector<uint32_t>* out) const;
  double cell_size() const { return cell_size_; }

 private:
  double cell_size_ = 25;
  const std::vector<Eigen::Vector3d>* points_ = nullptr;
  std::vector<uint64_t> cell_keys_;      // sorted
  std::vector<uint32_t> cell_offsets_;   // CSR into cell_points_
  std::vector<uint32_t> cell_points_;
  // The occupied cells' bounds (empty grid: min > max).
  long min_x_ = std::numeric_limits<long>::max(), max_x_ = std::numeric_limits<long>::min();
  long min_y_ = std::numeric_limits<long>::max(), max_y_ = std::numeric_limits<long>::min();
};

struct PriorFilterOptions {
  double max_range = 100;  // metres; farther points are not candidates
  double alpha = 0.01;     // radians, the inlier radius
};

// Per frame: the candidate points near the prior and each camera's prior pose in the world.
class PriorFilter {
 public:
  PriorFilter(const Map& map, const PointGrid2D& grid, const RigCalibration& rig,
              const PosePrior& prior, const PriorFilterOptions& options);

  // Whether `point` may match a feature with `ray_in_cam` in `camera`.
  bool Allows(uint32_t camera, const Eigen::Vector3d& ray_in_cam, uint32_t point) const;
  // Rotates every feature's ray of `camera` into the world once, for AllowsFeature.
  void SetRays(uint32_t camera, const std::vector<Eigen::Vector3d>& rays_in_cam);
  // Allows() for feature `feature` of `camera` (after SetRays), without trigonometry:
  // angle <= alpha + asin(d / D)  <=>  cos(angle) >= cos(alpha) sqrt(1 - d^2/D^2) - sin(alpha) d/D.
  bool AllowsFeature(uint32_t camera, uint32_t feature, uint32_t point) const;
  bool InRange(uint32_t point) const { return in_range_[point] != 0; }
  size_t num_candidates() const { return num_candidates_; }
  double time_ms() const { return time_ms_; }

 private:
  const Map& map_;
  std::vector<char> in_range_;
  size_t num_candidates_ = 0;
  std::vector<Eigen::Vector3d> centers_;       // prior camera centres in world
  std::vector<Eigen::Matrix3d> world_from_cam_rotations_;
  std::vector<std::vector<Eigen::Vector3d>> rays_in_world_;
  double alpha_ = 0;
  double cos_alpha_ = 1, sin_alpha_ = 0;
  double position_uncertainty_ = 0;
  double time_ms_ = 0;
};

}  // namespace rigloc
