// Calibration consistency of a rig pose (beyond the paper): once a rig pose is accepted, every
// camera with enough matches is also localized alone (central P3P RANSAC on its own matches),
// and the rig pose of the *other* cameras (the accepted pose refined on their inliers only)
// must explain most of what the camera's own pose explains. A camera whose cam_from_rig is
// wrong (shifted, rotated, swapped with another) has matches that agree among themselves on a
// camera pose the others' pose does not reproduce. Leaving the camera out matters: with it, the
// rig pose is pulled toward a compromise that explains everyone's matches loosely (a 0.5 m
// shift moved the rig pose 0.6 m and passed). The test is a count ratio, so it needs no bound
// in metres or degrees that would depend on the scene's depth; the offsets are for people.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "core/geometry/rigid3.h"
#include "core/pose/generalized_absolute_pose.h"

namespace rigloc {

struct CameraCheckOptions {
  bool enabled = true;
  // A camera is judged only with this many matches, and when its own pose explains this many.
  size_t min_matches = 10;
  size_t min_own_inliers = 10;
  // The other cameras' pose must explain at least this fraction of the matches the camera's
  // own pose explains; below it the camera is a calibration suspect.
  double min_explained = 0.5;
  // The angle (a multiple of the inlier angle) within which the others' pose must explain the
  // camera's matches. 1 is strict and safe: no perturbed rig of CameraCheckTest is localized
  // more than 0.15 m off, but on the demo's overcast queries with a GPS prior (few matches per
  // camera) 5 of 101 correct frames are rejected. 1.5 or 2 reject none of them and let 2 of the
  // 21 frames with a camera shifted 0.5 m through 0.71 m off (docs/BENCHMARKS.md).
  double others_angle_factor = 1.0;

  bool IsValid(std::string* error) const;
};

struct CameraCheck {
  uint32_t camera = 0;     // index in the rig
  size_t matches = 0;      // the camera's matches
  size_t rig_inliers = 0;  // of them, explained by the rig pose
  // Of the matches its own pose explains, those the other cameras' pose explains too.
  size_t others_inliers = 0;
  size_t own_inliers = 0;  // of them, explained by the camera's own pose (0 when not judged)
  bool judged = false;     // enough matches, and its own pose found
  bool consistent = true;
  // The camera's own pose against the one the rig pose implies (when judged).
  double position_offset_m = 0;
  double rotation_offset_rad = 0;
};

// One check per camera slot of `cams_from_rig` (correspondences name slots).
std::vector<CameraCheck> CheckCameras(const std::vector<Rigid3d>& cams_from_rig,
                                      const std::vector<RigCorrespondence>& correspondences,
                                      const Rigid3d& rig_from_world, double max_angular_error,
                                      const CameraCheckOptions& options, RansacOptions ransac);

}  // namespace rigloc
