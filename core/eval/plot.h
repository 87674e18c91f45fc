// Plots like the paper's Fig. 3: the ground-truth trajectory (grey line) and the estimated rig
// positions coloured by error class (green within 5 deg/0.5 m, orange within 10 deg/5 m, red
// beyond), top view of the ground plane. Drawn once and written as PNG and SVG (canvas.h).
#pragma once

#include <string>
#include <vector>

#include "core/eval/evaluation.h"
#include "core/io/tum.h"

namespace rigloc {

void PlotTrajectory(const std::string& path_without_extension, const std::string& title,
                    const std::vector<StampedPose>& ground_truth,
                    const std::vector<StampedPose>& estimates, const EvaluationSummary& summary);

}  // namespace rigloc
