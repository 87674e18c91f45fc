// Evaluation as in the paper (Geppert et al. 2019, "Experiments"): per frame the rotation error
// (degrees) and the position error on the ground plane (metres; altitude is ignored), the
// percentage of frames within each error class (Table I: 2 deg/0.25 m, 5/0.5, 10/5, 15/10, 20/20),
// the localized fraction and the runtime from the start of matching to a pose or a failure.
// A frame without an estimate counts as outside every class.
#pragma once

#include "core/util/statistics.h"  // Percentile, used with the evaluation

#include <map>
#include <optional>
#include <string>
#include <vector>

#include "core/io/tum.h"

namespace rigloc {

// A CSV field in double quotes (quotes doubled, line breaks as spaces): for free text such as a
// localization's reason, which may hold commas.
std::string QuoteCsv(const std::string& text);

struct ErrorClass {
  double max_rotation_deg;
  double max_position_m;
  std::string Label() const;
};

const std::vector<ErrorClass>& PaperErrorClasses();

struct FrameStats {
  double timestamp = 0;
  std::string status;
  double runtime_ms = 0;
  size_t num_features = 0;
  size_t num_matches = 0;
  size_t num_inliers = 0;
  // Per-camera diagnostics: inliers per camera of the rig ("12;30;0") and the calibration
  // suspects ("2"); empty when unknown.
  std::string inliers_per_camera;
  std::string calibration_suspects;
  // The first frame of a process that did not warm up first (Localizer::WarmUp): its runtime
  // includes first-touch costs (3-4x a warm frame's).
  bool cold = false;
  // Why localization stopped or failed (LocalizeResponse.reason), for people; empty when unknown.
  std::string reason;
};
// "a;b;c" of a list of counts or indices.
template <typename List>
std::string JoinSemicolons(const List& values) {
  std::string out;
  for (const auto& value : values) out += (out.empty() ? "" : ";") + std::to_string(value);
  return out;
}

struct FrameEvaluation {
  double timestamp = 0;
  bool has_estimate = false;
  double rotation_error_deg = 0;
  double position_error_m = 0;  // 3D, or on the ground plane (xy): EvaluationSummary::position
  double runtime_ms = 0;
};

// How position error is measured: in 3D, or on the ground plane (x, y of the map frame), as the
// paper's vehicle tables do (a vehicle's height is known from the road).
enum class PositionError { k3d, kGroundPlane };
std::string PositionErrorName(PositionError kind);  // "3d", "ground-plane"
// Throws InputError naming `what` for anything but "3d" or "ground-plane".
PositionError PositionErrorFromName(const std::string& name, const std::string& what);

struct EvaluationSummary {
  std::string name;
  PositionError position = PositionError::kGroundPlane;
  size_t num_frames = 0;
  size_t num_estimates = 0;
  std::vector<double> class_percentages;  // one per PaperErrorClasses()
  double median_rotation_error_deg = 0;   // over estimated frames
  double median_position_error_m = 0;
  double runtime_mean_ms = 0;
  double runtime_median_ms = 0;
  double runtime_p90_ms = 0;
  std::vector<FrameEvaluation> frames;
};

// Pairs estimates with ground truth by timestamp (within `tolerance` seconds).
EvaluationSummary Evaluate(const std::string& name, const std::vector<StampedPose>& ground_truth,
                           const std::vector<StampedPose>& estimates,
                           const std::vector<FrameStats>& stats, double tolerance = 1e-3,
                           PositionError position = PositionError::kGroundPlane);

std::string FormatEvaluationTable(const std::vector<EvaluationSummary>& summaries);
void WriteEvaluationCsv(const std::string& path, const EvaluationSummary& summary);

// Per-frame statistics as written by rigloc-client (CSV with a header naming the columns).
std::vector<FrameStats> ReadFrameStatsCsv(const std::string& path);
void WriteFrameStatsCsv(const std::string& path, const std::vector<FrameStats>& stats);


}  // namespace rigloc
