#include "proto/convert.h"

#include <algorithm>
#include <cmath>

#include "core/pose/exposure_timing.h"
#include "core/util/error.h"

namespace rigloc {

void ToProto(const Rigid3d& transform, v1::Rigid3* out) {
  auto* q = out->mutable_rotation();
  q->set_w(transform.rotation.w());
  q->set_x(transform.rotation.x());
  q->set_y(transform.rotation.y());
  q->set_z(transform.rotation.z());
  auto* t = out->mutable_translation();
  t->set_x(transform.translation.x());
  t->set_y(transform.translation.y());
  t->set_z(transform.translation.z());
}

Rigid3d FromProto(const v1::Rigid3& transform, const std::string& field) {
  RIGLOC_CHECK_INPUT(transform.has_rotation(), field, ".rotation is missing");
  const auto& q = transform.rotation();
  const Eigen::Quaterniond rotation(q.w(), q.x(), q.y(), q.z());
  RIGLOC_CHECK_INPUT(rotation.coeffs().allFinite(), field, ".rotation is not finite");
  RIGLOC_CHECK_INPUT(std::abs(rotation.norm() - 1) < 1e-3, field, ".rotation has norm ",
                     rotation.norm(), ", must be a unit quaternion");
  const auto& t = transform.translation();
  const Eigen::Vector3d translation(t.x(), t.y(), t.z());
  RIGLOC_CHECK_INPUT(translation.allFinite(), field, ".translation is not finite");
  return Rigid3d(rotation, translation);
}

void ToProto(const RigCalibration& rig, v1::RigCalibration* out) {
  out->Clear();
  for (const auto& camera : rig.cameras) {
    auto* c = out->add_cameras();
    c->set_name(camera.name);
    c->set_model(CameraModelName(camera.camera.model));
    c->set_width(camera.camera.width);
    c->set_height(camera.camera.height);
    for (double p : camera.camera.params) c->add_params(p);
    ToProto(camera.cam_from_rig, c->mutable_cam_from_rig());
  }
}

RigCalibration FromProto(const v1::RigCalibration& rig, const std::string& field) {
  RIGLOC_CHECK_INPUT(rig.cameras_size() > 0, field, ".cameras is empty");
  RIGLOC_CHECK_INPUT(rig.cameras_size() <= 64, field, ".cameras has ", rig.cameras_size(),
                     " cameras, at most 64 are supported");
  RigCalibration out;
  for (int i = 0; i < rig.cameras_size(); ++i) {
    const auto& c = rig.cameras(i);
    const std::string where = field + ".cameras[" + std::to_string(i) + "]";
    RigCamera camera;
    camera.name = c.name();
    try {
      camera.camera.model = CameraModelFromName(c.model());
    } catch (const InputError& error) {
      ThrowInputError(where, ".model: ", error.what());
    }
    RIGLOC_CHECK_INPUT(c.width() > 0 && c.height() > 0 && c.width() <= 100000 &&
                           c.height() <= 100000,
                       where, ": image size ", c.width(), "x", c.height(),
                       " must be positive and at most 100000");
    camera.camera.width = static_cast<int>(c.width());
    camera.camera.height = static_cast<int>(c.height());
    camera.camera.params.assign(c.params().begin(), c.params().end());
    camera.camera.Check(where);
    RIGLOC_CHECK_INPUT(c.has_cam_from_rig(), where, ".cam_from_rig is missing");
    camera.cam_from_rig = FromProto(c.cam_from_rig(), where + ".cam_from_rig");
    const double distance = camera.cam_from_rig.Inverse().translation.stableNorm();
    RIGLOC_CHECK_INPUT(distance <= kMaxRigCameraDistance, where, ".cam_from_rig puts the camera ", distance,
                       " m from the rig's origin (at most ", kMaxRigCameraDistance, " m)");
    out.cameras.push_back(std::move(camera));
  }
  return out;
}

void ToProto(const RigFrame& frame, v1::RigFrame* out) {
  out->Clear();
  out->set_timestamp(frame.timestamp);
  for (size_t c = 0; c < frame.cameras.size(); ++c) {
    auto* camera = out->add_cameras();
    camera->set_camera_index(static_cast<uint32_t>(c));
    camera->mutable_keypoints()->Add(frame.cameras[c].keypoints.begin(),
                                     frame.cameras[c].keypoints.end());
    camera->set_descriptors(frame.cameras[c].descriptors.data(),
                            frame.cameras[c].descriptors.size());
  }
  if (frame.exposure.stated() || frame.twist) {
    v1::ExposureTiming* exposure = out->mutable_exposure();
    exposure->set_delay_mean_s(frame.exposure.delay_mean_s);
    exposure->set_delay_sigma_s(frame.exposure.delay_sigma_s);
    if (frame.twist) {
      const Eigen::Vector3d& v = frame.twist->velocity;
      const Eigen::Vector3d w = frame.twist->angular_velocity * 180 / M_PI;
      exposure->mutable_velocity_mps()->set_x(v.x());
      exposure->mutable_velocity_mps()->set_y(v.y());
      exposure->mutable_velocity_mps()->set_z(v.z());
      exposure->mutable_angular_velocity_deg_s()->set_x(w.x());
      exposure->mutable_angular_velocity_deg_s()->set_y(w.y());
      exposure->mutable_angular_velocity_deg_s()->set_z(w.z());
      exposure->set_velocity_sigma_mps(frame.twist->sigma_velocity);
      exposure->set_angular_velocity_sigma_deg_s(frame.twist->sigma_angular_velocity * 180 / M_PI);
    }
  }
}

RigFrame FromProto(const v1::RigFrame& frame, const RigCalibration& rig, const std::string& field,
                   size_t max_features_per_camera) {
  RIGLOC_CHECK_INPUT(std::isfinite(frame.timestamp()), field, ".timestamp is not finite");
  RIGLOC_CHECK_INPUT(static_cast<size_t>(frame.cameras_size()) == rig.cameras.size(), field,
                     ".cameras has ", frame.cameras_size(), " entries but the rig has ",
                     rig.cameras.size(), " cameras (send one entry per camera)");
  RigFrame out;
  out.timestamp = frame.timestamp();
  out.cameras.resize(rig.cameras.size());
  std::vector<bool> seen(rig.cameras.size(), false);
  for (int i = 0; i < frame.cameras_size(); ++i) {
    const auto& c = frame.cameras(i);
    const std::string where = field + ".cameras[" + std::to_string(i) + "]";
    RIGLOC_CHECK_INPUT(c.camera_index() < rig.cameras.size(), where, ".camera_index ",
                       c.camera_index(), " is out of range (rig has ", rig.cameras.size(),
                       " cameras)");
    RIGLOC_CHECK_INPUT(!seen[c.camera_index()], where, ".camera_index ", c.camera_index(),
                       " appears twice");
    seen[c.camera_index()] = true;
    RIGLOC_CHECK_INPUT(c.keypoints_size() % 2 == 0, where, ".keypoints has ", c.keypoints_size(),
                       " values, must be (x, y) pairs");
    const size_t n = static_cast<size_t>(c.keypoints_size()) / 2;
    RIGLOC_CHECK_INPUT(n <= max_features_per_camera, where, " has ", n,
                       " keypoints, more than the limit of ", max_features_per_camera);
    RIGLOC_CHECK_INPUT(c.descriptors().size() == n * 128, where, ".descriptors has ",
                       c.descriptors().size(), " bytes, expected 128 per keypoint (", n * 128,
                       ")");
    FeatureSet& features = out.cameras[c.camera_index()];
    features.keypoints.assign(c.keypoints().begin(), c.keypoints().end());
    for (size_t k = 0; k < features.keypoints.size(); ++k)
      RIGLOC_CHECK_INPUT(std::isfinite(features.keypoints[k]), where, ".keypoints[", k,
                         "] is not finite");
    features.descriptors.assign(c.descriptors().begin(), c.descriptors().end());
  }
  if (frame.has_exposure()) {
    const v1::ExposureTiming& e = frame.exposure();
    const std::string where = field + ".exposure";
    out.exposure.delay_mean_s = e.delay_mean_s();
    out.exposure.delay_sigma_s = e.delay_sigma_s();
    RIGLOC_CHECK_INPUT(e.has_velocity_mps() == e.has_angular_velocity_deg_s(), where,
                       ": set both velocity_mps and angular_velocity_deg_s, or neither");
    if (e.has_velocity_mps()) {
      RigTwist twist;
      twist.velocity = Eigen::Vector3d(e.velocity_mps().x(), e.velocity_mps().y(), e.velocity_mps().z());
      twist.angular_velocity = Eigen::Vector3d(e.angular_velocity_deg_s().x(), e.angular_velocity_deg_s().y(),
                                               e.angular_velocity_deg_s().z()) *
                               M_PI / 180;
      twist.sigma_velocity = e.velocity_sigma_mps();
      twist.sigma_angular_velocity = e.angular_velocity_sigma_deg_s() * M_PI / 180;
      out.twist = twist;
    }
    CheckExposureTiming(out.exposure, out.twist, where);
  }
  return out;
}

VioMotion FromProto(const v1::VioMotion& motion, const std::string& field) {
  VioMotion parsed;
  parsed.timestamp_prev = motion.timestamp_prev();
  parsed.timestamp_curr = motion.timestamp_curr();
  RIGLOC_CHECK_INPUT(motion.has_prev_rig_from_curr_rig(), field, ".prev_rig_from_curr_rig is missing");
  parsed.prev_rig_from_curr_rig =
      FromProto(motion.prev_rig_from_curr_rig(), field + ".prev_rig_from_curr_rig");
  parsed.sigma_translation = motion.sigma_translation_m();
  parsed.sigma_rotation = motion.sigma_rotation_rad();
  RIGLOC_CHECK_INPUT(std::isfinite(parsed.timestamp_prev) && std::isfinite(parsed.timestamp_curr) &&
                         parsed.timestamp_curr > parsed.timestamp_prev,
                     field, ": timestamp_curr = ", parsed.timestamp_curr,
                     " must be finite and after timestamp_prev = ", parsed.timestamp_prev);
  RIGLOC_CHECK_INPUT(std::isfinite(parsed.sigma_translation) && parsed.sigma_translation >= 0 &&
                         std::isfinite(parsed.sigma_rotation) && parsed.sigma_rotation >= 0,
                     field, ": sigma_translation_m and sigma_rotation_rad must be finite and >= 0");
  return parsed;
}

void ToProto(const VioMotion& motion, v1::VioMotion* out) {
  out->set_timestamp_prev(motion.timestamp_prev);
  out->set_timestamp_curr(motion.timestamp_curr);
  ToProto(motion.prev_rig_from_curr_rig, out->mutable_prev_rig_from_curr_rig());
  out->set_sigma_translation_m(motion.sigma_translation);
  out->set_sigma_rotation_rad(motion.sigma_rotation);
}

void ToProto(const GpsPrior& gps, v1::PosePrior* out) {
  out->mutable_position_in_world()->set_x(gps.position_in_world.x());
  out->mutable_position_in_world()->set_y(gps.position_in_world.y());
  out->mutable_position_in_world()->set_z(gps.position_in_world.z());
  out->set_heading_deg(gps.heading * 180 / M_PI);
}

void ToProto(const PoseUncertainty& uncertainty, google::protobuf::RepeatedField<double>* covariance,
             v1::PoseAccuracy* accuracy) {
  for (int r = 0; r < 6; ++r)
    for (int c = 0; c < 6; ++c) covariance->Add(uncertainty.covariance(r, c));
  accuracy->set_horizontal_m(uncertainty.horizontal_m);
  accuracy->set_vertical_m(uncertainty.vertical_m);
  accuracy->set_heading_deg(uncertainty.heading_rad * 180 / M_PI);
}


std::optional<Matrix6d> CovarianceFromProto(const google::protobuf::RepeatedField<double>& values,
                                            const std::string& field) {
  if (values.empty()) return std::nullopt;
  RIGLOC_CHECK_INPUT(values.size() == 36, field, ": ", values.size(),
                     " values, expected 36 (a 6x6 matrix, row-major)");
  Matrix6d covariance;
  for (int k = 0; k < 36; ++k) {
    RIGLOC_CHECK_INPUT(std::isfinite(values.Get(k)), field, "[", k, "] is not finite");
    covariance(k / 6, k % 6) = values.Get(k);
  }
  RIGLOC_CHECK_INPUT((covariance - covariance.transpose()).cwiseAbs().maxCoeff() <=
                         1e-9 * std::max(1.0, covariance.cwiseAbs().maxCoeff()),
                     field, " is not symmetric");
  return covariance;
}

PoseUncertainty UncertaintyFromProto(const google::protobuf::RepeatedField<double>& values,
                                     const Rigid3d& world_from_rig, const std::string& field) {
  const std::optional<Matrix6d> covariance = CovarianceFromProto(values, field);
  return covariance ? UncertaintyFromCovariance(*covariance, world_from_rig) : PoseUncertainty();
}

}  // namespace rigloc
