// Rigid transforms named by their frames.
//
// Convention (as COLMAP): `b_from_a` maps a point expressed in frame a to frame b:
//   point_in_b = b_from_a * point_in_a = b_from_a.rotation * point_in_a + b_from_a.translation.
// Composition chains the names: c_from_a = c_from_b * b_from_a.
// Frames used in rigloc:
//   world : the map frame (metres; x east, y north, z up in the synthetic world);
//   rig   : the vehicle's rig frame (x forward, y left, z up in the synthetic world);
//   cam   : a camera (COLMAP: x right, y down, z along the optical axis).
// Quaternions are (w, x, y, z) as in COLMAP and Eigen's constructor.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cmath>
#include <string>

namespace rigloc {

struct Rigid3d {
  Eigen::Quaterniond rotation = Eigen::Quaterniond::Identity();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();

  Rigid3d() = default;
  // Normalizes the rotation unless it is already unit to within rounding, so that write/read
  // round trips of stored poses are exact.
  Rigid3d(const Eigen::Quaterniond& rotation, const Eigen::Vector3d& translation)
      : rotation(std::abs(rotation.squaredNorm() - 1) < 1e-14 ? rotation : rotation.normalized()),
        translation(translation) {}

  Eigen::Vector3d operator*(const Eigen::Vector3d& point) const {
    return rotation * point + translation;
  }
  Rigid3d operator*(const Rigid3d& a_from_b) const {
    return Rigid3d(rotation * a_from_b.rotation, rotation * a_from_b.translation + translation);
  }
  Rigid3d Inverse() const {
    const Eigen::Quaterniond inverse = rotation.conjugate();
    return Rigid3d(inverse, -(inverse * translation));
  }
  Eigen::Matrix3d RotationMatrix() const { return rotation.toRotationMatrix(); }
  // Position of the source frame's origin in the target frame (e.g. rig centre in world for
  // world_from_rig).
  const Eigen::Vector3d& Origin() const { return translation; }
};

// Angle of the relative rotation between two rotations, radians in [0, pi].
double RotationAngle(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b);

// The matrix [x]x with [x]x v = x cross v.
Eigen::Matrix3d CrossMatrix(const Eigen::Vector3d& x);

// Rotation about the world z axis (yaw, radians).
Eigen::Quaterniond YawRotation(double yaw);

// Yaw (heading about z, radians) of the rotation's x axis projected on the xy plane.
double YawOf(const Eigen::Quaterniond& rotation);

// True when all coefficients are finite and the quaternion has non-zero norm.
bool IsFiniteTransform(const Rigid3d& transform);

std::string ToString(const Rigid3d& transform);

}  // namespace rigloc
