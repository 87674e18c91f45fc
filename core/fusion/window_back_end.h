// The back end of the pose fusion (core/fusion/pose_fusion.h): the sliding window, changed only
// by the commands the front end's consistency gate issues, and an immutable snapshot of its
// newest state that the front end reads on every VIO update.
//
// Ownership: a WindowBackEnd has one owner thread at a time (in the server, the session's
// strand; offline, PoseFusion's caller). The snapshot it publishes is a shared_ptr to const, so
// any thread may hold and read one while the back end goes on.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <vector>

#include "core/fusion/sliding_window.h"
#include "core/pose/pose_uncertainty.h"

namespace rigloc {

// What the front end needs of the window: its newest node and the VIO corrections.
struct WindowSnapshot {
  bool tracking = false;  // the window has nodes
  double newest_timestamp = 0;
  Rigid3d newest_rig_from_world;
  double vio_scale = 1;
  double yaw_rate_bias = 0;  // rad/s
  // The covariance of [dtheta; dp] of the newest node (right perturbation of its world_from_rig
  // in its rig frame), the scale and the bias: the window's marginal after a solve; between a
  // node's arrival and the solve, the node's own localization covariance (scale and bias rows
  // zero); nullopt when neither is known.
  std::optional<StateCovariance> newest_covariance;

  // A VIO motion over dt seconds corrected by this scale and yaw-rate bias (CorrectVioMotion).
  Rigid3d CorrectVio(const Rigid3d& start_from_end, double dt) const;
};

// A localization entering the window, with the VIO motion from the node before it.
struct NodeToAdd {
  double timestamp = 0;
  Rigid3d rig_from_world;
  std::vector<RayObservation> observations;
  IntegratedMotion motion_from_previous;  // unused for the first node of a restart
  std::optional<Matrix6d> covariance;     // the localization's own (pose_uncertainty.h)
  NodeExposure exposure;                  // its exposure timing (sliding_window.h)
};

// What the consistency gate decided to do to the window.
struct WindowCommand {
  enum class Kind {
    kNone,     // nothing
    kAppend,   // add nodes[0] after the newest node
    kRestart,  // clear, then add all of nodes
    kClear,    // a gap in the VIO: nothing links the window to what follows
  };
  Kind kind = Kind::kNone;
  std::vector<NodeToAdd> nodes;
  bool needs_solve() const { return kind == Kind::kAppend || kind == Kind::kRestart; }
};

// Everything a WindowBackEnd holds (a session snapshot's).
struct BackEndState {
  SlidingWindowState window;
  std::optional<Matrix6d> newest_localization_covariance;
};

class WindowBackEnd {
 public:
  // Throws InputError for invalid options or rig.
  WindowBackEnd(const RigCalibration& rig, SlidingWindowOptions options);

  // Changes the window (no solve) and publishes its snapshot.
  void Apply(WindowCommand command);
  // Optimizes the window; publishes the snapshot when the solution is usable.
  WindowSolveSummary Optimize();

  // The state, and its restoration, which publishes the snapshot the state had. Restore throws
  // InputError (SlidingWindow::Restore) and then leaves the back end as it was.
  BackEndState State() const { return BackEndState{window_.State(), newest_localization_covariance_}; }
  void Restore(BackEndState state);

  std::shared_ptr<const WindowSnapshot> snapshot() const { return snapshot_; }
  const SlidingWindow& window() const { return window_; }

 private:
  // `drift`: the scale's and bias' covariance to state for a node not yet solved (the last
  // solve's, unless the window was cleared; their priors when none).
  void Publish(const std::optional<Eigen::Matrix2d>& drift = std::nullopt);

  SlidingWindow window_;
  std::shared_ptr<const WindowSnapshot> snapshot_;
  std::optional<Matrix6d> newest_localization_covariance_;
};

}  // namespace rigloc
