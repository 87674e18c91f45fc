#include "core/fusion/window_back_end.h"

#include <cmath>

#include "core/util/error.h"

namespace rigloc {

Rigid3d WindowSnapshot::CorrectVio(const Rigid3d& start_from_end, double dt) const {
  return CorrectedVio(start_from_end, dt, vio_scale, yaw_rate_bias);
}

WindowBackEnd::WindowBackEnd(const RigCalibration& rig, SlidingWindowOptions options)
    : window_(rig, options) {
  Publish();
}

void WindowBackEnd::Apply(WindowCommand command) {
  std::optional<Eigen::Matrix2d> drift;
  if (snapshot_ && snapshot_->newest_covariance) drift = snapshot_->newest_covariance->bottomRightCorner<2, 2>();
  switch (command.kind) {
    case WindowCommand::Kind::kNone:
      return;
    case WindowCommand::Kind::kClear:
      window_.Clear();
      newest_localization_covariance_.reset();
      drift.reset();
      break;
    case WindowCommand::Kind::kRestart:
      window_.Clear();
      drift.reset();
      [[fallthrough]];
    case WindowCommand::Kind::kAppend:
      for (NodeToAdd& node : command.nodes) {
        window_.AddNode(node.timestamp, node.rig_from_world, std::move(node.observations),
                        node.motion_from_previous, node.exposure);
        newest_localization_covariance_ = node.covariance;
      }
      break;
  }
  Publish(drift);
}

WindowSolveSummary WindowBackEnd::Optimize() {
  const WindowSolveSummary summary = window_.Optimize();
  if (summary.usable) Publish();
  return summary;
}

void WindowBackEnd::Restore(BackEndState state) {
  if (state.newest_localization_covariance)
    RIGLOC_CHECK_INPUT(state.newest_localization_covariance->allFinite(),
                       "window: the newest localization's covariance is not finite");
  window_.Restore(std::move(state.window));
  newest_localization_covariance_ = state.newest_localization_covariance;
  Publish();
}

void WindowBackEnd::Publish(const std::optional<Eigen::Matrix2d>& drift) {
  auto snapshot = std::make_shared<WindowSnapshot>();
  snapshot->tracking = !window_.empty();
  if (!window_.empty()) {
    snapshot->newest_timestamp = window_.newest().timestamp;
    snapshot->newest_rig_from_world = window_.newest().rig_from_world;
    if (window_.newest_covariance()) {
      snapshot->newest_covariance = *window_.newest_covariance();
    } else if (newest_localization_covariance_) {
      // A node not yet solved (or whose solve failed): its localization's covariance, and for
      // the scale and the bias what the last solve said of them, else their priors (never
      // exact: a pose propagated from here would state its heading drift as none).
      snapshot->newest_covariance = StateCovariance::Zero();
      snapshot->newest_covariance->topLeftCorner<6, 6>() = *newest_localization_covariance_;
      const SlidingWindowOptions& options = window_.options();
      snapshot->newest_covariance->bottomRightCorner<2, 2>() =
          drift ? *drift
                : Eigen::Matrix2d(Eigen::Vector2d(options.estimate_vio_scale ? std::pow(options.vio_scale_sigma, 2) : 0.0,
                                                  options.estimate_yaw_rate_bias ? std::pow(options.yaw_rate_bias_sigma, 2)
                                                                                 : 0.0)
                                      .asDiagonal());
    }
  }
  snapshot->vio_scale = window_.vio_scale();
  snapshot->yaw_rate_bias = window_.yaw_rate_bias();
  snapshot_ = std::move(snapshot);
}

}  // namespace rigloc
