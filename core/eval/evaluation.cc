#include "core/eval/evaluation.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <numeric>
#include <sstream>

#include "core/io/binary_io.h"
#include "core/util/error.h"
#include "core/util/strings.h"

namespace rigloc {

std::string ErrorClass::Label() const {
  char buffer[64];
  std::snprintf(buffer, sizeof(buffer), "%gdeg/%gm", max_rotation_deg, max_position_m);
  return buffer;
}

const std::vector<ErrorClass>& PaperErrorClasses() {
  static const std::vector<ErrorClass> kClasses = {
      {2, 0.25}, {5, 0.5}, {10, 5}, {15, 10}, {20, 20}};
  return kClasses;
}

std::string PositionErrorName(PositionError kind) {
  return kind == PositionError::k3d ? "3d" : "ground-plane";
}

PositionError PositionErrorFromName(const std::string& name, const std::string& what) {
  if (name == "3d") return PositionError::k3d;
  if (name == "ground-plane") return PositionError::kGroundPlane;
  ThrowInputError(what, ": '", name, "' is not 3d or ground-plane");
}

EvaluationSummary Evaluate(const std::string& name, const std::vector<StampedPose>& ground_truth,
                           const std::vector<StampedPose>& estimates,
                           const std::vector<FrameStats>& stats, double tolerance, PositionError position) {
  EvaluationSummary summary;
  summary.name = name;
  auto find_near = [tolerance](const auto& items, double timestamp) -> decltype(&items[0]) {
    auto it = std::lower_bound(items.begin(), items.end(), timestamp - tolerance,
                               [](const auto& item, double t) { return item.timestamp < t; });
    if (it != items.end() && std::abs(it->timestamp - timestamp) <= tolerance) return &*it;
    return nullptr;
  };
  std::vector<StampedPose> sorted_estimates = estimates;
  std::sort(sorted_estimates.begin(), sorted_estimates.end(),
            [](const auto& a, const auto& b) { return a.timestamp < b.timestamp; });
  std::vector<FrameStats> sorted_stats = stats;
  std::sort(sorted_stats.begin(), sorted_stats.end(),
            [](const auto& a, const auto& b) { return a.timestamp < b.timestamp; });
  const auto& classes = PaperErrorClasses();
  std::vector<size_t> counts(classes.size(), 0);
  std::vector<double> rotation_errors, position_errors, runtimes;
  for (const auto& truth : ground_truth) {
    FrameEvaluation frame;
    frame.timestamp = truth.timestamp;
    if (const auto* estimate = find_near(sorted_estimates, truth.timestamp)) {
      frame.has_estimate = true;
      frame.rotation_error_deg =
          RotationAngle(estimate->world_from_rig.rotation, truth.world_from_rig.rotation) * 180 /
          M_PI;
      const Eigen::Vector3d offset =
          estimate->world_from_rig.translation - truth.world_from_rig.translation;
      frame.position_error_m = position == PositionError::k3d ? offset.norm() : offset.head<2>().norm();
      rotation_errors.push_back(frame.rotation_error_deg);
      position_errors.push_back(frame.position_error_m);
      for (size_t c = 0; c < classes.size(); ++c)
        if (frame.rotation_error_deg <= classes[c].max_rotation_deg &&
            frame.position_error_m <= classes[c].max_position_m)
          ++counts[c];
      ++summary.num_estimates;
    }
    if (const auto* frame_stats = find_near(sorted_stats, truth.timestamp)) {
      frame.runtime_ms = frame_stats->runtime_ms;
      runtimes.push_back(frame.runtime_ms);
    }
    summary.frames.push_back(frame);
  }
  summary.num_frames = ground_truth.size();
  summary.position = position;
  for (size_t c = 0; c < classes.size(); ++c)
    summary.class_percentages.push_back(
        summary.num_frames ? 100.0 * counts[c] / summary.num_frames : 0.0);
  summary.median_rotation_error_deg = Percentile(rotation_errors, 0.5);
  summary.median_position_error_m = Percentile(position_errors, 0.5);
  if (!runtimes.empty()) {
    summary.runtime_mean_ms =
        std::accumulate(runtimes.begin(), runtimes.end(), 0.0) / runtimes.size();
    summary.runtime_median_ms = Percentile(runtimes, 0.5);
    summary.runtime_p90_ms = Percentile(runtimes, 0.9);
  }
  return summary;
}

std::string FormatEvaluationTable(const std::vector<EvaluationSummary>& summaries) {
  std::ostringstream out;
  char buffer[256];
  std::snprintf(buffer, sizeof(buffer), "%-22s %7s %9s", "run", "frames", "localized");
  out << buffer;
  for (const auto& c : PaperErrorClasses()) {
    std::snprintf(buffer, sizeof(buffer), " %11s", c.Label().c_str());
    out << buffer;
  }
  // The position column says how it was measured (3D or on the ground plane).
  const bool ground = !summaries.empty() && summaries.front().position == PositionError::kGroundPlane;
  std::snprintf(buffer, sizeof(buffer), " %9s %10s %9s %9s %8s\n", "med_rot",
                ground ? "med_pos_xy" : "med_pos_3d", "mean_ms", "median_ms", "p90_ms");
  out << buffer;
  for (const auto& s : summaries) {
    std::snprintf(buffer, sizeof(buffer), "%-22s %7zu %8.1f%%", s.name.c_str(), s.num_frames,
                  s.num_frames ? 100.0 * s.num_estimates / s.num_frames : 0.0);
    out << buffer;
    for (double p : s.class_percentages) {
      std::snprintf(buffer, sizeof(buffer), " %10.1f%%", p);
      out << buffer;
    }
    std::snprintf(buffer, sizeof(buffer), " %8.3fd %9.3fm %9.2f %9.2f %8.2f\n",
                  s.median_rotation_error_deg, s.median_position_error_m, s.runtime_mean_ms,
                  s.runtime_median_ms, s.runtime_p90_ms);
    out << buffer;
  }
  return out.str();
}

void WriteEvaluationCsv(const std::string& path, const EvaluationSummary& summary) {
  std::ostringstream out;
  out << "timestamp,has_estimate,rotation_error_deg,position_error_m,runtime_ms\n";
  for (const auto& f : summary.frames) {
    char buffer[160];
    std::snprintf(buffer, sizeof(buffer), "%.6f,%d,%.6f,%.6f,%.3f\n", f.timestamp,
                  f.has_estimate ? 1 : 0, f.rotation_error_deg, f.position_error_m,
                  f.runtime_ms);
    out << buffer;
  }
  WriteFileAtomically(path, out.str());
}

namespace {
constexpr const char* kStatsHeader =
    "timestamp,status,runtime_ms,num_features,num_matches,num_inliers";
}

namespace {
// One CSV line's fields: commas separate, a field in double quotes may hold commas, and "" in it
// is a quote. Throws InputError naming `where` for an unterminated quote.
std::vector<std::string> SplitCsvLine(const std::string& line, const std::string& where) {
  std::vector<std::string> fields(1);
  bool quoted = false;
  for (size_t i = 0; i < line.size(); ++i) {
    const char c = line[i];
    if (quoted) {
      if (c != '"') fields.back() += c;
      else if (i + 1 < line.size() && line[i + 1] == '"') fields.back() += line[++i];
      else quoted = false;
    } else if (c == '"') {
      quoted = true;
    } else if (c == ',') {
      fields.emplace_back();
    } else {
      fields.back() += c;
    }
  }
  RIGLOC_CHECK_INPUT(!quoted, where, ": a quoted field is not closed");
  return fields;
}

}  // namespace

std::string QuoteCsv(const std::string& text) {
  std::string out = "\"";
  for (char c : text) {
    if (c == '"') out += '"';
    out += (c == '\n' || c == '\r') ? ' ' : c;
  }
  return out + "\"";
}

std::vector<FrameStats> ReadFrameStatsCsv(const std::string& path) {
  std::ifstream file(path);
  RIGLOC_CHECK_INPUT(file.good(), path, ": cannot open statistics");
  std::string line;
  RIGLOC_CHECK_INPUT(std::getline(file, line) && line.rfind(kStatsHeader, 0) == 0, path,
                     ": first line must be the header '", kStatsHeader, "'");
  std::vector<FrameStats> stats;
  int number = 1;
  while (std::getline(file, line)) {
    ++number;
    if (line.empty()) continue;
    const std::string where = path + ":" + std::to_string(number);
    const std::vector<std::string> fields = SplitCsvLine(line, where);
    RIGLOC_CHECK_INPUT(fields.size() >= 6, where, ": expected at least 6 comma-separated fields");
    FrameStats s;
    s.timestamp = ParseDouble(fields[0], where + " timestamp");
    s.status = fields[1];
    s.runtime_ms = ParseDouble(fields[2], where + " runtime_ms");
    s.num_features = static_cast<size_t>(ParseInt(fields[3], where + " num_features"));
    s.num_matches = static_cast<size_t>(ParseInt(fields[4], where + " num_matches"));
    s.num_inliers = static_cast<size_t>(ParseInt(fields[5], where + " num_inliers"));
    if (fields.size() > 6) s.inliers_per_camera = fields[6];
    if (fields.size() > 7) s.calibration_suspects = fields[7];
    if (fields.size() > 8) {
      RIGLOC_CHECK_INPUT(fields[8] == "0" || fields[8] == "1", where, ": cold must be 0 or 1, not '",
                         fields[8], "'");
      s.cold = fields[8] == "1";
    }
    if (fields.size() > 9) s.reason = fields[9];
    stats.push_back(s);
  }
  return stats;
}

void WriteFrameStatsCsv(const std::string& path, const std::vector<FrameStats>& stats) {
  std::ostringstream out;
  out << kStatsHeader << ",inliers_per_camera,calibration_suspects,cold,reason\n";
  for (const auto& s : stats) {
    char buffer[256];
    std::snprintf(buffer, sizeof(buffer), "%.6f,%s,%.3f,%zu,%zu,%zu,", s.timestamp,
                  s.status.c_str(), s.runtime_ms, s.num_features, s.num_matches, s.num_inliers);
    out << buffer << s.inliers_per_camera << "," << s.calibration_suspects << "," << (s.cold ? 1 : 0)
        << "," << QuoteCsv(s.reason) << "\n";
  }
  WriteFileAtomically(path, out.str());
}

}  // namespace rigloc
