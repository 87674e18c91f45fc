// Calibration consistency of a rig pose (beyond the paper): once a rig pose is accepted, every
// camera with enough matches is also localized alone (central P3P RANSAC on its own matches),
// and the rig pose of the *other* cameras (the accepted pose refined on their inliers only)
// must explain most of what the camera's own pose explains. A camera whose cam_from_rig is
// wrong (shifted, rotated, swapped with another) has matches that agree among themselves on a
// camera pose the others' pose does not reproduce. Leaving the camera out matters: with it, the
// rig pose is pulled toward a compromise that explains everyone's matches loosely (a 0.5 m
// shift moved the rig pose 0.6 m and passed). The test is a count ratio, so it needs no bound
// in metres or degrees that would depend on the scene's depth; the offsets are for people.
//
// The count alone ignores how uncertain the others' pose is: with one other camera seeing a
// few points, the pose refined on them alone can be far off along a weak direction, and a right
// camera was then rejected (the demo's overcast rig frame at t = 25.5: its own pose 1.2 cm from
// the rig pose, the others' pose explaining 1 of its 28 matches). So a camera that fails the
// count must also fail a joint test of nested models: one rig pose for the camera's own inliers
// and the others' inliers together, against a pose for each. With a right calibration the joint
// fit's extra squared error is noise, chi-square with 6 degrees of freedom in units of the
// residual variance (estimated from the separate fits); the F statistic (extra error / 6) /
// variance must exceed `min_joint_f` for the camera to be a suspect. A poorly constrained
// others' pose gives way at little cost and the camera stays trusted.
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
  // The other cameras' inliers needed to judge a camera (3: their separate pose in the joint
  // test is then exactly determined, and the test still counts their rays against one pose).
  // Fewer than min_own_inliers leave the others' pose weak, so the count test below mostly
  // fails and the joint test decides (it allows for that weakness). It was min_own_inliers:
  // a camera with many matches beside a wrongly calibrated one with a handful was then never
  // judged, and on a Strecha rig of 2 (63 and 9 matches, the second camera shifted 0.1 m) the
  // rig pose gave up 10 of the first camera's 63 inliers to take 5 of the second's and was
  // LOCALIZED 0.33 m and 2.2 deg off (docs/BENCHMARKS.md, "Perturbed rigs on the Strecha
  // scenes": 5 such poses of 600 perturbed queries before, none after).
  size_t min_others_inliers = 3;
  // The other cameras' pose must explain at least this fraction of the matches the camera's
  // own pose explains; below it the camera is a calibration suspect.
  double min_explained = 0.5;
  // The angle (a multiple of the inlier angle) within which the others' pose must explain the
  // camera's matches. 1 is strict and safe: no perturbed rig of CameraCheckTest is localized
  // more than 0.15 m off, but on the demo's overcast queries with a GPS prior (few matches per
  // camera) 5 of 101 correct frames are rejected. 1.5 or 2 reject none of them and let 2 of the
  // 21 frames with a camera shifted 0.5 m through 0.71 m off (docs/BENCHMARKS.md).
  double others_angle_factor = 1.0;
  // The joint test's F statistic above which the camera is a suspect (when the count fails
  // too). 4.6 is chi-square with 6 degrees of freedom at p = 1e-4, over 6.
  double min_joint_f = 4.6;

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
  // The joint test (run only when the count fails, else 0): the joint fit's extra squared
  // error over 6, in units of the separate fits' residual variance.
  double joint_f = 0;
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
