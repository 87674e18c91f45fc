// Is a stated pose uncertainty calibrated (issue 22)? Per pose, the true errors against the
// stated 68 % accuracies and the normalized estimation error squared (NEES, chi-square of 6 dof
// for a calibrated covariance); summarized as the shares within the 68 % bounds (calibrated:
// 68 %, the issue accepts 60-76 %) and the NEES mean (6) and median (5.35); and plotted as the
// share of poses within k times the stated bound against k, beside the share a calibrated
// Gaussian gives.
#pragma once

#include <string>
#include <vector>

#include "core/geometry/rigid3.h"
#include "core/io/tum.h"
#include "core/pose/pose_uncertainty.h"

namespace rigloc {

struct CalibrationSample {
  double horizontal_error_m = 0;
  double horizontal_m = 0;  // the stated 68 % radius
  double heading_error_rad = 0;
  double heading_rad = 0;   // the stated 68 % bound
  double nees = 0;
  // The same for the rotation's and the translation's 3 x 3 blocks alone (3 when calibrated):
  // which part of a NEES off 6 is wrong.
  double nees_rotation = 0;
  double nees_translation = 0;
};

// For a valid uncertainty of `estimate` (world_from_rig).
CalibrationSample SampleCalibration(const PoseUncertainty& uncertainty, const Rigid3d& estimate,
                                    const Rigid3d& truth);

// Samples of the estimates that have a covariance, paired with the truth by timestamp (within
// 1 ms); estimates without either are skipped.
std::vector<CalibrationSample> CalibrationSamples(const std::vector<StampedPose>& truth,
                                                  const std::vector<StampedPose>& estimates,
                                                  const std::vector<StampedCovariance>& covariances);

struct CalibrationSummary {
  size_t poses = 0;
  double within_horizontal_pct = 0;
  double within_heading_pct = 0;
  double nees_mean = 0;
  double nees_median = 0;
  double nees_rotation_mean = 0;     // 3 when calibrated
  double nees_translation_mean = 0;  // 3 when calibrated
  double horizontal_m_median = 0;  // the stated radius
};
CalibrationSummary SummarizeCalibration(const std::vector<CalibrationSample>& samples);

// "poses N  horizontal X %  heading Y %  NEES mean M median D  h68 R m  rot A trans B" (the
// blocks' NEES means) and, with `header`, a line saying what the columns mean first.
std::string FormatCalibration(const std::string& name, const CalibrationSummary& summary);

// Writes <path>.png and .svg: per named set of samples, the share of poses whose horizontal
// (top) and heading (bottom) error is within k times the stated bound, for k from 1/8 to 8,
// beside a calibrated Gaussian's.
void PlotCalibration(const std::string& path_without_extension, const std::string& title,
                     const std::vector<std::pair<std::string, std::vector<CalibrationSample>>>& sets);

}  // namespace rigloc
