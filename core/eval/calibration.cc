#include "core/eval/calibration.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "core/eval/chart.h"
#include "core/eval/evaluation.h"

namespace rigloc {

CalibrationSample SampleCalibration(const PoseUncertainty& uncertainty, const Rigid3d& estimate,
                                    const Rigid3d& truth) {
  CalibrationSample sample;
  sample.horizontal_error_m = (estimate.translation - truth.translation).head<2>().norm();
  sample.horizontal_m = uncertainty.horizontal_m;
  sample.heading_error_rad = std::abs(HeadingError(estimate, truth));
  sample.heading_rad = uncertainty.heading_rad;
  const Eigen::Matrix<double, 6, 1> error = PoseErrorInRig(estimate, truth);
  sample.nees = NormalizedSquaredError(uncertainty, error);
  if (uncertainty.valid) {
    const Eigen::Matrix3d rotation = uncertainty.covariance.topLeftCorner<3, 3>();
    const Eigen::Matrix3d translation = uncertainty.covariance.bottomRightCorner<3, 3>();
    sample.nees_rotation = error.head<3>().dot(rotation.ldlt().solve(error.head<3>()));
    sample.nees_translation = error.tail<3>().dot(translation.ldlt().solve(error.tail<3>()));
  }
  return sample;
}

namespace {
// The element of `sorted` (by timestamp) within 1 ms of t, if any.
template <typename T>
const T* At(const std::vector<T>& sorted, double t) {
  const auto it = std::lower_bound(sorted.begin(), sorted.end(), t - 1e-3,
                                   [](const T& value, double time) { return value.timestamp < time; });
  return it != sorted.end() && std::abs(it->timestamp - t) <= 1e-3 ? &*it : nullptr;
}
template <typename T>
std::vector<T> SortedByTime(std::vector<T> values) {
  std::sort(values.begin(), values.end(), [](const T& a, const T& b) { return a.timestamp < b.timestamp; });
  return values;
}
}  // namespace

std::vector<CalibrationSample> CalibrationSamples(const std::vector<StampedPose>& truth,
                                                  const std::vector<StampedPose>& estimates,
                                                  const std::vector<StampedCovariance>& covariances) {
  const std::vector<StampedPose> sorted_truth = SortedByTime(truth);
  const std::vector<StampedCovariance> sorted_covariances = SortedByTime(covariances);
  std::vector<CalibrationSample> samples;
  for (const StampedPose& estimate : estimates) {
    const StampedPose* actual = At(sorted_truth, estimate.timestamp);
    const StampedCovariance* covariance = At(sorted_covariances, estimate.timestamp);
    if (!actual || !covariance) continue;
    const PoseUncertainty uncertainty = UncertaintyFromCovariance(covariance->covariance, estimate.world_from_rig);
    if (!uncertainty.valid) continue;
    samples.push_back(SampleCalibration(uncertainty, estimate.world_from_rig, actual->world_from_rig));
  }
  return samples;
}

CalibrationSummary SummarizeCalibration(const std::vector<CalibrationSample>& samples) {
  CalibrationSummary summary;
  summary.poses = samples.size();
  if (samples.empty()) return summary;
  std::vector<double> nees, stated;
  size_t horizontal = 0, heading = 0;
  for (const CalibrationSample& sample : samples) {
    horizontal += sample.horizontal_error_m <= sample.horizontal_m;
    heading += sample.heading_error_rad <= sample.heading_rad;
    nees.push_back(sample.nees);
    stated.push_back(sample.horizontal_m);
    summary.nees_mean += sample.nees / samples.size();
    summary.nees_rotation_mean += sample.nees_rotation / samples.size();
    summary.nees_translation_mean += sample.nees_translation / samples.size();
  }
  summary.within_horizontal_pct = 100.0 * horizontal / samples.size();
  summary.within_heading_pct = 100.0 * heading / samples.size();
  summary.nees_median = Percentile(nees, 0.5);
  summary.horizontal_m_median = Percentile(stated, 0.5);
  std::vector<double> within_horizontal, within_heading;
  for (const CalibrationSample& sample : samples) {
    within_horizontal.push_back(sample.horizontal_error_m <= sample.horizontal_m ? 1.0 : 0.0);
    within_heading.push_back(sample.heading_error_rad <= sample.heading_rad ? 1.0 : 0.0);
  }
  summary.effective_horizontal = EffectiveSampleSize(within_horizontal);
  summary.effective_heading = EffectiveSampleSize(within_heading);
  summary.effective_nees = EffectiveSampleSize(nees);
  return summary;
}

double EffectiveSampleSize(const std::vector<double>& series) {
  const size_t n = series.size();
  if (n < 2) return static_cast<double>(n);
  double mean = 0;
  for (double x : series) mean += x;
  mean /= n;
  double variance = 0;
  for (double x : series) variance += (x - mean) * (x - mean) / n;
  // Constant (up to rounding): nothing to correlate.
  if (!(variance > 1e-24 * (1 + mean * mean))) return static_cast<double>(n);
  double sum = 0;
  // At most 2000 lags (67 s of camera-rate poses): bounded work on long sessions.
  for (size_t lag = 1; lag < std::min<size_t>(n / 2, 2000); ++lag) {
    double covariance = 0;
    for (size_t i = 0; i + lag < n; ++i) covariance += (series[i] - mean) * (series[i + lag] - mean);
    const double rho = covariance / (n * variance);
    if (rho < 0.05) break;
    sum += rho;
  }
  return std::clamp(n / (1 + 2 * sum), 1.0, static_cast<double>(n));
}

double CalibratedShareHalfWidthPct(double effective) {
  return 100 * 1.96 * std::sqrt(0.6827 * (1 - 0.6827) / std::max(effective, 1.0));
}

double CalibratedNeesHalfWidth(double effective) {
  return 1.96 * std::sqrt(2.0 * 6 / std::max(effective, 1.0));  // chi-square(6): variance 12
}

std::string FormatCalibration(const std::string& name, const CalibrationSummary& s) {
  char line[320];
  const double effective = std::min({s.effective_horizontal, s.effective_heading, s.effective_nees});
  std::snprintf(line, sizeof(line),
                "%-28s poses %5zu  horizontal %5.1f %%  heading %5.1f %%  NEES mean %8.2f median %7.2f  h68 %.4f m"
                "  rot %.2f trans %.2f  n_eff %.0f: 68+-%.0f %% / 6+-%.1f\n",
                name.c_str(), s.poses, s.within_horizontal_pct, s.within_heading_pct, s.nees_mean,
                s.nees_median, s.horizontal_m_median, s.nees_rotation_mean, s.nees_translation_mean,
                effective, CalibratedShareHalfWidthPct(effective), CalibratedNeesHalfWidth(effective));
  return line;
}

void PlotCalibration(const std::string& path_without_extension, const std::string& title,
                     const std::vector<std::pair<std::string, std::vector<CalibrationSample>>>& sets) {
  std::vector<double> ks;
  for (int k = -6; k <= 6; ++k) ks.push_back(std::pow(2.0, k / 2.0));
  // A calibrated Gaussian: the heading's 68 % bound is 0.994 sigma, P(|e| <= k b) =
  // erf(k b / (sigma sqrt 2)); the horizontal one (isotropic) a Rayleigh radius of 1.5096 sigma,
  // P = 1 - exp(-(1.5096 k)^2 / 2).
  ChartPanel horizontal{"share within k x the stated horizontal radius", false, 0, 1, {}};
  ChartPanel heading{"share within k x the stated heading bound", false, 0, 1, {}};
  ChartSeries ideal_horizontal{"calibrated (isotropic Gaussian)", {}}, ideal_heading{"calibrated (Gaussian)", {}};
  for (double k : ks) {
    ideal_horizontal.points.push_back({k, 1 - std::exp(-std::pow(1.5096 * k, 2) / 2)});
    ideal_heading.points.push_back({k, std::erf(k * 0.994458 / std::sqrt(2.0))});
  }
  horizontal.series.push_back(ideal_horizontal);
  heading.series.push_back(ideal_heading);
  for (const auto& [name, samples] : sets) {
    ChartSeries h{name, {}}, r{name, {}};
    for (double k : ks) {
      size_t within_h = 0, within_r = 0;
      for (const CalibrationSample& sample : samples) {
        within_h += sample.horizontal_error_m <= k * sample.horizontal_m;
        within_r += sample.heading_error_rad <= k * sample.heading_rad;
      }
      const double n = std::max<size_t>(samples.size(), 1);
      h.points.push_back({k, within_h / n});
      r.points.push_back({k, within_r / n});
    }
    horizontal.series.push_back(h);
    heading.series.push_back(r);
  }
  PlotChart(path_without_extension, title, "k (times the stated 68 % bound)", /*log_x=*/true,
            {horizontal, heading});
}

}  // namespace rigloc
