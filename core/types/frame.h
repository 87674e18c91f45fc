// What a vehicle sends for localization and fusion (the request's domain types, independent of
// any file or wire format): a rig frame (the features of every camera at one instant), a VIO
// motion between two instants, a GPS fix. The rig calibration is core/geometry/rig.h.
#pragma once

#include <optional>
#include <vector>

#include <Eigen/Geometry>

#include "core/geometry/rigid3.h"
#include "core/types/features.h"

namespace rigloc {

// When a frame's features were taken (beyond the paper; issue 22): the middle of its exposure
// lies delay seconds after the frame's timestamp, a delay of this mean and standard deviation
// over frames (a camera with automatic exposure knows the range of its exposure times, not
// each frame's). Unset (both 0): the features are at the timestamp.
struct ExposureTiming {
  double delay_mean_s = 0;
  double delay_sigma_s = 0;
  bool stated() const { return delay_mean_s != 0 || delay_sigma_s != 0; }
};

// The rig's motion at an instant, in its own frame, with per-axis 1-sigma uncertainties (0:
// exact).
struct RigTwist {
  Eigen::Vector3d angular_velocity = Eigen::Vector3d::Zero();  // rad/s
  Eigen::Vector3d velocity = Eigen::Vector3d::Zero();          // m/s
  double sigma_angular_velocity = 0;  // rad/s
  double sigma_velocity = 0;          // m/s
};

// The mean twist of a motion start_from_end over dt > 0 seconds: its rotation vector and
// translation divided by dt, in the start's frame.
inline RigTwist TwistOfMotion(const Rigid3d& start_from_end, double dt) {
  const Eigen::AngleAxisd angle_axis(start_from_end.rotation.normalized());
  RigTwist twist;
  twist.angular_velocity = angle_axis.angle() * angle_axis.axis() / dt;
  twist.velocity = start_from_end.translation / dt;
  return twist;
}

struct RigFrame {
  double timestamp = 0;
  std::vector<FeatureSet> cameras;  // one per rig camera, in rig order
  ExposureTiming exposure;
  // The rig's twist during the exposure, if the client knows it (a session takes its VIO's).
  std::optional<RigTwist> twist;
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
