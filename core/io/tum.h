// TUM trajectory lines: "timestamp tx ty tz qx qy qz qw" of world_from_rig (note: TUM puts the
// quaternion's w last; rigloc's in-memory order stays (w, x, y, z)).
#pragma once

#include <string>
#include <vector>

#include "core/geometry/rigid3.h"

namespace rigloc {

struct StampedPose {
  double timestamp = 0;
  Rigid3d world_from_rig;
};

// A pose's stated covariance (core/pose/pose_uncertainty.h): "timestamp c00 c01 ... c55", 36
// values row-major of the right perturbation [dtheta (rad); dp (m)] of world_from_rig in the
// rig frame (docs/FORMATS.md), one line per pose of the TUM file beside it.
struct StampedCovariance {
  double timestamp = 0;
  Eigen::Matrix<double, 6, 6> covariance = Eigen::Matrix<double, 6, 6>::Zero();
};

std::string FormatTumLine(const StampedPose& pose);
std::vector<StampedPose> ReadTumFile(const std::string& path);
void WriteTumFile(const std::string& path, const std::vector<StampedPose>& poses);
// Throws InputError naming the line for a wrong field count, a non-finite value or a matrix
// that is not symmetric.
std::vector<StampedCovariance> ReadCovarianceFile(const std::string& path);
void WriteCovarianceFile(const std::string& path, const std::vector<StampedCovariance>& covariances);

}  // namespace rigloc
