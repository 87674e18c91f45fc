// A pose where the features were taken, moved to the frame's timestamp (beyond the paper;
// issue 22). A long exposure's features show the rig where it was in the middle of the
// exposure, some delay after the frame's timestamp; the localization finds that pose, and no
// estimate from one frame's features can see the delay. A client that states the delay's mean
// and standard deviation (ExposureTiming, core/types/frame.h) and the rig's twist gets the pose
// at its timestamp, with the delay's uncertainty in its covariance:
//
//   rig_t_from_rig_(t+tau) = (Exp(tau w), tau v)   (the twist over the delay, first order: a
//                                                    turning rig's arc, off by tau^2 |w| |v| / 2)
//   world_from_rig_t = world_from_rig_exposure * (Exp(mu w), mu v)^-1
//   Sigma_t = A Sigma_exposure A^T + sigma^2 [w; v] [w; v]^T + (mu^2 + sigma^2) Sigma_twist
//
// with A the transport of the right perturbation (RightPerturbationTransport). The second term
// is the pose's error along the motion from a delay that differs from its mean, the third the
// twist's own error over the delay (first order).
#pragma once

#include <optional>
#include <string>

#include "core/geometry/rigid3.h"
#include "core/pose/pose_uncertainty.h"
#include "core/types/frame.h"

namespace rigloc {

// Limits of what a client may state: delays in [0, 1] s, speeds up to 100 m/s, turn rates up to
// 360 deg/s, their sigmas in [0, 100] m/s and [0, 360] deg/s, all finite. Throws InputError
// naming `field` (e.g. "frame.exposure").
constexpr double kMaxExposureDelayS = 1.0;
constexpr double kMaxTwistSpeedMps = 100.0;
constexpr double kMaxTwistTurnRateRadS = 2 * 3.14159265358979323846;
void CheckExposureTiming(const ExposureTiming& timing, const std::optional<RigTwist>& twist,
                         const std::string& field);

// rig_t_from_rig_(t+tau) under the twist, first order (above).
Rigid3d MotionOverDelay(const RigTwist& twist, double tau);

// The covariance the delay's spread adds to the pose at the timestamp: sigma^2 [w; v][w; v]^T,
// plus the twist's own per-axis variances times E[delay^2] = mu^2 + sigma^2.
Matrix6d ExposureDelayCovariance(const ExposureTiming& timing, const RigTwist& twist);

// Moves `world_from_rig` (the pose at the exposure) to the frame's timestamp and, when valid,
// its uncertainty with it (the accuracies recomputed). A timing that is not stated changes
// nothing.
void MoveToFrameTimestamp(const ExposureTiming& timing, const RigTwist& twist, Rigid3d* world_from_rig,
                          PoseUncertainty* uncertainty);

}  // namespace rigloc
