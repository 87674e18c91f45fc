// A multi-camera rig: cameras with their extrinsics cam_from_rig. The rig is treated as one
// generalized camera (Geppert et al. 2019, "Visual localization").
#pragma once

#include <string>
#include <vector>

#include "core/geometry/camera.h"
#include "core/geometry/rigid3.h"
#include "core/util/error.h"

namespace rigloc {

struct RigCamera {
  std::string name;
  Camera camera;
  Rigid3d cam_from_rig;
};

// How far a camera may be from the rig's origin (a vehicle's cameras are metres apart; 1e300
// was accepted, and every frame of the session was then rejected after a full matching).
inline constexpr double kMaxRigCameraDistance = 100;  // metres

struct RigCalibration {
  std::vector<RigCamera> cameras;

  // Throws InputError naming the camera and field for an empty rig, bad intrinsics, a
  // non-finite extrinsic or a camera more than kMaxRigCameraDistance from the rig's origin.
  void Check(const std::string& what) const;
};

inline void RigCalibration::Check(const std::string& what) const {
  RIGLOC_CHECK_INPUT(!cameras.empty(), what, ": the rig has no cameras");
  for (size_t i = 0; i < cameras.size(); ++i) {
    const std::string camera_what = what + " camera " + std::to_string(i);
    cameras[i].camera.Check(camera_what);
    RIGLOC_CHECK_INPUT(IsFiniteTransform(cameras[i].cam_from_rig), camera_what,
                       ": cam_from_rig is not a finite rigid transform");
    const double distance = cameras[i].cam_from_rig.Inverse().translation.stableNorm();
    RIGLOC_CHECK_INPUT(distance <= kMaxRigCameraDistance, camera_what, ": cam_from_rig puts the camera ", distance,
                       " m from the rig's origin (at most ", kMaxRigCameraDistance, " m)");
  }
}

}  // namespace rigloc
