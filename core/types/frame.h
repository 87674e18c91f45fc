// What a vehicle sends for localization and fusion (the request's domain types, independent of
// any file or wire format): a rig frame (the features of every camera at one instant), a VIO
// motion between two instants, a GPS fix. The rig calibration is core/geometry/rig.h.
#pragma once

#include <vector>

#include "core/geometry/rigid3.h"
#include "core/types/features.h"

namespace rigloc {

struct RigFrame {
  double timestamp = 0;
  std::vector<FeatureSet> cameras;  // one per rig camera, in rig order
};

// The rig's motion over [timestamp_prev, timestamp_curr] as the VIO measured it, with its
// white-noise sigmas.
struct VioMotion {
  double timestamp_prev = 0;
  double timestamp_curr = 0;
  Rigid3d prev_rig_from_curr_rig;
  double sigma_translation = 0;  // metres, per axis
  double sigma_rotation = 0;     // radians, per axis
};

struct GpsPrior {
  double timestamp = 0;
  Eigen::Vector3d position_in_world = Eigen::Vector3d::Zero();
  double heading = 0;  // yaw of the rig's x axis about world z, radians
  double sigma_position = 0;  // metres
  double sigma_heading = 0;   // radians
};

}  // namespace rigloc
