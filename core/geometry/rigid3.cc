#include "core/geometry/rigid3.h"

#include <cmath>
#include <sstream>

namespace rigloc {

double RotationAngle(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b) {
  const double dot = std::abs(a.normalized().dot(b.normalized()));
  return 2.0 * std::acos(std::min(1.0, dot));
}

Eigen::Quaterniond YawRotation(double yaw) {
  return Eigen::Quaterniond(Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()));
}

double YawOf(const Eigen::Quaterniond& rotation) {
  const Eigen::Vector3d x_axis = rotation * Eigen::Vector3d::UnitX();
  return std::atan2(x_axis.y(), x_axis.x());
}

bool IsFiniteTransform(const Rigid3d& transform) {
  return transform.rotation.coeffs().allFinite() && transform.translation.allFinite() &&
         transform.rotation.norm() > 1e-12;
}

std::string ToString(const Rigid3d& transform) {
  std::ostringstream stream;
  stream.precision(9);
  const auto& q = transform.rotation;
  const auto& t = transform.translation;
  stream << "q(w,x,y,z)=(" << q.w() << ", " << q.x() << ", " << q.y() << ", " << q.z()
         << ") t=(" << t.x() << ", " << t.y() << ", " << t.z() << ")";
  return stream.str();
}

Eigen::Matrix3d CrossMatrix(const Eigen::Vector3d& x) {
  Eigen::Matrix3d m;
  m << 0, -x.z(), x.y(), x.z(), 0, -x.x(), -x.y(), x.x(), 0;
  return m;
}

}  // namespace rigloc
