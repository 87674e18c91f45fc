// Wrong rig calibrations on purpose (docs/BENCHMARKS.md, "Wrong rig calibrations"): one
// camera's cam_from_rig shifted, rotated, or swapped with the next camera's, as a user's
// calibration might be wrong. Used by the tests and by rigloc-real-bench --perturb.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "core/geometry/rig.h"

namespace rigloc {

struct RigPerturbation {
  enum class Kind { kNone, kShift, kRotate, kSwap };
  Kind kind = Kind::kNone;
  // kShift: metres, the camera's centre moved along the rig's x axis; kRotate: radians, the
  // camera turned about its own y axis (a yaw for an upright camera).
  double amount = 0;

  std::string Name() const;  // "right", "shift 0.5 m", "rotate 5 deg", "swap with the next"
};

// The set: right, shifts of 0.1, 0.5 and 2 m, rotations of 1 and 5 deg, a swap.
std::vector<RigPerturbation> StandardRigPerturbations();

// The rig with `camera` perturbed (kSwap: its cam_from_rig exchanged with camera + 1's, modulo
// the rig size). Throws InputError for a camera outside the rig, or a swap in a 1-camera rig.
RigCalibration Perturb(RigCalibration rig, const RigPerturbation& perturbation, uint32_t camera);

// Whether the camera `camera` of a perturbed rig is one the perturbation made wrong.
bool IsPerturbed(const RigCalibration& rig, const RigPerturbation& perturbation, uint32_t perturbed,
                 uint32_t camera);

}  // namespace rigloc
