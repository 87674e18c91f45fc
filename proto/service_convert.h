// The API's one conversion layer, part 2: the service's requests and results, which need the
// localizer's and the fusion's types (part 1, proto/convert.h, has what a client needs: geometry,
// rigs, frames, VIO, GPS, covariances). Two libraries (rigloc_api_service, rigloc_api) so that a
// client does not link the localizer.
#pragma once

#include <optional>
#include <string>

#include "core/fusion/pose_fusion.h"
#include "core/geometry/geodetic.h"
#include "core/localizer/localizer.h"
#include "rigloc/v1/rigloc.pb.h"

namespace rigloc {

// An API prior, in the map frame or in WGS84 through the map's geodetic origin. Throws
// InputError naming `field` and the rule it broke.
PosePrior PriorFromProto(const v1::PosePrior& prior, const std::optional<Geodetic>& origin,
                         const std::string& field);

// UNSPECIFIED gives `fallback`; throws InputError for an unknown value.
LocalizationMode ModeFromProto(v1::LocalizationMode mode, LocalizationMode fallback,
                               const std::string& field);

// A Localize request, converted and checked field by field (the service's and the fuzz
// target's one path). Throws InputError naming the field.
struct LocalizeInput {
  RigCalibration rig;
  RigFrame frame;
  std::optional<PosePrior> prior;
  LocalizationMode mode = LocalizationMode::kRig;
  bool return_inliers = true;
  std::optional<double> ratio;  // the request's own 2D->3D ratio test
};
// LocalizeOptions.ratio, if set; throws InputError naming `field` outside (0, 1].
std::optional<double> RatioFromProto(const v1::LocalizeOptions& options, const std::string& field);
LocalizeInput LocalizeInputFromProto(const v1::LocalizeRequest& request,
                                     const std::optional<Geodetic>& origin,
                                     LocalizationMode fallback_mode, size_t max_features_per_camera);

void ToProto(const LocalizationResult& result, double timestamp, bool return_inliers,
             v1::LocalizeResponse* out);
void ToProto(const FusedPose& pose, v1::FusedPose* out);
v1::FusionDecision ToProto(FusionDecision decision);

}  // namespace rigloc
