// The API's one conversion layer, part 1: rigloc.v1 messages to and from rigloc's types for what
// a client and the server both handle (part 2, proto/service_convert.h, has the server's results).
// FromProto functions validate and throw InputError with the path of the offending field (e.g.
// "rig.cameras[1].params").
#pragma once

#include <optional>
#include <string>

#include "core/geometry/rig.h"
#include "core/io/query_format.h"
#include "core/pose/pose_uncertainty.h"
#include "rigloc/v1/rigloc.pb.h"

namespace rigloc {

void ToProto(const Rigid3d& transform, v1::Rigid3* out);
Rigid3d FromProto(const v1::Rigid3& transform, const std::string& field);

void ToProto(const RigCalibration& rig, v1::RigCalibration* out);
RigCalibration FromProto(const v1::RigCalibration& rig, const std::string& field);

void ToProto(const RigFrame& frame, v1::RigFrame* out);
// Validates against the rig: one entry per camera, sizes, finiteness, per-camera limits.
RigFrame FromProto(const v1::RigFrame& frame, const RigCalibration& rig, const std::string& field,
                   size_t max_features_per_camera);

// A GPS fix as a map-frame prior: position and heading (degrees); the bounds are left unset, so
// the server's defaults (50 m, 10 deg) apply.
void ToProto(const GpsPrior& gps, v1::PosePrior* out);

// Throws InputError naming `field` for non-finite values or a bad interval.
VioMotion FromProto(const v1::VioMotion& motion, const std::string& field);
void ToProto(const VioMotion& motion, v1::VioMotion* out);

// A pose's covariance (36 doubles, row-major, rig-frame [rotation; translation]) and its 68 %
// accuracies, as in LocalizeResponse and FusedPose.
void ToProto(const PoseUncertainty& uncertainty, google::protobuf::RepeatedField<double>* covariance,
             v1::PoseAccuracy* accuracy);
// nullopt when the message has no covariance; throws InputError naming `field` unless it has 36
// finite values forming a symmetric matrix.
std::optional<Matrix6d> CovarianceFromProto(const google::protobuf::RepeatedField<double>& values,
                                            const std::string& field);
// The covariance with its accuracies derived at `world_from_rig`; invalid (valid = false) when the
// message has none.
PoseUncertainty UncertaintyFromProto(const google::protobuf::RepeatedField<double>& values,
                                     const Rigid3d& world_from_rig, const std::string& field);

}  // namespace rigloc
