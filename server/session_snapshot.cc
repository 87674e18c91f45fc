#include "server/session_snapshot.h"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>

#include "core/util/crc32.h"
#include "core/util/error.h"
#include "rigloc/v1/session_snapshot.pb.h"

namespace rigloc {
namespace {

namespace pb = v1::snapshot;
using Doubles = google::protobuf::RepeatedField<double>;

constexpr char kMagic[4] = {'R', 'L', 'S', 'S'};
constexpr size_t kHeaderSize = 12;

void PutPose(const Rigid3d& pose, Doubles* out) {
  const Eigen::Quaterniond& q = pose.rotation;
  for (double value : {q.w(), q.x(), q.y(), q.z(), pose.translation.x(), pose.translation.y(),
                       pose.translation.z()})
    out->Add(value);
}

// Not through Rigid3d's constructor: the stored rotation is taken as it is, bit for bit.
Rigid3d GetPose(const Doubles& in, const std::string& what) {
  RIGLOC_CHECK_INPUT(in.size() == 7, "session snapshot: ", what, " has ", in.size(),
                     " values, expected 7 (qw qx qy qz tx ty tz)");
  Rigid3d pose;
  pose.rotation = Eigen::Quaterniond(in[0], in[1], in[2], in[3]);
  pose.translation = Eigen::Vector3d(in[4], in[5], in[6]);
  return pose;
}

template <int R, int C>
void PutMatrix(const Eigen::Matrix<double, R, C>& matrix, Doubles* out) {
  for (int r = 0; r < R; ++r)
    for (int c = 0; c < C; ++c) out->Add(matrix(r, c));
}

template <int R, int C>
Eigen::Matrix<double, R, C> GetMatrix(const Doubles& in, const std::string& what) {
  RIGLOC_CHECK_INPUT(in.size() == R * C, "session snapshot: ", what, " has ", in.size(),
                     " values, expected ", R * C);
  Eigen::Matrix<double, R, C> matrix;
  for (int r = 0; r < R; ++r)
    for (int c = 0; c < C; ++c) matrix(r, c) = in[r * C + c];
  return matrix;
}

template <int R, int C>
void PutOptional(const std::optional<Eigen::Matrix<double, R, C>>& matrix, Doubles* out) {
  if (matrix) PutMatrix(*matrix, out);
}

template <int R, int C>
std::optional<Eigen::Matrix<double, R, C>> GetOptional(const Doubles& in, const std::string& what) {
  if (in.empty()) return std::nullopt;
  return GetMatrix<R, C>(in, what);
}

void PutObservations(const std::vector<RayObservation>& observations, pb::Observations* out) {
  out->mutable_camera()->Reserve(observations.size());
  out->mutable_ray_in_cam()->Reserve(3 * observations.size());
  out->mutable_point_in_world()->Reserve(3 * observations.size());
  for (const RayObservation& observation : observations) {
    out->add_camera(observation.camera);
    for (int i = 0; i < 3; ++i) out->add_ray_in_cam(observation.ray_in_cam[i]);
    for (int i = 0; i < 3; ++i) out->add_point_in_world(observation.point_in_world[i]);
  }
}

std::vector<RayObservation> GetObservations(const pb::Observations& in, const std::string& what) {
  const size_t n = in.camera_size();
  RIGLOC_CHECK_INPUT(in.ray_in_cam_size() == static_cast<int>(3 * n) &&
                         in.point_in_world_size() == static_cast<int>(3 * n),
                     "session snapshot: ", what, ": ", n, " cameras but ", in.ray_in_cam_size(),
                     " ray and ", in.point_in_world_size(), " point values (expected 3 each per camera)");
  std::vector<RayObservation> observations(n);
  for (size_t k = 0; k < n; ++k) {
    observations[k].camera = in.camera(k);
    observations[k].ray_in_cam = Eigen::Vector3d(in.ray_in_cam(3 * k), in.ray_in_cam(3 * k + 1), in.ray_in_cam(3 * k + 2));
    observations[k].point_in_world =
        Eigen::Vector3d(in.point_in_world(3 * k), in.point_in_world(3 * k + 1), in.point_in_world(3 * k + 2));
  }
  return observations;
}

void PutMotion(const VioMotion& motion, pb::Motion* out) {
  out->set_timestamp_prev(motion.timestamp_prev);
  out->set_timestamp_curr(motion.timestamp_curr);
  PutPose(motion.prev_rig_from_curr_rig, out->mutable_prev_from_curr());
  out->set_sigma_translation(motion.sigma_translation);
  out->set_sigma_rotation(motion.sigma_rotation);
}

VioMotion GetMotion(const pb::Motion& in, const std::string& what) {
  VioMotion motion;
  motion.timestamp_prev = in.timestamp_prev();
  motion.timestamp_curr = in.timestamp_curr();
  motion.prev_rig_from_curr_rig = GetPose(in.prev_from_curr(), what);
  motion.sigma_translation = in.sigma_translation();
  motion.sigma_rotation = in.sigma_rotation();
  return motion;
}

void PutIntegrated(const IntegratedMotion& motion, pb::Motion* out) {
  PutPose(motion.start_from_end, out->mutable_prev_from_curr());
  out->set_sigma_translation(motion.sigma_translation);
  out->set_sigma_rotation(motion.sigma_rotation);
  out->set_distance(motion.distance);
}

IntegratedMotion GetIntegrated(const pb::Motion& in, const std::string& what) {
  IntegratedMotion motion;
  motion.start_from_end = GetPose(in.prev_from_curr(), what);
  motion.sigma_translation = in.sigma_translation();
  motion.sigma_rotation = in.sigma_rotation();
  motion.distance = in.distance();
  return motion;
}

void PutExposure(const NodeExposure& exposure, pb::Exposure* out) {
  out->set_delay_sigma_s(exposure.delay_sigma_s);
  out->set_delay_mean_s(exposure.delay_mean_s);
  const RigTwist& twist = exposure.twist;
  for (int i = 0; i < 3; ++i) out->add_twist(twist.angular_velocity[i]);
  for (int i = 0; i < 3; ++i) out->add_twist(twist.velocity[i]);
  out->add_twist(twist.sigma_angular_velocity);
  out->add_twist(twist.sigma_velocity);
}

NodeExposure GetExposure(const pb::Exposure& in, const std::string& what) {
  NodeExposure exposure;
  RIGLOC_CHECK_INPUT(in.twist_size() == 8, what, ".twist has ", in.twist_size(), " values, expected 8");
  for (const double value : in.twist())
    RIGLOC_CHECK_INPUT(std::isfinite(value), what, ".twist is not finite");
  RIGLOC_CHECK_INPUT(std::isfinite(in.delay_sigma_s()) && in.delay_sigma_s() >= 0 && in.delay_sigma_s() <= 1 &&
                         std::isfinite(in.delay_mean_s()) && in.delay_mean_s() >= 0 && in.delay_mean_s() <= 1,
                     what, ": delays must be in [0, 1] s");
  exposure.delay_sigma_s = in.delay_sigma_s();
  exposure.delay_mean_s = in.delay_mean_s();
  for (int i = 0; i < 3; ++i) {
    exposure.twist.angular_velocity[i] = in.twist(i);
    exposure.twist.velocity[i] = in.twist(3 + i);
  }
  exposure.twist.sigma_angular_velocity = in.twist(6);
  exposure.twist.sigma_velocity = in.twist(7);
  return exposure;
}

void PutLocalization(const Localization& localization, pb::Localization* out) {
  out->set_timestamp(localization.timestamp);
  PutPose(localization.rig_from_world, out->mutable_rig_from_world());
  PutObservations(localization.observations, out->mutable_observations());
  PutOptional(localization.covariance, out->mutable_covariance());
  if (localization.exposure.delay_mean_s > 0 || localization.exposure.timed())
    PutExposure(localization.exposure, out->mutable_exposure());
}

Localization GetLocalization(const pb::Localization& in, const std::string& what) {
  Localization localization;
  localization.timestamp = in.timestamp();
  localization.rig_from_world = GetPose(in.rig_from_world(), what + ".rig_from_world");
  localization.observations = GetObservations(in.observations(), what + ".observations");
  localization.covariance = GetOptional<6, 6>(in.covariance(), what + ".covariance");
  if (in.has_exposure()) localization.exposure = GetExposure(in.exposure(), what + ".exposure");
  return localization;
}

void PutFront(const FrontEndState& front, pb::FrontEnd* out) {
  for (const VioMotion& motion : front.vio) PutMotion(motion, out->add_vio());
  if (front.candidate) PutLocalization(*front.candidate, out->mutable_candidate());
  for (const Localization& gated : front.gated) PutLocalization(gated, out->add_gated());
  if (front.deferred) PutLocalization(*front.deferred, out->mutable_deferred());
  if (front.gps) {
    pb::GpsFix* gps = out->mutable_gps();
    const PosePrior& prior = front.gps->second;
    gps->set_timestamp(front.gps->first);
    for (int i = 0; i < 3; ++i) gps->add_position_in_world(prior.position_in_world[i]);
    gps->set_heading(prior.heading);
    if (prior.rotation)
      for (double value : {prior.rotation->w(), prior.rotation->x(), prior.rotation->y(), prior.rotation->z()})
        gps->add_rotation(value);
    gps->set_position_uncertainty(prior.position_uncertainty);
    gps->set_heading_uncertainty(prior.heading_uncertainty);
  }
  out->set_gps_sigma_position_m(front.gps_sigmas.position_m);
  out->set_gps_sigma_heading_rad(front.gps_sigmas.heading_rad);
  out->set_current_timestamp(front.current.timestamp);
  out->set_current_source(static_cast<int>(front.current.source));
  PutPose(front.current.world_from_rig, out->mutable_current_world_from_rig());
  out->set_current_seconds_since_node(front.current.seconds_since_node);
  out->set_current_metres_since_node(front.current.metres_since_node);
  PutOptional(front.current_covariance, out->mutable_current_covariance());
  out->set_predicted_prior_failures(front.predicted_prior_failures);
}

FrontEndState GetFront(const pb::FrontEnd& in) {
  FrontEndState front;
  for (int k = 0; k < in.vio_size(); ++k) front.vio.push_back(GetMotion(in.vio(k), "front.vio"));
  if (in.has_candidate()) front.candidate = GetLocalization(in.candidate(), "front.candidate");
  for (int k = 0; k < in.gated_size(); ++k) front.gated.push_back(GetLocalization(in.gated(k), "front.gated"));
  if (in.has_deferred()) front.deferred = GetLocalization(in.deferred(), "front.deferred");
  if (in.has_gps()) {
    const pb::GpsFix& gps = in.gps();
    PosePrior prior;
    RIGLOC_CHECK_INPUT(gps.position_in_world_size() == 3, "session snapshot: front.gps.position_in_world has ",
                       gps.position_in_world_size(), " values, expected 3");
    prior.position_in_world = Eigen::Vector3d(gps.position_in_world(0), gps.position_in_world(1), gps.position_in_world(2));
    prior.heading = gps.heading();
    if (gps.rotation_size() > 0) {
      RIGLOC_CHECK_INPUT(gps.rotation_size() == 4, "session snapshot: front.gps.rotation has ",
                         gps.rotation_size(), " values, expected 4 or none");
      prior.rotation = Eigen::Quaterniond(gps.rotation(0), gps.rotation(1), gps.rotation(2), gps.rotation(3));
    }
    prior.position_uncertainty = gps.position_uncertainty();
    prior.heading_uncertainty = gps.heading_uncertainty();
    front.gps = std::make_pair(gps.timestamp(), prior);
  }
  front.gps_sigmas.position_m = in.gps_sigma_position_m();
  front.gps_sigmas.heading_rad = in.gps_sigma_heading_rad();
  front.current.timestamp = in.current_timestamp();
  RIGLOC_CHECK_INPUT(in.current_source() >= static_cast<int>(PoseSource::kNone) &&
                         in.current_source() <= static_cast<int>(PoseSource::kFused),
                     "session snapshot: front.current_source = ", in.current_source(), " is not a pose source");
  front.current.source = static_cast<PoseSource>(in.current_source());
  front.current.world_from_rig = GetPose(in.current_world_from_rig(), "front.current_world_from_rig");
  front.current.seconds_since_node = in.current_seconds_since_node();
  front.current.metres_since_node = in.current_metres_since_node();
  front.current_covariance = GetOptional<8, 8>(in.current_covariance(), "front.current_covariance");
  front.predicted_prior_failures = in.predicted_prior_failures();
  return front;
}

void PutBack(const BackEndState& back, pb::BackEnd* out,
             std::vector<std::pair<std::string, std::string>>* blobs) {
  for (const WindowNode& node : back.window.nodes) {
    pb::WindowNode* n = out->add_nodes();
    n->set_timestamp(node.timestamp);
    PutPose(node.rig_from_world, n->mutable_rig_from_world());
    pb::Observations observations;
    PutObservations(node.observations, &observations);
    std::string blob;
    observations.SerializeToString(&blob);
    uint64_t bits;
    std::memcpy(&bits, &node.timestamp, sizeof(bits));
    char id[40];
    std::snprintf(id, sizeof(id), "%016llx-%08x", static_cast<unsigned long long>(bits),
                  Crc32(0, blob.data(), blob.size()));
    n->set_observations_id(id);
    blobs->emplace_back(id, std::move(blob));
    PutIntegrated(node.motion_from_previous, n->mutable_motion_from_previous());
    n->set_fixed(node.fixed);
    if (node.exposure.delay_mean_s > 0 || node.exposure.timed()) PutExposure(node.exposure, n->mutable_exposure());
    n->set_delay_offset_s(node.delay_offset_s);
  }
  out->set_vio_scale(back.window.vio_scale);
  out->set_yaw_rate_bias(back.window.yaw_rate_bias);
  if (back.window.prior) {
    const MarginalPrior& prior = *back.window.prior;
    pb::MarginalPrior* p = out->mutable_prior();
    for (double value : {prior.rotation_lin.w(), prior.rotation_lin.x(), prior.rotation_lin.y(), prior.rotation_lin.z()})
      p->add_rotation_lin(value);
    for (int i = 0; i < 3; ++i) p->add_translation_lin(prior.translation_lin[i]);
    p->set_scale_lin(prior.scale_lin);
    p->set_yaw_rate_bias_lin(prior.yaw_rate_bias_lin);
    PutMatrix(prior.sqrt_information, p->mutable_sqrt_information());
    PutMatrix(prior.offset, p->mutable_offset());
  }
  PutOptional(back.window.newest_covariance, out->mutable_newest_covariance());
  PutOptional(back.newest_localization_covariance, out->mutable_newest_localization_covariance());
}

BackEndState GetBack(const pb::BackEnd& in, const std::map<std::string, std::string>& blobs) {
  BackEndState back;
  for (int k = 0; k < in.nodes_size(); ++k) {
    const pb::WindowNode& n = in.nodes(k);
    WindowNode node;
    node.timestamp = n.timestamp();
    node.rig_from_world = GetPose(n.rig_from_world(), "back.nodes.rig_from_world");
    const auto blob = blobs.find(n.observations_id());
    RIGLOC_CHECK_INPUT(blob != blobs.end(), "session snapshot: the observations of window node ", k, " (",
                       n.observations_id(), ") are missing (expired or lost from the store)");
    const size_t dash = n.observations_id().find('-');
    RIGLOC_CHECK_INPUT(dash != std::string::npos &&
                           std::strtoul(n.observations_id().c_str() + dash + 1, nullptr, 16) ==
                               Crc32(0, blob->second.data(), blob->second.size()),
                       "session snapshot: the observations of window node ", k, " (", n.observations_id(),
                       ") do not match their CRC-32 (corrupted)");
    pb::Observations observations;
    RIGLOC_CHECK_INPUT(observations.ParseFromString(blob->second), "session snapshot: the observations of window node ",
                       k, " do not parse");
    node.observations = GetObservations(observations, "back.nodes.observations");
    node.motion_from_previous = GetIntegrated(n.motion_from_previous(), "back.nodes.motion_from_previous");
    node.fixed = n.fixed();
    if (n.has_exposure()) node.exposure = GetExposure(n.exposure(), "back.nodes.exposure");
    node.delay_offset_s = n.delay_offset_s();
    back.window.nodes.push_back(std::move(node));
  }
  back.window.vio_scale = in.vio_scale();
  back.window.yaw_rate_bias = in.yaw_rate_bias();
  if (in.has_prior()) {
    const pb::MarginalPrior& p = in.prior();
    MarginalPrior prior;
    RIGLOC_CHECK_INPUT(p.rotation_lin_size() == 4 && p.translation_lin_size() == 3,
                       "session snapshot: back.prior's linearization point has ", p.rotation_lin_size(),
                       " + ", p.translation_lin_size(), " values, expected 4 + 3");
    prior.rotation_lin = Eigen::Quaterniond(p.rotation_lin(0), p.rotation_lin(1), p.rotation_lin(2), p.rotation_lin(3));
    prior.translation_lin = Eigen::Vector3d(p.translation_lin(0), p.translation_lin(1), p.translation_lin(2));
    prior.scale_lin = p.scale_lin();
    prior.yaw_rate_bias_lin = p.yaw_rate_bias_lin();
    prior.sqrt_information = GetMatrix<8, 8>(p.sqrt_information(), "back.prior.sqrt_information");
    prior.offset = GetMatrix<8, 1>(p.offset(), "back.prior.offset");
    back.window.prior = prior;
  }
  back.window.newest_covariance = GetOptional<8, 8>(in.newest_covariance(), "back.newest_covariance");
  back.newest_localization_covariance =
      GetOptional<6, 6>(in.newest_localization_covariance(), "back.newest_localization_covariance");
  return back;
}

void PutU32(uint32_t value, char* out) {
  for (int i = 0; i < 4; ++i) out[i] = static_cast<char>((value >> (8 * i)) & 0xff);
}

uint32_t GetU32(const char* in) {
  uint32_t value = 0;
  for (int i = 0; i < 4; ++i) value |= static_cast<uint32_t>(static_cast<unsigned char>(in[i])) << (8 * i);
  return value;
}

}  // namespace

EncodedSnapshot EncodeSessionSnapshot(const SessionSnapshot& snapshot) {
  EncodedSnapshot encoded;
  pb::SessionSnapshot message;
  message.set_vehicle_id(snapshot.vehicle_id);
  message.set_rig(snapshot.rig_bytes);
  message.set_mode(static_cast<int>(snapshot.mode));
  message.set_return_inliers(snapshot.return_inliers);
  if (snapshot.ratio) message.set_ratio(*snapshot.ratio);
  message.set_map_frame(snapshot.map_frame);
  message.set_last_tile(snapshot.last_tile);
  message.set_last_tile_map(snapshot.last_tile_map);
  *message.mutable_stats() = snapshot.stats;
  PutFront(snapshot.front, message.mutable_front());
  PutBack(snapshot.back, message.mutable_back(), &encoded.nodes);
  message.set_sequence(snapshot.sequence);
  message.set_written_unix_s(snapshot.written_unix_s);
  std::string payload;
  message.SerializeToString(&payload);
  std::string bytes(kHeaderSize, '\0');
  std::memcpy(bytes.data(), kMagic, 4);
  PutU32(kSessionSnapshotVersion, bytes.data() + 4);
  PutU32(Crc32(0, payload.data(), payload.size()), bytes.data() + 8);
  encoded.bytes = bytes + payload;
  return encoded;
}

namespace {

pb::SessionSnapshot ParseSnapshot(const std::string& bytes) {
  RIGLOC_CHECK_INPUT(bytes.size() >= kHeaderSize, "session snapshot: ", bytes.size(),
                     " bytes, shorter than its ", kHeaderSize, "-byte header");
  RIGLOC_CHECK_INPUT(std::memcmp(bytes.data(), kMagic, 4) == 0,
                     "session snapshot: not a rigloc session snapshot (no 'RLSS' magic)");
  const uint32_t version = GetU32(bytes.data() + 4);
  RIGLOC_CHECK_INPUT(version == kSessionSnapshotVersion, "session snapshot: format version ", version,
                     ", this server reads version ", kSessionSnapshotVersion);
  const uint32_t crc = Crc32(0, bytes.data() + kHeaderSize, bytes.size() - kHeaderSize);
  RIGLOC_CHECK_INPUT(crc == GetU32(bytes.data() + 8), "session snapshot: CRC-32 mismatch (corrupted; ",
                     bytes.size(), " bytes)");
  pb::SessionSnapshot message;
  RIGLOC_CHECK_INPUT(message.ParseFromArray(bytes.data() + kHeaderSize, static_cast<int>(bytes.size() - kHeaderSize)),
                     "session snapshot: the payload does not parse");
  return message;
}

}  // namespace

std::vector<std::string> SnapshotNodeIds(const std::string& bytes) {
  const pb::SessionSnapshot message = ParseSnapshot(bytes);
  std::vector<std::string> ids;
  for (const pb::WindowNode& node : message.back().nodes()) ids.push_back(node.observations_id());
  return ids;
}

SessionSnapshot DecodeSessionSnapshot(const std::string& bytes, const std::map<std::string, std::string>& node_blobs) {
  const pb::SessionSnapshot message = ParseSnapshot(bytes);
  SessionSnapshot snapshot;
  snapshot.vehicle_id = message.vehicle_id();
  snapshot.rig_bytes = message.rig();
  RIGLOC_CHECK_INPUT(message.mode() >= static_cast<int>(LocalizationMode::kRig) &&
                         message.mode() <= static_cast<int>(LocalizationMode::kActiveSearchMono),
                     "session snapshot: mode = ", message.mode(), " is not a localization mode");
  snapshot.mode = static_cast<LocalizationMode>(message.mode());
  snapshot.return_inliers = message.return_inliers();
  if (message.has_ratio()) snapshot.ratio = message.ratio();
  snapshot.map_frame = message.map_frame();
  snapshot.last_tile = message.last_tile();
  snapshot.last_tile_map = message.last_tile_map();
  snapshot.stats = message.stats();
  snapshot.front = GetFront(message.front());
  snapshot.back = GetBack(message.back(), node_blobs);
  for (const pb::WindowNode& node : message.back().nodes()) snapshot.node_ids.push_back(node.observations_id());
  snapshot.sequence = message.sequence();
  snapshot.written_unix_s = message.written_unix_s();
  return snapshot;
}

}  // namespace rigloc
