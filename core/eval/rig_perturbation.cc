#include "core/eval/rig_perturbation.h"

#include <cmath>
#include <cstdio>
#include <utility>

#include "core/util/error.h"

namespace rigloc {

std::string RigPerturbation::Name() const {
  char text[64];
  switch (kind) {
    case Kind::kNone:
      return "right";
    case Kind::kShift:
      std::snprintf(text, sizeof text, "shift %g m", amount);
      return text;
    case Kind::kRotate:
      std::snprintf(text, sizeof text, "rotate %g deg", amount * 180 / M_PI);
      return text;
    case Kind::kSwap:
      return "swap with the next";
  }
  return "?";
}

std::vector<RigPerturbation> StandardRigPerturbations() {
  using Kind = RigPerturbation::Kind;
  return {{Kind::kNone, 0},
          {Kind::kShift, 0.1},
          {Kind::kShift, 0.5},
          {Kind::kShift, 2.0},
          {Kind::kRotate, 1 * M_PI / 180},
          {Kind::kRotate, 5 * M_PI / 180},
          {Kind::kSwap, 0}};
}

RigCalibration Perturb(RigCalibration rig, const RigPerturbation& perturbation, uint32_t camera) {
  RIGLOC_CHECK_INPUT(camera < rig.cameras.size(), "rig perturbation",
                     ": camera ", camera, " is not in a rig of ", rig.cameras.size());
  Rigid3d& cam_from_rig = rig.cameras[camera].cam_from_rig;
  switch (perturbation.kind) {
    case RigPerturbation::Kind::kNone:
      break;
    case RigPerturbation::Kind::kShift:
      // centre = -R^T t; t - R (d, 0, 0) moves the centre by +d along the rig's x axis.
      cam_from_rig.translation -= cam_from_rig.rotation * Eigen::Vector3d(perturbation.amount, 0, 0);
      break;
    case RigPerturbation::Kind::kRotate: {
      // A turn about the camera's own y axis, about its centre.
      const Eigen::Quaterniond turn(Eigen::AngleAxisd(perturbation.amount, Eigen::Vector3d::UnitY()));
      cam_from_rig.rotation = turn * cam_from_rig.rotation;
      cam_from_rig.translation = turn * cam_from_rig.translation;
      break;
    }
    case RigPerturbation::Kind::kSwap:
      RIGLOC_CHECK_INPUT(rig.cameras.size() >= 2, "rig perturbation",
                         ": a swap needs at least 2 cameras");
      std::swap(cam_from_rig, rig.cameras[(camera + 1) % rig.cameras.size()].cam_from_rig);
      break;
  }
  return rig;
}

bool IsPerturbed(const RigCalibration& rig, const RigPerturbation& perturbation, uint32_t perturbed,
                 uint32_t camera) {
  switch (perturbation.kind) {
    case RigPerturbation::Kind::kNone:
      return false;
    case RigPerturbation::Kind::kSwap:
      return camera == perturbed || camera == (perturbed + 1) % rig.cameras.size();
    default:
      return camera == perturbed;
  }
}

}  // namespace rigloc
