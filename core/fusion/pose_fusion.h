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
//
// Two parts (docs/ARCHITECTURE.md, "Sessions"): FusionFrontEnd (fusion_front_end.h: VIO, GPS,
// gate, camera-rate pose; cheap) and WindowBackEnd (window_back_end.h: the window and its
// solve), joined by an immutable WindowSnapshot. The server runs them on different threads;
// PoseFusion runs both on the caller's thread, one call after the other, for offline use
// (benchmarks, tests) with the same results.
// Not thread-safe.
#pragma once

#include <functional>
#include <memory>
#include <optional>
#include <vector>

#include "core/fusion/fusion_front_end.h"
#include "core/fusion/window_back_end.h"

namespace rigloc {

class PoseFusion {
 public:
  // Throws InputError for invalid options or rig.
  PoseFusion(const RigCalibration& rig, PoseFusionOptions options);

  // Adds a VIO motion (throws InputError for a bad, implausible or out-of-order one) and returns
  // the fused pose at its end. A deferred localization the motion releases is processed here;
  // its update goes to `released`.
  FusedPose AddVio(const VioMotion& motion, std::vector<FusionUpdate>* released = nullptr);
  // Adds an accepted localization with its inliers (and its own covariance, if known): the
  // gate, then the window and its solve. Throws InputError for non-finite input.
  FusionUpdate AddLocalization(double timestamp, const Rigid3d& rig_from_world,
                               std::vector<RayObservation> observations,
                               std::optional<Matrix6d> covariance = std::nullopt);
  void ReportPredictedPriorFailure() { front_.ReportPredictedPriorFailure(); }
  void AddGps(double timestamp, const PosePrior& gps, GpsSigmas sigmas = {}) {
    front_.AddGps(timestamp, gps, "gps fix", sigmas);
  }

  FusedPose Current() const { return front_.Current(); }
  std::optional<PosePrior> PriorFor(double timestamp, bool* predicted = nullptr) const {
    return front_.PriorFor(timestamp, predicted);
  }
  bool tracking() const { return front_.tracking(); }
  const SlidingWindow& window() const { return back_.window(); }

 private:
  FusionUpdate Run(FusionFrontEnd::Decision decision);

  WindowBackEnd back_;
  FusionFrontEnd front_;
};

// Runs a gate decision's command on the back end and hands its snapshot to `publish` (which
// calls FusionFrontEnd::Publish): once the window changed (so the camera-rate pose uses the new
// node at once), and again after the solve. Fills decision->update.solve. PoseFusion publishes
// directly; the server's session takes its front end's lock only inside `publish`.
void ApplyDecision(WindowBackEnd* back, FusionFrontEnd::Decision* decision,
                   const std::function<void(std::shared_ptr<const WindowSnapshot>)>& publish);

}  // namespace rigloc
