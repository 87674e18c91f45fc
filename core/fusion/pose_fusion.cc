#include "core/fusion/pose_fusion.h"

namespace rigloc {

PoseFusion::PoseFusion(const RigCalibration& rig, PoseFusionOptions options)
    : back_(rig, options.window), front_(rig, options, back_.snapshot()) {}

void ApplyDecision(WindowBackEnd* back, FusionFrontEnd::Decision* decision,
                   const std::function<void(std::shared_ptr<const WindowSnapshot>)>& publish) {
  if (decision->command.kind == WindowCommand::Kind::kNone) return;
  const bool solve = decision->command.needs_solve();
  back->Apply(std::move(decision->command));
  publish(back->snapshot());
  if (!solve) return;
  decision->update.solve = back->Optimize();
  publish(back->snapshot());
}

FusionUpdate PoseFusion::Run(FusionFrontEnd::Decision decision) {
  ApplyDecision(&back_, &decision, [this](std::shared_ptr<const WindowSnapshot> snapshot) {
    front_.Publish(std::move(snapshot));
  });
  return decision.update;
}

FusedPose PoseFusion::AddVio(const VioMotion& motion, std::vector<FusionUpdate>* released) {
  front_.AddVio(motion);
  if (std::optional<Localization> localization = front_.TakeReleasable()) {
    const FusionUpdate update = Run(front_.Decide(std::move(*localization)));
    if (released) released->push_back(update);
  }
  return front_.Current();
}

FusionUpdate PoseFusion::AddLocalization(double timestamp, const Rigid3d& rig_from_world,
                                         std::vector<RayObservation> observations,
                                         std::optional<Matrix6d> covariance) {
  return Run(front_.Decide(Localization{timestamp, rig_from_world, std::move(observations), covariance, {}}));
}

}  // namespace rigloc
