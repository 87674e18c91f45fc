#include "core/io/tum.h"

#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>

#include "core/io/binary_io.h"
#include "core/util/strings.h"

namespace rigloc {
namespace {

// Calls `parse(tokens, where)` for every line of `path` that is not a comment or empty; `where`
// is "path:line".
void ForEachDataLine(const std::string& path, const std::string& what,
                     const std::function<void(const std::vector<std::string>&, const std::string&)>& parse) {
  std::ifstream file(path);
  RIGLOC_CHECK_INPUT(file.good(), path, ": cannot open ", what);
  std::string line;
  int line_number = 0;
  while (std::getline(file, line)) {
    ++line_number;
    if (IsCommentOrEmpty(line)) continue;
    parse(SplitWhitespace(line), path + ":" + std::to_string(line_number));
  }
}

}  // namespace

std::string FormatTumLine(const StampedPose& pose) {
  const auto& t = pose.world_from_rig.translation;
  const auto& q = pose.world_from_rig.rotation;
  char buffer[256];
  std::snprintf(buffer, sizeof(buffer), "%.6f %.6f %.6f %.6f %.9f %.9f %.9f %.9f", pose.timestamp,
                t.x(), t.y(), t.z(), q.x(), q.y(), q.z(), q.w());
  return buffer;
}

std::vector<StampedPose> ReadTumFile(const std::string& path) {
  std::vector<StampedPose> poses;
  ForEachDataLine(path, "trajectory", [&](const std::vector<std::string>& tokens, const std::string& where) {
    RIGLOC_CHECK_INPUT(tokens.size() == 8, where, ": a TUM line has 8 fields (t tx ty tz qx qy qz qw), got ",
                       tokens.size());
    double v[8];
    for (int i = 0; i < 8; ++i) v[i] = ParseDouble(tokens[i], where);
    const Eigen::Quaterniond rotation(v[7], v[4], v[5], v[6]);
    RIGLOC_CHECK_INPUT(rotation.norm() > 1e-9, where, ": quaternion has zero norm");
    poses.push_back({v[0], Rigid3d(rotation, Eigen::Vector3d(v[1], v[2], v[3]))});
  });
  return poses;
}

void WriteTumFile(const std::string& path, const std::vector<StampedPose>& poses) {
  std::string text = "# timestamp tx ty tz qx qy qz qw (world_from_rig)\n";
  for (const auto& pose : poses) text += FormatTumLine(pose) + "\n";
  WriteFileAtomically(path, text);
}

std::vector<StampedCovariance> ReadCovarianceFile(const std::string& path) {
  std::vector<StampedCovariance> covariances;
  ForEachDataLine(path, "covariance file", [&](const std::vector<std::string>& tokens, const std::string& where) {
    RIGLOC_CHECK_INPUT(tokens.size() == 37, where,
                       ": a covariance line has 37 fields (timestamp and 36 values, row-major), got ",
                       tokens.size());
    StampedCovariance stamped;
    stamped.timestamp = ParseDouble(tokens[0], where + " timestamp");
    for (int k = 0; k < 36; ++k) stamped.covariance(k / 6, k % 6) = ParseDouble(tokens[k + 1], where);
    RIGLOC_CHECK_INPUT(std::isfinite(stamped.timestamp) && stamped.covariance.allFinite(), where,
                       ": non-finite value");
    const double scale = stamped.covariance.cwiseAbs().maxCoeff();
    RIGLOC_CHECK_INPUT((stamped.covariance - stamped.covariance.transpose()).cwiseAbs().maxCoeff() <= 1e-6 * scale,
                       where, ": the covariance is not symmetric");
    covariances.push_back(stamped);
  });
  return covariances;
}

void WriteCovarianceFile(const std::string& path, const std::vector<StampedCovariance>& covariances) {
  std::string text =
      "# timestamp and the 6x6 covariance of world_from_rig, row-major: right perturbation "
      "[dtheta (rad); dp (m)] in the rig frame\n";
  char value[32];
  for (const StampedCovariance& stamped : covariances) {
    std::snprintf(value, sizeof(value), "%.6f", stamped.timestamp);
    text += value;
    for (int k = 0; k < 36; ++k) {
      std::snprintf(value, sizeof(value), " %.9g", stamped.covariance(k / 6, k % 6));
      text += value;
    }
    text += "\n";
  }
  WriteFileAtomically(path, text);
}

}  // namespace rigloc
