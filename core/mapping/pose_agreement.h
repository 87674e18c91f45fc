// How well a set of known poses (GPS/INS, or a benchmark's ground truth) agrees with the images'
// own evidence: the known poses against those of a bundle adjustment that is free to move them,
// after the best similarity between the two (the adjustment's gauge: scale and frame are its
// own). What is left is the known poses' error that the images can see: a lower bound of their
// inaccuracy, and the floor under any localization judged against them (issue 22; measured on
// the Strecha scenes in docs/BENCHMARKS.md).
#pragma once

#include <string>

#include "core/io/colmap_model.h"

namespace rigloc {

struct PoseAgreement {
  size_t images = 0;              // in both models (by name)
  double scale = 1;               // of the similarity taking the adjusted centres to the known
  // Per-axis standard deviations of the residuals: the camera centres after the similarity
  // (3 n - 7 degrees of freedom) and the rotations after removing their mean offset (3 n - 3;
  // a common offset is what an error of the principal point makes, and every pose shares it).
  double sigma_position_m = 0;
  double sigma_rotation_rad = 0;
  double median_position_m = 0;   // median centre residual (3D)
  double max_position_m = 0;
  double median_rotation_rad = 0;  // median rotation residual (after the mean offset)
};

// Compares the images the two models share, by name. Throws InputError naming `what` when they
// share fewer than 4 images or the known centres are degenerate (all within 1 mm of a line).
PoseAgreement ComparePoses(const ColmapModel& known, const ColmapModel& adjusted, const std::string& what);

}  // namespace rigloc
