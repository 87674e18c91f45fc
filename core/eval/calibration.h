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
  // How many independent poses the shares and the NEES mean are worth (EffectiveSampleSize of
  // the within-bound indicators and of the NEES, in the samples' order): camera-rate poses of
  // a session are strongly correlated, localizations of frames metres apart hardly.
  double effective_horizontal = 0, effective_heading = 0, effective_nees = 0;
};
// `samples` in time order (per traversal) for the effective sample sizes.
CalibrationSummary SummarizeCalibration(const std::vector<CalibrationSample>& samples);

// n / (1 + 2 sum_k rho_k) of a series, its autocorrelations rho_k summed from lag 1 while they
// are above 0.05, up to lag 2000 (n for a constant series; within [1, n]).
double EffectiveSampleSize(const std::vector<double>& series);

// Where a calibrated estimator's results fall 95 % of the time for `effective` independent
// poses (normal approximations): the share within its 68 % bound, 68 +- this many percentage
// points; the NEES mean of a 6-dof pose, 6 +- this much.
double CalibratedShareHalfWidthPct(double effective);
double CalibratedNeesHalfWidth(double effective);

// "poses N  horizontal X %  heading Y %  NEES mean M median D  h68 R m  rot A trans B" (the
// blocks' NEES means) and "n_eff E: 68+-W % / 6+-V" (the least effective sample size of the
// three and the bands a calibrated estimator's results would fall in with it).
std::string FormatCalibration(const std::string& name, const CalibrationSummary& summary);

// Writes <path>.png and .svg: per named set of samples, the share of poses whose horizontal
// (top) and heading (bottom) error is within k times the stated bound, for k from 1/8 to 8,
// beside a calibrated Gaussian's.
void PlotCalibration(const std::string& path_without_extension, const std::string& title,
                     const std::vector<std::pair<std::string, std::vector<CalibrationSample>>>& sets);

}  // namespace rigloc
