#include "core/pose/exposure_timing.h"

#include <cmath>

#include "core/util/error.h"

namespace rigloc {

void CheckExposureTiming(const ExposureTiming& timing, const std::optional<RigTwist>& twist,
                         const std::string& field) {
  RIGLOC_CHECK_INPUT(std::isfinite(timing.delay_mean_s) && timing.delay_mean_s >= 0 &&
                         timing.delay_mean_s <= kMaxExposureDelayS,
                     field, ".delay_mean_s = ", timing.delay_mean_s, " must be in [0, ",
                     kMaxExposureDelayS, "] seconds");
  RIGLOC_CHECK_INPUT(std::isfinite(timing.delay_sigma_s) && timing.delay_sigma_s >= 0 &&
                         timing.delay_sigma_s <= kMaxExposureDelayS,
                     field, ".delay_sigma_s = ", timing.delay_sigma_s, " must be in [0, ",
                     kMaxExposureDelayS, "] seconds");
  if (!twist) return;
  RIGLOC_CHECK_INPUT(twist->velocity.allFinite() && twist->velocity.norm() <= kMaxTwistSpeedMps, field,
                     ".velocity_mps has speed ", twist->velocity.norm(), " m/s, must be finite and at most ",
                     kMaxTwistSpeedMps, " m/s");
  RIGLOC_CHECK_INPUT(twist->angular_velocity.allFinite() &&
                         twist->angular_velocity.norm() <= kMaxTwistTurnRateRadS,
                     field, ".angular_velocity_deg_s has rate ", twist->angular_velocity.norm() * 180 / M_PI,
                     " deg/s, must be finite and at most 360 deg/s");
  RIGLOC_CHECK_INPUT(std::isfinite(twist->sigma_velocity) && twist->sigma_velocity >= 0 &&
                         twist->sigma_velocity <= kMaxTwistSpeedMps,
                     field, ".velocity_sigma_mps = ", twist->sigma_velocity, " must be in [0, ",
                     kMaxTwistSpeedMps, "] m/s");
  RIGLOC_CHECK_INPUT(std::isfinite(twist->sigma_angular_velocity) && twist->sigma_angular_velocity >= 0 &&
                         twist->sigma_angular_velocity <= kMaxTwistTurnRateRadS,
                     field, ".angular_velocity_sigma_deg_s = ", twist->sigma_angular_velocity * 180 / M_PI,
                     " must be in [0, 360] deg/s");
}

Rigid3d MotionOverDelay(const RigTwist& twist, double tau) {
  const Eigen::Vector3d rotation_vector = tau * twist.angular_velocity;
  const double angle = rotation_vector.norm();
  const Eigen::Quaterniond rotation =
      angle > 0 ? Eigen::Quaterniond(Eigen::AngleAxisd(angle, rotation_vector / angle))
                : Eigen::Quaterniond::Identity();
  return Rigid3d(rotation, tau * twist.velocity);
}

Matrix6d ExposureDelayCovariance(const ExposureTiming& timing, const RigTwist& twist) {
  Eigen::Matrix<double, 6, 1> xi;
  xi << twist.angular_velocity, twist.velocity;
  Matrix6d covariance = timing.delay_sigma_s * timing.delay_sigma_s * xi * xi.transpose();
  // The twist's own error over the delay, E[delay^2] = mu^2 + sigma^2 times its variance.
  const double delay_squared = timing.delay_mean_s * timing.delay_mean_s + timing.delay_sigma_s * timing.delay_sigma_s;
  covariance.diagonal().head<3>().array() += delay_squared * twist.sigma_angular_velocity * twist.sigma_angular_velocity;
  covariance.diagonal().tail<3>().array() += delay_squared * twist.sigma_velocity * twist.sigma_velocity;
  return covariance;
}

void MoveToFrameTimestamp(const ExposureTiming& timing, const RigTwist& twist, Rigid3d* world_from_rig,
                          PoseUncertainty* uncertainty) {
  if (!timing.stated()) return;
  // exposure_from_timestamp: the rig at the exposure from the rig at the timestamp.
  const Rigid3d exposure_from_timestamp = MotionOverDelay(twist, timing.delay_mean_s).Inverse();
  *world_from_rig = *world_from_rig * exposure_from_timestamp;
  if (uncertainty == nullptr || !uncertainty->valid) return;
  const Matrix6d A = RightPerturbationTransport(exposure_from_timestamp);
  Matrix6d covariance = A * uncertainty->covariance * A.transpose() + ExposureDelayCovariance(timing, twist);
  covariance = 0.5 * (covariance + covariance.transpose());
  const double sigma_ray = uncertainty->sigma_ray;
  *uncertainty = UncertaintyFromCovariance(covariance, *world_from_rig);
  uncertainty->sigma_ray = sigma_ray;
}

}  // namespace rigloc
