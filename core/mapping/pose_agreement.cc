#include "core/mapping/pose_agreement.h"

#include <Eigen/Geometry>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <map>
#include <vector>

#include "core/util/error.h"

namespace rigloc {
namespace {
double Median(std::vector<double> values) {
  std::nth_element(values.begin(), values.begin() + values.size() / 2, values.end());
  return values[values.size() / 2];
}
}  // namespace

PoseAgreement ComparePoses(const ColmapModel& known, const ColmapModel& adjusted, const std::string& what) {
  std::map<std::string, const ColmapImage*> by_name;
  for (const auto& [id, image] : adjusted.images) by_name[image.name] = &image;
  // world_from_cam of each shared image: known (a) and adjusted (b).
  std::vector<Rigid3d> a, b;
  for (const auto& [id, image] : known.images) {
    const auto it = by_name.find(image.name);
    if (it == by_name.end()) continue;
    a.push_back(image.cam_from_world.Inverse());
    b.push_back(it->second->cam_from_world.Inverse());
  }
  const size_t n = a.size();
  RIGLOC_CHECK_INPUT(n >= 4, what, ": ", n, " images in both models, at least 4 needed to compare poses");
  // Umeyama: a_centre ~ s Q b_centre + c.
  Eigen::Vector3d mean_a = Eigen::Vector3d::Zero(), mean_b = Eigen::Vector3d::Zero();
  for (size_t k = 0; k < n; ++k) {
    mean_a += a[k].translation / n;
    mean_b += b[k].translation / n;
  }
  Eigen::Matrix3d cross = Eigen::Matrix3d::Zero();
  double spread_b = 0;
  for (size_t k = 0; k < n; ++k) {
    cross += (a[k].translation - mean_a) * (b[k].translation - mean_b).transpose();
    spread_b += (b[k].translation - mean_b).squaredNorm();
  }
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(cross, Eigen::ComputeFullU | Eigen::ComputeFullV);
  // Rank 2 at least: the centres span more than a line.
  RIGLOC_CHECK_INPUT(svd.singularValues()(1) > 1e-6 * std::max(1.0, svd.singularValues()(0)), what,
                     ": the camera centres lie on a line (or a point); their similarity is not determined");
  Eigen::Matrix3d D = Eigen::Matrix3d::Identity();
  if ((svd.matrixU() * svd.matrixV().transpose()).determinant() < 0) D(2, 2) = -1;
  const Eigen::Matrix3d Q = svd.matrixU() * D * svd.matrixV().transpose();
  const double s = (svd.singularValues().asDiagonal() * D).trace() / spread_b;
  PoseAgreement out;
  out.images = n;
  out.scale = s;
  std::vector<double> position, rotation_norms;
  std::vector<Eigen::Vector3d> rotation;
  double squared = 0;
  const Eigen::Quaterniond q(Q);
  Eigen::Vector3d mean_rotation = Eigen::Vector3d::Zero();
  for (size_t k = 0; k < n; ++k) {
    const Eigen::Vector3d moved = s * (Q * (b[k].translation - mean_b)) + mean_a;
    position.push_back((moved - a[k].translation).norm());
    squared += position.back() * position.back();
    // The adjusted orientation in the known frame against the known one, in the camera frame.
    const Eigen::AngleAxisd relative(a[k].rotation.conjugate() * (q * b[k].rotation));
    rotation.push_back(relative.angle() * relative.axis());
    mean_rotation += rotation.back() / n;
  }
  double rotation_squared = 0;
  for (const Eigen::Vector3d& r : rotation) {
    rotation_norms.push_back((r - mean_rotation).norm());
    rotation_squared += (r - mean_rotation).squaredNorm();
  }
  out.sigma_position_m = std::sqrt(squared / (3.0 * n - 7));
  out.sigma_rotation_rad = std::sqrt(rotation_squared / (3.0 * n - 3));
  out.median_position_m = Median(position);
  out.max_position_m = *std::max_element(position.begin(), position.end());
  out.median_rotation_rad = Median(rotation_norms);
  return out;
}

}  // namespace rigloc
