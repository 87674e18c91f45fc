// Per-vehicle fusion of VIO with localizations (Geppert et al. 2019, "Pose fusion with VIO"),
// giving drift-free poses at camera rate:
//   - every accepted localization becomes a node of the sliding window (SlidingWindow, eq. 2),
//     linked to the previous node by the VIO motion integrated between them, and the window is
//     optimized;
//   - the camera-rate pose is the newest optimized node composed with the VIO motion since;
//   - a localization is first checked against the VIO prediction from the newest node (the
//     consistency gate), so a wrong localization does not pull the trajectory; when several
//     consecutive localizations agree with each other but not with the state, the state was
//     wrong and the window restarts from them;
//   - tracking starts from two consecutive localizations that agree through the VIO; until then
//     the pose comes from the latest GPS fix propagated with VIO, flagged as such;
//   - beyond the paper, the state predicts a pose prior for the next frame with bounds derived
//     from the distance driven since the newest node (PriorFor).
// Not thread-safe: a session serializes its calls.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "core/fusion/sliding_window.h"
#include "core/fusion/vio_buffer.h"
#include "core/prior/pose_prior.h"

namespace rigloc {

struct PoseFusionOptions {
  SlidingWindowOptions window;
  // Consistency gate: a localization is accepted when it is within
  //   gate_position_m + gate_position_per_metre * distance (+ 3 sigma of the VIO) and
  //   gate_rotation_deg + 3 sigma   of the VIO prediction from the newest node.
  double gate_position_m = 1.0;
  double gate_position_per_metre = 0.03;
  double gate_rotation_deg = 3.0;
  // Consecutive gated localizations that agree with each other and restart the window.
  int restart_after = 3;
  // VIO-predicted prior: d = prior_position_m + prior_position_per_metre * distance since the
  // newest node, theta = prior_heading_deg + prior_heading_per_second_deg * time since.
  bool predict_prior = true;
  double prior_position_m = 5.0;
  double prior_position_per_metre = 0.05;
  double prior_heading_deg = 3.0;
  double prior_heading_per_second_deg = 0.5;
  // After this many consecutive failed localizations with a predicted prior, use GPS instead.
  int prior_fallback_after = 2;
  // A GPS fix is used (for priors and the pose before tracking) up to this age, seconds.
  double max_gps_age = 5.0;
  // VIO kept behind the latest motion, seconds (and always back to the newest node, up to
  // max_vio_motions).
  double vio_history = 30.0;
  size_t max_vio_motions = 36000;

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
  double position_deviation_m = 0;  // from the VIO prediction (when there was one)
  double rotation_deviation_deg = 0;
  WindowSolveSummary solve;         // when the window was optimized
  std::vector<FusionUpdate> released;  // deferred localizations processed by this call
};

class PoseFusion {
 public:
  // Throws InputError for invalid options or rig.
  PoseFusion(const RigCalibration& rig, PoseFusionOptions options);

  // Adds a VIO motion (throws InputError for a bad or out-of-order one) and returns the fused
  // pose at its end. `released` receives the updates of deferred localizations it released.
  FusedPose AddVio(const VioMotion& motion, std::vector<FusionUpdate>* released = nullptr);
  // Adds an accepted localization with its inliers. Throws InputError for non-finite input.
  // With optimize = false the window changes but is not optimized: the caller may optimize a copy
  // outside its lock (window(), window_generation()) and hand it back with AdoptWindow, so that
  // VIO updates are not held up by the solve.
  FusionUpdate AddLocalization(double timestamp, const Rigid3d& rig_from_world,
                               std::vector<RayObservation> observations, bool optimize = true);
  // Takes an optimized copy of the window if the window did not change since the copy was made.
  bool AdoptWindow(SlidingWindow optimized, uint64_t generation);
  uint64_t window_generation() const { return window_generation_; }
  // Whether the last AddLocalization changed the window without optimizing it.
  bool needs_optimization() const { return needs_optimization_; }
  // Reports a frame localized with a predicted prior (PriorFor) that gave no pose: after
  // prior_fallback_after of them in a row (or gated localizations), priors come from GPS again.
  void ReportPredictedPriorFailure() { ++predicted_prior_failures_; }
  // A GPS fix with its bounds (must have passed PosePrior::Check).
  void AddGps(double timestamp, const PosePrior& gps);

  // The pose at the latest VIO time.
  FusedPose Current() const;
  // The prior for a frame at `timestamp`: predicted from the fused state, else from a recent GPS
  // fix (its own bounds), else none. `predicted` tells which.
  std::optional<PosePrior> PriorFor(double timestamp, bool* predicted = nullptr) const;

  bool tracking() const { return !window_.empty(); }
  const SlidingWindow& window() const { return window_; }
  size_t num_nodes_added() const { return nodes_added_; }

 private:
  struct Pending {
    double timestamp;
    Rigid3d rig_from_world;
    std::vector<RayObservation> observations;
  };
  FusionUpdate Process(Pending localization);
  // Whether `later` agrees with `earlier` composed with the VIO between them.
  bool Consistent(const Pending& earlier, const Pending& later, FusionUpdate* update) const;
  bool Consistent(const Rigid3d& predicted_world_from_rig, const IntegratedMotion& motion,
                  const Rigid3d& rig_from_world, FusionUpdate* update) const;
  void Restart(std::vector<Pending> localizations, FusionUpdate* update);
  void UpdateCurrent();
  WindowSolveSummary OptimizeWindow();

  RigCalibration rig_;
  PoseFusionOptions options_;
  SlidingWindow window_;
  VioBuffer vio_;
  std::optional<Pending> candidate_;
  std::vector<Pending> gated_;
  std::optional<Pending> deferred_;
  std::optional<std::pair<double, PosePrior>> gps_;  // timestamp, fix
  FusedPose current_;
  size_t nodes_added_ = 0;
  int predicted_prior_failures_ = 0;
  uint64_t window_generation_ = 0;
  bool optimize_ = true;
  bool needs_optimization_ = false;
};

}  // namespace rigloc
