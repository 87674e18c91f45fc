// The cheap front end of the pose fusion (core/fusion/pose_fusion.h): the VIO buffer, the GPS
// fix, the consistency gate with its candidate, gated and deferred localizations, and the
// camera-rate pose = the newest window node (from the back end's snapshot) composed with the
// VIO since. Every call costs at most an integration over the VIO since the newest node; none
// solves anything. The gate's decision comes back as a WindowCommand for the back end
// (window_back_end.h), which publishes a new snapshot when it has applied it.
//
// Plausibility (beyond the paper; what a client sends must not make work unbounded): a VIO
// motion faster than max_vio_speed_mps, turning faster than max_vio_turn_rate_deg_s or spanning
// more than max_vio_interval_s is refused with an error naming the field, and so is a GPS fix
// older than the previous one. Predicted priors are capped at the API's own bounds.
//
// Not thread-safe: its owner serializes the calls (the server's Session holds it under a lock
// that is never held during a localization or a solve).
#pragma once

#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "core/fusion/vio_buffer.h"
#include "core/fusion/window_back_end.h"
#include "core/pose/pose_uncertainty.h"
#include "core/prior/pose_prior.h"

namespace rigloc {

struct PoseFusionOptions {
  SlidingWindowOptions window;
  // Consistency gate: a localization is accepted when its deviation from the VIO prediction
  // from the newest node, e = [dtheta; dp] (PoseErrorInRig), has a Mahalanobis distance
  // e^T S^-1 e <= gate_chi_square (chi-square of 6 dof at 99.73 %, the 3 sigma of 6 dof), with
  // S = the prediction's covariance (the newest node's, propagated with the VIO) + the
  // localization's own + a floor for what neither models: sigmas of gate_rotation_deg and
  // gate_position_m + gate_position_per_metre * distance, each divided by sqrt(gate_chi_square)
  // (so that a deviation of only that much in one axis is just accepted).
  double gate_position_m = 1.0;
  double gate_position_per_metre = 0.03;
  double gate_rotation_deg = 3.0;
  double gate_chi_square = 20.06;
  // Consecutive gated localizations that agree with each other and restart the window.
  int restart_after = 3;
  // VIO-predicted prior, the predicted pose's whole orientation (PosePrior::rotation):
  // d = max(prior_position_m, prior_sigmas * sigma_p) and theta = max(prior_heading_deg,
  // prior_sigmas * sigma_r), sigma_p the largest position sigma and sigma_r the largest rotation
  // sigma (about any axis) of the propagated covariance. Without a
  // covariance: d = prior_position_m + prior_position_per_metre * distance since the newest node,
  // theta = prior_heading_deg + prior_heading_per_second_deg * time since. Capped at the API's
  // bounds (d <= 10 km, theta <= 180 deg).
  bool predict_prior = true;
  double prior_sigmas = 5.0;
  double prior_position_m = 5.0;
  double prior_position_per_metre = 0.05;
  double prior_heading_deg = 3.0;
  double prior_heading_per_second_deg = 0.5;
  // Before tracking the pose is the GPS fix's, levelled: its roll and pitch sigma, degrees.
  double gps_tilt_sigma_deg = 5.0;
  // After this many consecutive failed localizations with a predicted prior, use GPS instead.
  int prior_fallback_after = 2;
  // A GPS fix is used (for priors and the pose before tracking) up to this age, seconds.
  double max_gps_age = 5.0;
  // VIO kept behind the latest motion, seconds (and always back to the newest node, up to
  // max_vio_motions).
  double vio_history = 30.0;
  size_t max_vio_motions = 36000;
  // Plausibility of one VIO motion: |translation| <= max_vio_speed_mps * dt + 1 m, rotation
  // angle <= max_vio_turn_rate_deg_s * dt + 5 deg, dt <= max_vio_interval_s. Defaults fit any
  // road vehicle (100 m/s = 360 km/h; 360 deg/s) with room for VIO jitter.
  double max_vio_speed_mps = 100;
  double max_vio_turn_rate_deg_s = 360;
  double max_vio_interval_s = 60;

  bool IsValid(std::string* error) const;
};

enum class PoseSource {
  kNone,     // nothing yet (no localization, no recent GPS)
  kGps,      // the latest GPS fix propagated with VIO (before tracking started)
  kFused,    // the newest optimized node composed with VIO
};
std::string PoseSourceName(PoseSource source);

struct FusedPose {
  double timestamp = 0;
  PoseSource source = PoseSource::kNone;
  Rigid3d world_from_rig;
  double seconds_since_node = 0;  // kFused: age of the newest node
  double metres_since_node = 0;
  // How far to trust it (core/pose/pose_uncertainty.h): kFused, the newest node's marginal
  // covariance propagated with the VIO since; kGps, the fix's stated sigmas propagated likewise.
  PoseUncertainty uncertainty;
};

enum class FusionDecision {
  kAccepted,      // added to the window (and the window optimized)
  kCandidate,     // held until the next localization confirms it (tracking not started)
  kGated,         // inconsistent with the VIO prediction: not used
  kRestarted,     // gated localizations agreed with each other: the window restarted from them
  kDeferred,      // VIO has not reached its timestamp yet; processed when it does
  kStale,         // not newer than the newest node: not used
};
std::string FusionDecisionName(FusionDecision decision);

struct FusionUpdate {
  FusionDecision decision = FusionDecision::kCandidate;
  double timestamp = 0;             // of the localization
  double position_deviation_m = 0;  // from the VIO prediction (when there was one)
  double rotation_deviation_deg = 0;
  // The gate's decision: the Mahalanobis distance of the deviation and its threshold
  // (sqrt(gate_chi_square)); 0 when there was no prediction.
  double gate_distance = 0;
  double gate_threshold = 0;
  WindowSolveSummary solve;         // when the window was optimized
};

// An accepted localization with its inliers, as the gate sees it.
struct Localization {
  double timestamp = 0;
  Rigid3d rig_from_world;
  std::vector<RayObservation> observations;
  std::optional<Matrix6d> covariance;  // its own (LocalizationResult::uncertainty), if known
  // A long exposure (issue 22): the rays are at the exposure, `timestamp` is the frame's plus
  // the stated mean delay; the window estimates the offset within delay_sigma_s (NodeExposure).
  NodeExposure exposure;
};

// The 1-sigma figures of a GPS fix; 0: a third of the fix's bounds (d, theta).
struct GpsSigmas {
  double position_m = 0;
  double heading_rad = 0;
};

// The random walks of the VIO scale (per sqrt(s)) and yaw-rate bias (rad/s per sqrt(s)), as the
// window applies them when it marginalizes (SlidingWindowOptions; 0 for a state not estimated).
struct VioWalks {
  double scale = 0;
  double yaw_rate_bias = 0;
};

// The covariance of [dtheta; dp; s; b] (StateCovariance) of a pose propagated from `start`
// over a VIO motion: `corrected` = the motion start_from_end corrected by `scale` and the
// yaw-rate bias (CorrectVioMotion) over `dt` seconds, with its own per-axis white-noise sigmas
// (first order; the scale and bias are constant over the motion, and walk by `walks` after it).
StateCovariance PropagateStateCovariance(const StateCovariance& start, const Rigid3d& corrected,
                                         double scale, double dt, double sigma_translation,
                                         double sigma_rotation, const VioWalks& walks = {});

// Everything a FusionFrontEnd holds besides its options (a session snapshot's): the VIO it
// keeps, the localizations it holds, the GPS fix, the camera-rate pose and its covariance.
struct FrontEndState {
  std::deque<VioMotion> vio;  // State(): only from the oldest instant still integrated on
  std::optional<Localization> candidate;
  std::vector<Localization> gated;
  std::optional<Localization> deferred;
  std::optional<std::pair<double, PosePrior>> gps;  // timestamp, fix
  GpsSigmas gps_sigmas;
  FusedPose current;  // its uncertainty is recomputed on restore (a function of the rest)
  std::optional<StateCovariance> current_covariance;
  int predicted_prior_failures = 0;
};

class FusionFrontEnd {
 public:
  // Throws InputError for invalid options or rig. `snapshot`: the back end's initial one.
  FusionFrontEnd(const RigCalibration& rig, PoseFusionOptions options,
                 std::shared_ptr<const WindowSnapshot> snapshot);

  // Adds a VIO motion (throws InputError naming `field` for a bad, implausible or out-of-order
  // one) and returns the fused pose at its end.
  FusedPose AddVio(const VioMotion& motion, const std::string& field = "vio");
  // A GPS fix with its bounds (must have passed PosePrior::Check). Throws InputError for a
  // non-finite timestamp or one before the previous fix's.
  void AddGps(double timestamp, const PosePrior& gps, const std::string& field = "gps",
              GpsSigmas sigmas = {});

  struct Decision {
    FusionUpdate update;
    WindowCommand command;  // for the back end; then Publish its snapshot
  };
  // The consistency gate for a localization (throws InputError for non-finite input). A
  // localization ahead of the VIO is held (kDeferred, replacing an older held one) until
  // TakeReleasable() hands it back.
  Decision Decide(Localization localization);
  // Whether the VIO now covers the held localization.
  bool HasReleasable() const;
  // The held localization, once the VIO covers it.
  std::optional<Localization> TakeReleasable();
  // Adopts the back end's snapshot after a command and recomputes the camera-rate pose.
  void Publish(std::shared_ptr<const WindowSnapshot> snapshot);

  // Reports a frame localized with a predicted prior (PriorFor) that gave no pose: after
  // prior_fallback_after of them in a row (or gated localizations), priors come from GPS again.
  void ReportPredictedPriorFailure() { ++predicted_prior_failures_; }

  // The pose at the latest VIO time.
  FusedPose Current() const { return current_; }
  // The prior for a frame at `timestamp`: predicted from the fused state, else from a recent GPS
  // fix (its own bounds), else none. `predicted` tells which.
  std::optional<PosePrior> PriorFor(double timestamp, bool* predicted = nullptr) const;

  // The state, and its restoration next to the back end's restored `snapshot`: the same front
  // end, bit for bit. Restore throws InputError naming what does not fit (a camera index outside
  // the rig, a non-finite value, VIO out of order) and then leaves the front end as it was.
  FrontEndState State() const;
  void Restore(FrontEndState state, std::shared_ptr<const WindowSnapshot> snapshot);

  bool tracking() const { return snapshot_->tracking; }
  // The rig's twist at `timestamp` from the VIO held (VioTwistAt: the mean over the motions
  // within 0.2 s of it; velocities corrected by the window's VIO scale); nullopt when the VIO
  // covers less than 10 ms there.
  std::optional<RigTwist> TwistAt(double timestamp) const;

  // The end of the latest VIO motion held (0: none).
  double latest_vio_time() const { return vio_.latest_time(); }
  const WindowSnapshot& snapshot() const { return *snapshot_; }
  const PoseFusionOptions& options() const { return options_; }

 private:
  FusionUpdate Process(Localization localization, WindowCommand* command);
  // Whether `later` agrees with `earlier` composed with the VIO between them.
  bool Consistent(const Localization& earlier, const Localization& later, FusionUpdate* update) const;
  bool Consistent(const Rigid3d& predicted_world_from_rig,
                  const std::optional<StateCovariance>& predicted_covariance,
                  const IntegratedMotion& motion, const Localization& localization,
                  FusionUpdate* update) const;
  // The uncertainty of current_ from current_covariance_ (the VIO's own sigmas since, not the
  // window's drift floors).
  void UpdateCurrentUncertainty();
  StateCovariance GpsCovariance() const;
  VioWalks Walks() const;  // the window's walks of the states it estimates
  void Restart(std::vector<Localization> localizations, WindowCommand* command);
  void CheckPlausible(const VioMotion& motion, const std::string& field) const;
  void TrimVio();

  size_t num_cameras_;
  PoseFusionOptions options_;
  std::shared_ptr<const WindowSnapshot> snapshot_;
  VioBuffer vio_;
  std::optional<Localization> candidate_;
  std::vector<Localization> gated_;
  std::optional<Localization> deferred_;
  std::optional<std::pair<double, PosePrior>> gps_;  // timestamp, fix
  GpsSigmas gps_sigmas_;
  FusedPose current_;
  // current_'s covariance propagated step by step (without the drift floors), if known.
  std::optional<StateCovariance> current_covariance_;
  int predicted_prior_failures_ = 0;
};

}  // namespace rigloc
